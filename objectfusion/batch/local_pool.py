"""Local engine: N worker processes (spawned, so they share no state with the parent), each
importing the pipeline once and then running one recording after another.

A worker that dies (killed for memory, a segfault in a native library) takes only its current
recording with it: that one is recorded as failed with the exit code, a fresh worker takes its
place, and the others go on. Ctrl-C terminates the workers.
"""

from __future__ import annotations

import json
import multiprocessing as mp
from dataclasses import dataclass
from multiprocessing.connection import wait
from pathlib import Path
from typing import Callable, Optional

from objectfusion.batch.recording import BATCH_RECORD_FILE, Job
from objectfusion.batch.threads import set_thread_env


def _worker(conn, threads: int) -> None:
    """A worker's life: thread limits first (before torch loads), then jobs until told to stop."""
    set_thread_env(threads)
    from objectfusion.batch.recording import run_recording

    try:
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


def run_jobs(jobs: list[Job], workers: int, on_done: Callable[[dict], None]) -> None:
    """Run ``jobs`` on at most ``workers`` processes; ``on_done(record)`` per recording."""
    if not jobs:
        return
    ctx = mp.get_context("spawn")
    queue = list(jobs)
    threads = max(j.threads for j in jobs)
    pool: list[_Worker] = []

    def start() -> _Worker:
        parent, child = ctx.Pipe(duplex=True)
        proc = ctx.Process(target=_worker, args=(child, threads), name="objectfusion-batch-worker")
        proc.start()
        child.close()  # the worker holds the only other end: its death reads as EOF here
        w = _Worker(proc, parent)
        pool.append(w)
        return w

    def assign(w: _Worker) -> None:
        if queue:
            w.job = queue.pop(0)
            w.conn.send(w.job)
        else:
            w.job = None
            w.conn.send(None)
            w.proc.join()
            w.conn.close()
            pool.remove(w)

    try:
        for _ in range(min(max(1, workers), len(queue))):
            assign(start())
        while pool:
            # Wait on the pipes: a record is read before its worker is given the next job.
            ready = wait([w.conn for w in pool])
            for w in [w for w in pool if w.conn in ready]:
                try:
                    record = w.conn.recv()
                except (EOFError, OSError):  # the worker died mid-recording
                    w.proc.join()
                    w.conn.close()
                    pool.remove(w)
                    on_done(lost_record(w.job, _exit_reason(w.proc.exitcode)))
                    if queue:
                        assign(start())
                    continue
                on_done(record)
                assign(w)
    finally:
        for w in pool:
            w.proc.terminate()
            w.proc.join()
            w.conn.close()
