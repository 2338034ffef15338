"""Local engine: N worker processes (spawned, so they share no state with the parent), each
importing the pipeline once and then running one recording after another.

The workers are started before the parent does anything slow (:class:`WorkerPool` is created
before the run config is loaded), so their imports overlap the parent's; with a few short
recordings the start-up is a large part of the time.

A worker that dies (killed for memory, a segfault in a native library) takes only its current
recording with it: that one is recorded as failed with the exit code, a fresh worker takes its
place, and the others go on. Ctrl-C terminates the workers.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
from dataclasses import dataclass
from multiprocessing.connection import wait
from pathlib import Path
from typing import Callable, Optional

from objectfusion.batch.recording import BATCH_RECORD_FILE, Job
from objectfusion.batch.threads import limit_threads, set_thread_env


def default_threads(workers: int) -> int:
    """Threads per local worker when the config names none: the cores shared out."""
    return max(1, (os.cpu_count() or 1) // max(1, workers))


def _worker(conn, threads: int) -> None:
    """A worker's life: thread limits (before torch loads), the pipeline's imports, then jobs
    until told to stop. Each job applies its own thread count as well."""
    set_thread_env(threads)
    try:
        limit_threads(threads)
        import objectfusion.run  # noqa: F401  (the slow imports, done while the parent starts up)
        from objectfusion.batch.recording import run_recording

        while True:
            job = conn.recv()
            if job is None:
                return
            conn.send(run_recording(job))
    except (EOFError, KeyboardInterrupt):
        return
    finally:
        conn.close()


def lost_record(job: Job, why: str) -> dict:
    """The failure record of a recording whose worker ended without one (also written to its folder)."""
    record = {"name": job.name, "spec": job.spec, "status": "failed", "error": why, "traceback": None,
              "ate_rmse_m": None, "wall_seconds": None, "resumed": False, "warnings": []}
    out = Path(job.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / BATCH_RECORD_FILE).write_text(json.dumps(record, indent=2) + "\n")
    return record


def _exit_reason(exitcode: int | None) -> str:
    why = f"killed by signal {-exitcode}" if exitcode is not None and exitcode < 0 else f"exit code {exitcode}"
    hint = " (out of memory?)" if exitcode == -9 else ""
    return f"worker process died without a result: {why}{hint}"


@dataclass
class _Worker:
    proc: mp.process.BaseProcess
    conn: object
    job: Optional[Job] = None


class WorkerPool:
    """``workers`` spawned worker processes with ``threads`` threads each, started on creation."""

    def __init__(self, workers: int, threads: int | None = None) -> None:
        if workers < 1:
            raise ValueError(f"--workers must be >= 1, got {workers}")
        self.size = workers
        self.threads = threads or default_threads(workers)
        self._ctx = mp.get_context("spawn")
        self._idle: list[_Worker] = [self._start() for _ in range(workers)]

    def _start(self) -> _Worker:
        parent, child = self._ctx.Pipe(duplex=True)
        proc = self._ctx.Process(target=_worker, args=(child, self.threads), name="objectfusion-batch-worker")
        proc.start()
        child.close()  # the worker holds the only other end: its death reads as EOF here
        return _Worker(proc, parent)

    def _stop(self, w: _Worker) -> None:
        try:
            w.conn.send(None)
        except (BrokenPipeError, OSError):
            pass
        w.proc.join(timeout=30)
        if w.proc.is_alive():
            w.proc.terminate()
            w.proc.join()
        w.conn.close()

    def run_jobs(self, jobs: list[Job], on_done: Callable[[dict], None]) -> None:
        """Run ``jobs`` on the pool; ``on_done(record)`` per recording as each finishes."""
        queue = list(jobs)
        busy: list[_Worker] = []

        def assign(w: _Worker) -> None:
            if queue:
                w.job = queue.pop(0)
                w.conn.send(w.job)
                busy.append(w)
            else:
                w.job = None
                self._idle.append(w)

        try:
            for w in list(self._idle):
                self._idle.remove(w)
                assign(w)
            while busy:
                # Wait on the pipes: a record is read before its worker is given the next job.
                ready = wait([w.conn for w in busy])
                for w in [w for w in busy if w.conn in ready]:
                    busy.remove(w)
                    try:
                        record = w.conn.recv()
                    except (EOFError, OSError):  # the worker died mid-recording
                        w.proc.join()
                        w.conn.close()
                        on_done(lost_record(w.job, _exit_reason(w.proc.exitcode)))
                        assign(self._start())
                        continue
                    on_done(record)
                    assign(w)
        finally:
            for w in busy:
                w.proc.terminate()
                w.proc.join()
                w.conn.close()

    def close(self) -> None:
        for w in self._idle:
            self._stop(w)
        self._idle = []

    def __enter__(self) -> "WorkerPool":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def run_jobs(jobs: list[Job], workers: int, on_done: Callable[[dict], None]) -> None:
    """Run ``jobs`` on a pool of ``workers`` processes started for them."""
    if not jobs:
        return
    with WorkerPool(min(workers, len(jobs)), max(j.threads for j in jobs)) as pool:
        pool.run_jobs(jobs, on_done)
