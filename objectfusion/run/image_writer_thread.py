"""Runs the run folder's per-frame image writes (thumbnails, segmentation PNGs) on a writer thread.

PNG encoding (zlib) and JPEG encoding release the GIL, so they overlap the SLAM loop. Jobs run one
at a time in submission order; the queue is bounded (``depth`` jobs), so a writer that falls behind
slows the loop instead of holding an unbounded number of images in memory. An error raised by a
write is re-raised on the loop's thread by the next :meth:`submit` or by :meth:`close`, so a full
disk still stops the run.
"""

from __future__ import annotations

import queue
import threading
import time
from typing import Callable, Optional

_STOP = object()


class BackgroundWriter:
    """Calls ``write(*args)`` for each :meth:`submit` on a writer thread (``depth=0``: inline).

    ``write_ms``: milliseconds each write took; ``wait_ms``: milliseconds the loop was blocked in
    :meth:`submit` because the queue was full (what writing still costs the loop).
    """

    def __init__(self, write: Callable, depth: int = 8, on_start: Optional[Callable[[], object]] = None) -> None:
        self.depth = int(depth)
        self._on_start = on_start  # called first on the writer thread (e.g. lowers its priority)
        self.write_ms: list[float] = []
        self.wait_ms: list[float] = []
        self._write = write
        self._error: Optional[BaseException] = None
        self._queue: Optional[queue.Queue] = None
        self._thread: Optional[threading.Thread] = None
        if self.depth > 0:
            self._queue = queue.Queue(maxsize=self.depth)
            self._thread = threading.Thread(target=self._work, name="image-writer", daemon=True)
            self._thread.start()

    def _timed(self, args) -> None:
        t0 = time.perf_counter()
        self._write(*args)
        self.write_ms.append((time.perf_counter() - t0) * 1e3)

    def _work(self) -> None:
        if self._on_start is not None:
            self._on_start()
        while True:
            args = self._queue.get()
            try:
                if args is _STOP:
                    return
                if self._error is not None:
                    continue  # after a failure the remaining jobs are dropped; the error is reported
                self._timed(args)
            except BaseException as err:
                self._error = err
            finally:
                self._queue.task_done()

    def _raise(self) -> None:
        if self._error is not None:
            err, self._error = self._error, None
            raise err

    def submit(self, *args) -> None:
        """Queue ``write(*args)`` (or run it now when inline); re-raises an earlier write's error."""
        if self._queue is None:
            self._timed(args)
            return
        self._raise()
        t0 = time.perf_counter()
        self._queue.put(args)
        self.wait_ms.append((time.perf_counter() - t0) * 1e3)

    def flush(self) -> None:
        """Wait until every queued write is on disk (a checkpoint must not count images still in
        the queue as written); re-raises a write's error."""
        if self._queue is not None:
            self._queue.join()
        self._raise()

    def close(self) -> None:
        """Wait for the queued writes and stop the thread; re-raises a write's error."""
        if self._thread is not None:
            self._queue.put(_STOP)
            self._thread.join()
            self._thread = None
        self._raise()

    def __enter__(self) -> "BackgroundWriter":
        return self

    def __exit__(self, exc_type, *exc) -> None:
        if exc_type is None:
            self.close()
        else:  # the loop failed already: finish the writes, but do not mask its exception
            try:
                self.close()
            except BaseException:
                pass
