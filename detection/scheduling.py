"""When the detector runs, on which thread, and which classes may leave the detection stage.

- Frame selection: the detector runs on frames with ``frame_index % every_n == 0`` (the paper's
  frame-selection study: accuracy unchanged up to every 4th frame).
- Asynchronous mode (EnvSLAM's rule: the SLAM loop never waits for the network): detection runs
  on one worker thread; at most one frame is in flight. When the worker is still busy, a newly
  selected frame is dropped (not queued), so results never lag behind by a growing backlog. Each
  result is a :class:`DetectionBatch` tagged with the frame index and timestamp it was computed
  on, so fusion uses that frame's pose, not the current one.
- Scene-context class filter (EnvSLAM removes classes known to be absent): ``allow`` (empty = all)
  and ``deny`` lists of COCO-80 names; a removed class never leaves the scheduler.

Typical loop::

    sched = DetectionScheduler(detector, every_n=4, asynchronous=True, deny=["person"])
    for frame in frames:
        sched.submit(frame.index, frame.timestamp, frame.color)
        for batch in sched.poll():
            fuse(batch.frame_index, batch.detections)   # pose of batch.frame_index
        track_and_map(frame)
    for batch in sched.drain():
        fuse(batch.frame_index, batch.detections)
    sched.close()
"""

from __future__ import annotations

import inspect
import time
from dataclasses import dataclass, replace
from typing import Iterable, Optional

import numpy as np

from detection.base import Detector
from detection.job_thread import JobThread
from detection.types import Detection
from detection.vocabulary import COCO80


@dataclass
class DetectionBatch:
    """The detections of one frame: frame_index / timestamp (seconds) of the frame the detector
    saw, its detections (class-filtered, frame_index set), and the detector's wall time in ms."""

    frame_index: int
    timestamp: float
    detections: list[Detection]
    ms: float


class ClassFilter:
    """Keeps detections whose class is allowed (``allow`` empty = every class) and not denied."""

    def __init__(self, allow: Iterable[str] = (), deny: Iterable[str] = ()):
        self.allow = frozenset(allow)
        self.deny = frozenset(deny)
        for field_name, names in (("allow", self.allow), ("deny", self.deny)):
            bad = sorted(n for n in names if n not in COCO80)
            if bad:
                raise ValueError(f"class filter {field_name}: {bad} are not COCO-80 class names")

    def keeps(self, class_name: str) -> bool:
        return (not self.allow or class_name in self.allow) and class_name not in self.deny

    def __call__(self, detections: Iterable[Detection]) -> list[Detection]:
        return [d for d in detections if self.keeps(d.class_name)]


def _accepts_frame_identity(detector) -> bool:
    """Whether ``detector.detect`` takes frame_index= / timestamp= (user detectors may not)."""
    try:
        params = inspect.signature(detector.detect).parameters
    except (TypeError, ValueError):
        return True
    return ("frame_index" in params and "timestamp" in params) or any(
        p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())


class DetectionScheduler:
    """Runs ``detector`` on every ``every_n``-th submitted frame, inline or on a worker thread.

    submit() never blocks in asynchronous mode; poll() returns finished batches (oldest first);
    drain() waits for the frame in flight; close() stops the worker. Errors raised by the detector
    on the worker are re-raised by the next poll()/drain().
    Counters: ``submitted`` (frames offered), ``selected`` (frames due by every_n), ``run``
    (frames given to the detector) and ``dropped_busy`` (selected frames dropped, worker busy).
    """

    def __init__(self, detector: Detector, every_n: int = 4, asynchronous: bool = False,
                 allow: Iterable[str] = (), deny: Iterable[str] = ()):
        if int(every_n) < 1:
            raise ValueError(f"every_n must be >= 1, got {every_n}")
        self.detector = detector
        self.every_n = int(every_n)
        self.asynchronous = bool(asynchronous)
        self.class_filter = ClassFilter(allow, deny)
        self._pass_identity = _accepts_frame_identity(detector)
        self.submitted = self.selected = self.run = self.dropped_busy = 0
        self._closed = False
        self._jobs = JobThread(lambda job: self._run_detector(*job), "detection-worker", inline=not self.asynchronous)

    def is_selected(self, frame_index: int) -> bool:
        """Whether frame ``frame_index`` is due for detection (frame_index % every_n == 0)."""
        return int(frame_index) % self.every_n == 0

    @property
    def busy(self) -> bool:
        """True while a frame is in flight on the worker."""
        return self._jobs.busy

    def _run_detector(self, frame_index: int, timestamp: float, rgb: np.ndarray) -> DetectionBatch:
        start = time.perf_counter()
        if self._pass_identity:
            found = self.detector.detect(rgb, frame_index=frame_index, timestamp=timestamp)
        else:
            found = self.detector.detect(rgb)
        ms = (time.perf_counter() - start) * 1e3
        kept = [replace(d, frame_index=frame_index) for d in self.class_filter(found)]
        return DetectionBatch(frame_index, timestamp, kept, ms)

    def submit(self, frame_index: int, timestamp: float, rgb: np.ndarray) -> bool:
        """Offer a frame; returns True when the detector runs (ran) on it.

        Not selected by every_n -> False. Asynchronous and the worker busy -> dropped, False.
        In asynchronous mode the image is copied, so the caller may reuse its buffer.
        """
        if self._closed:
            raise RuntimeError("DetectionScheduler.submit after close()")
        self.submitted += 1
        if not self.is_selected(frame_index):
            return False
        self.selected += 1
        if self.asynchronous:
            rgb = np.array(rgb, copy=True)
        if not self._jobs.submit((int(frame_index), float(timestamp), rgb)):
            self.dropped_busy += 1
            return False
        self.run += 1
        return True

    def _take(self) -> list[DetectionBatch]:
        out, error = self._jobs.take()
        if error is not None:
            raise RuntimeError(f"detector {getattr(self.detector, 'name', self.detector)!r} failed on the "
                               "worker thread") from error
        return out

    def poll(self) -> list[DetectionBatch]:
        """Finished batches since the last poll (oldest first); never blocks."""
        return self._take()

    def drain(self, timeout: Optional[float] = None) -> list[DetectionBatch]:
        """Wait (up to ``timeout`` s) for the frame in flight, then return all finished batches."""
        if not self._jobs.wait_idle(timeout):
            raise TimeoutError(f"detection still running after {timeout} s")
        return self._take()

    def close(self) -> None:
        """Stop the worker thread (after the frame in flight). Unpolled results stay pollable."""
        if self._closed:
            return
        self._closed = True
        self._jobs.close()

    def __enter__(self) -> "DetectionScheduler":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
