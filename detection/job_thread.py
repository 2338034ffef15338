"""One job at a time on a background thread: the worker behind asynchronous detection
(:class:`~detection.scheduling.DetectionScheduler`) and the application's semantic stage.

:meth:`JobThread.submit` hands a job over unless one is still running (so at most one is in
flight and the caller never waits); :meth:`JobThread.take` returns the finished results, oldest
first, and the error a job raised, if any, for the caller to re-raise on its own thread.
``inline=True`` gives the same interface without a thread: :meth:`JobThread.submit` runs the job
on the caller's thread (its error is raised there) and keeps the result for :meth:`take`, so a
synchronous and an asynchronous caller are one code path.
"""

from __future__ import annotations

import threading
from typing import Any, Callable, Optional


class JobThread:
    """Runs ``run(job)`` for each submitted job on a daemon thread named ``name`` (or, with
    ``inline``, on the caller's thread inside :meth:`submit`). ``on_start``, when given, is called
    first thing on the worker thread (e.g. to lower its scheduling priority); never inline."""

    def __init__(self, run: Callable[[Any], Any], name: str, inline: bool = False,
                 on_start: Optional[Callable[[], Any]] = None) -> None:
        self._run = run
        self._on_start = on_start
        self._results: list = []
        self._error: Optional[BaseException] = None
        self._lock = threading.Lock()
        self._idle = threading.Event()
        self._idle.set()
        self._wake = threading.Event()
        self._job: Any = None
        self._closed = False
        self._thread = None if inline else threading.Thread(target=self._work, name=name, daemon=True)
        if self._thread is not None:
            self._thread.start()

    @property
    def busy(self) -> bool:
        """True while a job is in flight."""
        return not self._idle.is_set()

    def submit(self, job: Any) -> bool:
        """Start ``job``; False (job not taken) while another is in flight."""
        if self._closed:
            raise RuntimeError("JobThread.submit after close()")
        if self._thread is None:  # inline: run now, an error goes to the caller
            result = self._run(job)
            with self._lock:
                self._results.append(result)
            return True
        if self.busy:
            return False
        self._idle.clear()
        self._job = job
        self._wake.set()
        return True

    def _work(self) -> None:
        if self._on_start is not None:
            self._on_start()
        while True:
            self._wake.wait()
            self._wake.clear()
            job, self._job = self._job, None
            if job is not None:
                try:
                    result = self._run(job)
                    with self._lock:
                        self._results.append(result)
                except BaseException as err:  # handed to the caller by take()
                    with self._lock:
                        self._error = err
                finally:
                    # The result is stored before the thread turns idle: an idle thread's result
                    # is always in the next take().
                    self._idle.set()
            # close() sets _closed before waking us, so this check cannot miss it.
            if self._closed:
                return

    def take(self) -> tuple[list, Optional[BaseException]]:
        """The finished results (oldest first) and the error a job raised (or None); never blocks."""
        with self._lock:
            out, self._results = self._results, []
            error, self._error = self._error, None
        return out, error

    def wait_idle(self, timeout: Optional[float] = None) -> bool:
        """Wait (up to ``timeout`` s) until no job is in flight; False on time-out."""
        return self._idle.wait(timeout)

    def close(self) -> None:
        """Stop the thread after the job in flight; unfetched results stay in :meth:`take`."""
        if self._closed:
            return
        self._closed = True
        if self._thread is not None:
            self._wake.set()
            self._thread.join()
