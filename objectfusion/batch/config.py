"""The ``batch`` section of a run configuration: how ``objectfusion batch`` shares the machine(s)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional


@dataclass
class BatchConfig:
    """Resources per recording for ``objectfusion batch``."""

    # CPU cores one recording uses: its torch/OpenCV thread count, and the Ray task's num_cpus
    # (the Ray scheduler runs as many recordings per node at once as its cores allow). null = the
    # machine's cores divided by --workers for local workers, 1 for Ray tasks.
    cpus_per_recording: Optional[float] = None
    # GPUs one Ray task reserves (e.g. 0.5 lets two recordings share a GPU); 0 = CPU only. Local
    # workers ignore it and use the device the slam/detection sections name.
    gpus_per_recording: float = 0.0
    # --ray auto: the local Ray instance's CPU count; null = all cores of this machine.
    ray_num_cpus: Optional[int] = None

    def __post_init__(self) -> None:
        if self.cpus_per_recording is not None and self.cpus_per_recording <= 0:
            raise ValueError(f"batch.cpus_per_recording must be > 0 or null, got {self.cpus_per_recording}")
        if self.gpus_per_recording < 0:
            raise ValueError(f"batch.gpus_per_recording must be >= 0, got {self.gpus_per_recording}")
        if self.ray_num_cpus is not None and self.ray_num_cpus < 1:
            raise ValueError(f"batch.ray_num_cpus must be >= 1 or null, got {self.ray_num_cpus}")
