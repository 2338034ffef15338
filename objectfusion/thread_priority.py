"""Lower the scheduling priority of a run's background threads (frame reader, image writer,
semantic worker) below the SLAM loop's (``runtime.background_nice``).

On a machine with few cores the background threads compete with the SLAM loop's torch threads:
at equal priority the scheduler gives a decoding or detecting thread an equal share of a core
while a parallel torch kernel waits for its slowest part. A higher nice value makes them take
mostly the time the loop leaves idle (its serial Python, NumPy and OpenCV stretches, when torch's
OpenMP threads sleep), which is what EnvSLAM means by tracking never waiting for the semantic
stage. The reader and the writer stay bounded by their queues, so a starved one slows the loop
instead of falling behind without limit.

Linux sets nice values per thread (``setpriority`` on the thread's id); elsewhere, or where the
call is refused, the thread keeps its priority. An unprivileged process may only raise nice values.
"""

from __future__ import annotations

import logging
import os
import sys
import threading

log = logging.getLogger(__name__)


def lower_current_thread_priority(increment: int) -> int:
    """Raise the calling thread's nice value by ``increment`` (>= 0; 0 does nothing). Returns the
    nice value it runs at afterwards (0 where thread priorities cannot be read)."""
    if increment <= 0 or not _per_thread_nice():
        return _nice_of(0)
    tid = threading.get_native_id()
    try:
        os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + int(increment)))
    except OSError as exc:  # e.g. a sandbox that forbids it: the run goes on at the same priority
        log.debug("could not lower the priority of thread %s: %s", threading.current_thread().name, exc)
    return _nice_of(tid)


def _per_thread_nice() -> bool:
    # Only Linux gives each thread its own nice value addressed by its id; elsewhere the same call
    # would name a process.
    return sys.platform.startswith("linux") and hasattr(os, "setpriority") and hasattr(threading, "get_native_id")


def _nice_of(tid: int) -> int:
    try:
        return os.getpriority(os.PRIO_PROCESS, tid) if hasattr(os, "getpriority") else 0
    except OSError:
        return 0


def priority_lowering(increment: int):
    """A no-argument callable that lowers the priority of the thread calling it by ``increment``
    (None when ``increment`` is 0): the ``on_start`` hook of the background threads."""
    if int(increment) <= 0:
        return None
    return lambda: lower_current_thread_priority(int(increment))
