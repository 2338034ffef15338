"""The run configuration: one dataclass per stage, composed here.

YAML files in ``configs/`` and ``--set key=value`` overrides are applied on top of these defaults
by ``objectfusion.yaml_io.load``. ``configs/default.yaml`` lists every key with its
documentation and is checked against these classes by the test suite.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from detection.config import DetectionConfig
from surfels.config import SLAMConfig

from objectfusion.config import yaml_io
from objectfusion.baselines.config import GrabCutConfig
from objectfusion.batch.config import BatchConfig
from objectfusion.datasets.base import DatasetConfig
from objectfusion.dynamic.class_prior import ClassPriorConfig
from objectfusion.labelling.config import LabellingConfig, SegmentationConfig
from objectfusion.targets.config import TargetMapConfig


@dataclass
class OutputConfig:
    """What a run writes besides the trajectory, map, summary and config."""

    # Save the surfel map file (map.surfels) at the end of the run.
    save_map: bool = True
    # Show a progress bar on the terminal.
    progress: bool = True


@dataclass
class RuntimeConfig:
    """Threads of the run: how many each library may use, and the reader / writer threads beside
    the SLAM loop. Set once when a run starts, so that the stages do not oversubscribe the cores
    (torch, OpenCV and onnxruntime each default to one thread per core, and the reader, writer and
    detection threads run at the same time)."""

    # torch intra-op threads of the SLAM kernels; 0 = one per CPU core (os.cpu_count()).
    torch_threads: int = 0
    # OpenCV threads (the engine's filters and resizes, decoding, thumbnails); 0 = one per core.
    # 1 by default: the images are small, and reading and writing run on their own threads.
    opencv_threads: int = 1
    # onnxruntime intra-op threads of the detector; 0 = one per core when detection runs
    # synchronously (it has the cores to itself) and 1 when it runs on the worker thread beside
    # the SLAM loop.
    onnx_threads: int = 0
    # Frames decoded ahead of the SLAM loop by the reader thread (bounded queue: at most this many
    # decoded frames wait in memory, about 2 MB each at 640x480); 0 = read on the loop's thread.
    prefetch_frames: int = 4
    # Processed frames whose thumbnail and segmentation PNGs wait for the writer thread (bounded:
    # the loop blocks when the writer falls this far behind); 0 = write on the loop's thread.
    write_queue: int = 8

    def __post_init__(self) -> None:
        for name in ("torch_threads", "opencv_threads", "onnx_threads", "prefetch_frames", "write_queue"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"runtime.{name} must be >= 0, got {getattr(self, name)}")


@dataclass
class RunConfig:
    """Everything ``objectfusion run`` needs, one section per stage."""

    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    slam: SLAMConfig = field(default_factory=SLAMConfig)
    detection: DetectionConfig = field(default_factory=DetectionConfig)
    targets: TargetMapConfig = field(default_factory=TargetMapConfig)
    labelling: LabellingConfig = field(default_factory=LabellingConfig)
    segmentation: SegmentationConfig = field(default_factory=SegmentationConfig)
    # Class priors of the dynamic mask (objectfusion.dynamic); the motion evidence is slam.motion_mask.
    dynamic: ClassPriorConfig = field(default_factory=ClassPriorConfig)
    grabcut: GrabCutConfig = field(default_factory=GrabCutConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    batch: BatchConfig = field(default_factory=BatchConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)


def load_run_config(files: list[str | Path] = (), overrides: list[str] = ()) -> RunConfig:
    """Defaults, then the YAML files in order, then dotted ``key=value`` overrides."""
    return yaml_io.load(RunConfig, list(files), list(overrides))


def slam_config(config: RunConfig) -> SLAMConfig:
    """The SLAM engine's configuration within a run configuration."""
    return config.slam
