"""Ray engine: one Ray task per recording, on a local Ray instance (``--ray auto``) or an existing
cluster (``--ray ADDRESS``, e.g. ``ray://head:10001`` or ``head:6379``).

Each task reserves ``batch.cpus_per_recording`` CPUs (default 1) and ``batch.gpus_per_recording``
GPUs, and writes its run folder itself, so with a cluster ``--out`` must be a filesystem every node
sees at the same path (NFS, a cluster file system). On a cluster the nodes need objectfusion
installed; the local instance is given this process's import path. Tasks are not retried: a
recording that fails is reported, like a local worker's.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable

from objectfusion.batch.config import BatchConfig
from objectfusion.batch.recording import Job, run_recording_task
from objectfusion.datasets.errors import DatasetError


class RayUnavailable(DatasetError):
    """Ray is not installed (the message says how to install it)."""


def import_ray():
    try:
        import ray
    except ImportError:
        raise RayUnavailable("--ray needs Ray: pip install 'objectfusion[ray]' (or pip install ray)") from None
    return ray


def run_jobs(jobs: list[Job], address: str, batch: BatchConfig, on_done: Callable[[dict], None]) -> None:
    """Run ``jobs`` as Ray tasks; ``on_done(record)`` per recording as each finishes."""
    ray = import_ray()
    started_here = False
    if not ray.is_initialized():
        if address == "auto":
            package_root = str(Path(__file__).resolve().parents[2])
            path = os.pathsep.join(p for p in (package_root, os.environ.get("PYTHONPATH", "")) if p)
            ray.init(num_cpus=batch.ray_num_cpus, include_dashboard=False, log_to_driver=False,
                     runtime_env={"env_vars": {"PYTHONPATH": path}})
        else:
            ray.init(address=address, log_to_driver=False)
        started_here = True
    try:
        cpus = batch.cpus_per_recording or 1.0
        remote = ray.remote(num_cpus=cpus, num_gpus=batch.gpus_per_recording, max_retries=0)(run_recording_task)
        pending = {remote.remote(job): job for job in jobs}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                job = pending.pop(ref)
                try:
                    record = ray.get(ref)
                except Exception as exc:  # noqa: BLE001 - the task's worker died or Ray failed it
                    record = {"name": job.name, "spec": job.spec, "status": "failed",
                              "error": f"Ray task failed: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}",
                              "traceback": str(exc), "ate_rmse_m": None, "wall_seconds": None, "resumed": False,
                              "warnings": []}
                on_done(record)
    finally:
        if started_here:
            ray.shutdown()
