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
    # Free space (MiB) the output folder's disk must have before a run starts; a run of a few
    # thousand frames writes a map and two checkpoints of tens of MiB each plus ~100 KiB of
    # segmentation images per processed frame, so less than this would likely fill the disk
    # mid-run. 0 = no check.
    min_free_mb: int = 256


@dataclass
class CheckpointConfig:
    """Checkpoints of the whole run state, for ``objectfusion run --resume``."""

    # Write a checkpoint every this many frames (and always when the run stops). A checkpoint
    # costs about one map save (~0.1-1 s for 100k-500k surfels), so a few hundred frames keep
    # the overhead under 1 % while a crash loses at most that many frames of work. 0 = only at stop.
    every_frames: int = 250
    # Checkpoints kept on disk, newest first; at least 2 so that a checkpoint torn by a crash
    # while it is written still leaves the previous one to resume from.
    keep: int = 2

    def __post_init__(self) -> None:
        if self.every_frames < 0:
            raise ValueError(f"checkpoint.every_frames must be >= 0, got {self.every_frames}")
        if self.keep < 2:
            raise ValueError(f"checkpoint.keep must be >= 2 (a torn checkpoint falls back to the previous one), got {self.keep}")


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
    # How much lower (a nice increment, Linux) the frame reader and the image writer run than the
    # SLAM loop, so that they use mostly the time the loop leaves idle (see
    # objectfusion/thread_priority.py); their bounded queues keep them from falling behind (TUM
    # sample under load average 23-30: the loop waited 0.6 ms per frame for the reader at 5, 0.5
    # at 0). 0 = the loop's priority.
    background_nice: int = 5
    # The same for the semantic worker (detector, target-map update). 0 by default: on a machine
    # busy with other programs a lowered worker also yields to those, finishes fewer keyframes
    # and finds fewer objects (TUM sample, 100 frames, load average 28: 12 processed frames and 8
    # objects at 5, 25 and 11 at 0).
    semantic_nice: int = 0
    # While the semantic worker runs a job (asynchronous detection), the SLAM loop's torch kernels
    # use one thread fewer (objectfusion/run/thread_budget.py SemanticCoreYield), so the detector
    # gets a core of its own instead of preempting one of torch's threads mid-kernel (TUM sample,
    # 2 shared cores, load average 13-20, one run after the other: 80 frames 0.82 -> 1.24 and
    # 1.27 -> 1.42 frames/s, 250 frames 0.99 -> 1.14; not yet measured on a quiet machine).
    # false = the full pool always.
    yield_core_to_semantic: bool = True

    def __post_init__(self) -> None:
        for name in ("background_nice", "semantic_nice"):
            if not 0 <= int(getattr(self, name)) <= 19:
                raise ValueError(f"runtime.{name} must be in [0, 19], got {getattr(self, name)}")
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
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)


def load_run_config(files: list[str | Path] = (), overrides: list[str] = ()) -> RunConfig:
    """Defaults, then the YAML files in order, then dotted ``key=value`` overrides."""
    return yaml_io.load(RunConfig, list(files), list(overrides))


def slam_config(config: RunConfig) -> SLAMConfig:
    """The SLAM engine's configuration within a run configuration."""
    return config.slam
