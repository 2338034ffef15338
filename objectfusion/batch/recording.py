"""One recording of a batch, run in a worker process or a Ray task.

:func:`run_recording` never raises for a bad recording: it returns (and writes to
``DIR/NAME/batch.json``) a record whose ``status`` is "complete" or "failed", with the error and
traceback of a failure, so one broken recording cannot stop the others.

A folder already holding an unfinished run is resumed when the run loop supports it
(``run(..., resume=True)``) and otherwise started again from an empty folder.
"""

from __future__ import annotations

import inspect
import json
import shutil
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from objectfusion.batch.threads import limit_threads, set_thread_env
from objectfusion.run_folder.layout import SUMMARY_FILE, TRAJECTORY_FILE

BATCH_RECORD_FILE = "batch.json"
THUMBNAIL_FILE = "map_topdown.png"


@dataclass
class Job:
    """What a worker needs: the recording, where its run folder goes, the run config (a
    ``RunConfig``) and how many threads it may use."""

    spec: str
    name: str
    out_dir: str
    config: Any
    threads: int = 1


def run_status(folder: Path) -> str | None:
    """Status of the run in ``folder``: "complete", "interrupted", "failed", or None when it holds
    no summary. A summary without a "status" key comes from a run loop that writes summary.json
    only once a run has finished, so it counts as complete."""
    path = folder / SUMMARY_FILE
    if not path.is_file():
        return None
    try:
        summary = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return str(summary.get("status", "complete")) if isinstance(summary, dict) else None


def _supports_resume(run) -> bool:
    try:
        return "resume" in inspect.signature(run).parameters
    except (TypeError, ValueError):
        return False


def _ate(spec: str, out: Path, config) -> float | None:
    """ATE RMSE (m) of the run's trajectory against the dataset's ground truth, None without one."""
    from surfels.evaluation import ate_rmse
    from surfels.trajectory import read_tum_trajectory

    from objectfusion.datasets import open_dataset

    ds = open_dataset(spec, config.dataset)
    if not ds.has_ground_truth or not (out / TRAJECTORY_FILE).is_file():
        return None
    gt_t, gt_T = ds.ground_truth()
    est_t, est_T = read_tum_trajectory(out / TRAJECTORY_FILE)
    if len(est_t) < 2:
        return None
    return float(ate_rmse(est_t, est_T, gt_t, gt_T)["ate_rmse_m"])


def run_recording(job: Job) -> dict:
    """Run one recording into ``job.out_dir``; returns its batch record (never raises for a bad
    recording)."""
    limit_threads(job.threads)
    from surfels.trajectory import atomic_write_text

    from objectfusion.batch.thumbnail import write_topdown
    from objectfusion.run import run

    out = Path(job.out_dir)
    record: dict = {"name": job.name, "spec": job.spec, "status": "failed", "error": None, "traceback": None,
                    "ate_rmse_m": None, "wall_seconds": None, "resumed": False, "warnings": []}
    t0 = time.perf_counter()
    try:
        kwargs = {}
        if out.exists() and any(p.name != BATCH_RECORD_FILE for p in out.iterdir()):
            if _supports_resume(run):
                kwargs["resume"] = True
                record["resumed"] = True
            else:
                # This run loop cannot resume: start the recording again from an empty folder.
                shutil.rmtree(out)
        out.mkdir(parents=True, exist_ok=True)
        run(job.spec, out, job.config, **kwargs)
        status = run_status(out)
        record["status"] = status or "failed"
        if status != "complete":
            record["error"] = f"the run ended with status {status!r}"
    except Exception as exc:  # noqa: BLE001 - a failure is this recording's result, not the batch's
        record["error"] = f"{type(exc).__name__}: {exc}"
        record["traceback"] = traceback.format_exc()
    if record["status"] == "complete":
        # Extras for the report; their failure leaves the run complete and is noted.
        try:
            record["ate_rmse_m"] = _ate(job.spec, out, job.config)
        except Exception as exc:  # noqa: BLE001
            record["warnings"].append(f"ATE not computed: {type(exc).__name__}: {exc}")
        try:
            write_topdown(out, out / THUMBNAIL_FILE)
        except Exception as exc:  # noqa: BLE001
            record["warnings"].append(f"map thumbnail not written: {type(exc).__name__}: {exc}")
    record["wall_seconds"] = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / BATCH_RECORD_FILE, json.dumps(record, indent=2) + "\n")
    return record


def run_recording_task(job: Job) -> dict:
    """:func:`run_recording` as a Ray task: the thread caps go into the environment first, in case
    this worker process has not loaded torch yet (this module does not load it)."""
    set_thread_env(job.threads)
    return run_recording(job)
