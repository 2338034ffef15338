"""``objectfusion batch``: name the recordings, skip the finished ones, run the rest on local
workers or Ray, and write the report."""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from objectfusion.batch.recording import Job, run_status
from objectfusion.batch.report import write_report
from objectfusion.batch.specs import Recording, recordings


@dataclass
class BatchResult:
    recordings: list[Recording]
    rows: list[dict]
    skipped: list[str]  # names of recordings found complete and not run again
    ran: list[str]

    @property
    def failed(self) -> list[dict]:
        return [r for r in self.rows if r["status"] != "complete"]


def _threads(config, workers: int, ray: str | None) -> int:
    cpus = config.batch.cpus_per_recording
    if cpus is not None:
        return max(1, int(cpus))
    if ray:
        return 1
    from objectfusion.batch.local_pool import default_threads

    return default_threads(workers)


def run_batch(specs: list[str], out_dir: str | Path, config, *, workers: int = 1, ray: str | None = None,
              progress: bool = True, pool=None) -> BatchResult:
    """Run every recording of ``specs`` into ``out_dir/NAME`` with ``config`` (a RunConfig) and
    write ``out_dir/report.csv`` and ``report.html``. Recordings whose folder holds a complete run
    are skipped; a failing recording is recorded and the others go on. ``pool``: a started
    :class:`~objectfusion.batch.local_pool.WorkerPool` to use instead of starting one."""
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    out = Path(out_dir)
    recs = recordings(specs)
    out.mkdir(parents=True, exist_ok=True)
    worker_config = copy.deepcopy(config)
    worker_config.output.progress = False  # one bar over recordings, not one per worker
    threads = _threads(config, workers, ray)
    todo = [r for r in recs if run_status(out / r.name) != "complete"]
    skipped = [r.name for r in recs if r not in todo]
    jobs = [Job(spec=r.spec, name=r.name, out_dir=str(out / r.name), config=worker_config, threads=threads)
            for r in todo]
    bar = tqdm(total=len(recs), initial=len(skipped), unit="recording", desc="batch", disable=not progress)
    failures = []

    def on_done(record: dict) -> None:
        if record.get("status") != "complete":
            failures.append(record["name"])
        bar.set_postfix(failed=len(failures), refresh=False)
        bar.update(1)

    try:
        if jobs and ray:
            from objectfusion.batch import ray_pool

            ray_pool.run_jobs(jobs, ray, config.batch, on_done)
        elif jobs and pool is not None:
            pool.run_jobs(jobs, on_done)
        elif jobs:
            from objectfusion.batch import local_pool

            local_pool.run_jobs(jobs, workers, on_done)
    finally:
        bar.close()
        rows = write_report(recs, out)
    return BatchResult(recs, rows, skipped, [r.name for r in todo])
