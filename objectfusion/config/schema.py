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


def load_run_config(files: list[str | Path] = (), overrides: list[str] = ()) -> RunConfig:
    """Defaults, then the YAML files in order, then dotted ``key=value`` overrides."""
    return yaml_io.load(RunConfig, list(files), list(overrides))


def slam_config(config: RunConfig) -> SLAMConfig:
    """The SLAM engine's configuration within a run configuration."""
    return config.slam
