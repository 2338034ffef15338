"""The run configuration: one dataclass per stage, composed here.

YAML files in ``configs/`` and ``--set key=value`` overrides are applied on top of these defaults
by ``objectfusion.configuration.load``. ``configs/default.yaml`` lists every key with its
documentation and is checked against these classes by the test suite.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from objectfusion import configuration
from objectfusion.datasets.base import DatasetConfig


@dataclass
class OutputConfig:
    """What a run writes besides the trajectory, map, summary and config."""

    # Save the surfel map file at the end of the run.
    save_map: bool = True
    # Show a progress bar on the terminal.
    progress: bool = True


@dataclass
class RunConfig:
    """Everything ``objectfusion run`` needs, one section per stage."""

    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    output: OutputConfig = field(default_factory=OutputConfig)


def load_run_config(files: list[str | Path] = (), overrides: list[str] = ()) -> RunConfig:
    """Defaults, then the YAML files in order, then dotted ``key=value`` overrides."""
    return configuration.load(RunConfig, list(files), list(overrides))


def config_path(name: str) -> Optional[Path]:
    """Path of a preset shipped in the repository's configs/ folder (e.g. 'tum'), if present."""
    p = Path(__file__).resolve().parents[1] / "configs" / f"{name}.yaml"
    return p if p.is_file() else None
