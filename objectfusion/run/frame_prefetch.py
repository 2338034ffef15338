"""Frames decoded ahead of the SLAM loop on a reader thread, through a bounded queue.

Decoding a 640x480 colour + depth PNG pair costs several milliseconds of OpenCV/zlib work that
releases the GIL, so it runs beside the SLAM step instead of before it. The queue holds at most
``depth`` decoded frames (memory stays bounded however far the reader gets ahead). Frames come out
in the dataset's order; an error the reader hits (a missing or malformed file with
``dataset.on_bad_frame: error``) is raised to the consumer when it asks for that frame, after
every frame before it was delivered, with the reader's own exception (so a ``DatasetError`` stays
a ``DatasetError`` naming the file).
"""

from __future__ import annotations

import queue
import threading
import time
from typing import Callable, Iterable, Iterator, Optional

_END = object()


class FramePrefetcher:
    """Iterates ``frames`` (any iterable, typically a ``Dataset``) ``depth`` frames ahead on a
    reader thread; ``depth=0`` iterates on the caller's thread.

    ``read_ms``: milliseconds the reader spent producing each frame; ``wait_ms``: milliseconds the
    consumer waited for each frame (what reading still costs the loop). Use as a context manager
    (or call :meth:`close`) so that a loop that stops early also stops the reader.
    """

    def __init__(self, frames: Iterable, depth: int = 4, on_start: Optional[Callable[[], object]] = None) -> None:
        self.depth = int(depth)
        self._on_start = on_start  # called first on the reader thread (e.g. lowers its priority)
        self.read_ms: list[float] = []
        self.wait_ms: list[float] = []
        self._frames = frames
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self._queue: Optional[queue.Queue] = None
        if self.depth > 0:
            self._queue = queue.Queue(maxsize=self.depth)
            self._thread = threading.Thread(target=self._read, name="frame-reader", daemon=True)
            self._thread.start()

    def _put(self, item) -> bool:
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _read(self) -> None:
        if self._on_start is not None:
            self._on_start()
        it = iter(self._frames)
        while not self._stop.is_set():
            t0 = time.perf_counter()
            try:
                frame = next(it)
            except StopIteration:
                self._put((_END, None))
                return
            except BaseException as err:  # handed to the consumer at this position
                self._put((None, err))
                return
            self.read_ms.append((time.perf_counter() - t0) * 1e3)
            if not self._put((frame, None)):
                return

    def __iter__(self) -> Iterator:
        if self._queue is None:
            it = iter(self._frames)
            while True:
                t0 = time.perf_counter()
                try:
                    frame = next(it)
                except StopIteration:
                    return
                ms = (time.perf_counter() - t0) * 1e3
                self.read_ms.append(ms)
                self.wait_ms.append(ms)
                yield frame
        while True:
            t0 = time.perf_counter()
            frame, err = self._queue.get()
            self.wait_ms.append((time.perf_counter() - t0) * 1e3)
            if err is not None:
                self.close()
                raise err
            if frame is _END:
                self.close()
                return
            yield frame

    def close(self) -> None:
        """Stop the reader thread (frames it decoded but nobody took are dropped)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None

    def __enter__(self) -> "FramePrefetcher":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
