"""Local engine: one fresh worker process per recording (spawned, so no state is shared with the
parent or between recordings), at most N at a time.

A recording whose process dies without a result (killed for memory, a segfault in a native
library) is recorded as failed with the exit code; the others go on. Ctrl-C terminates the
workers.
"""

from __future__ import annotations

import json
import multiprocessing as mp
from multiprocessing.connection import wait
from pathlib import Path
from typing import Callable

from objectfusion.batch.recording import BATCH_RECORD_FILE, Job, run_recording
from objectfusion.batch.threads import set_thread_env


def _child(job: Job, conn) -> None:
    set_thread_env(job.threads)
    try:
        conn.send(run_recording(job))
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


def run_jobs(jobs: list[Job], workers: int, on_done: Callable[[dict], None]) -> None:
    """Run ``jobs`` with at most ``workers`` processes at once; ``on_done(record)`` per recording."""
    ctx = mp.get_context("spawn")
    queue = list(jobs)
    running: list = []  # (process, parent end of the pipe, job)
    try:
        while queue or running:
            while queue and len(running) < max(1, workers):
                job = queue.pop(0)
                recv, send = ctx.Pipe(duplex=False)
                proc = ctx.Process(target=_child, args=(job, send), name=f"objectfusion-batch-{job.name}")
                proc.start()
                send.close()  # the child holds the only writing end: its exit means EOF here
                running.append((proc, recv, job))
            # Wait on the pipes, not the processes: a child blocks on a full pipe until its record
            # is read, so reading comes before joining.
            ready = wait([entry[1] for entry in running])
            for entry in [e for e in running if e[1] in ready]:
                running.remove(entry)
                proc, recv, job = entry
                try:
                    record = recv.recv()
                except (EOFError, OSError):  # the process ended without sending its record
                    record = None
                proc.join()
                recv.close()
                on_done(record if record is not None else lost_record(job, _exit_reason(proc.exitcode)))
    finally:
        for proc, recv, _ in running:
            proc.terminate()
            proc.join()
            recv.close()
