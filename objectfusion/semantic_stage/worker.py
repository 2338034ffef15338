"""The semantic stage's detection and target-map update for one selected frame at a time, inline
or on a worker thread (EnvSLAM: tracking never waits for the network).

A job is a snapshot of what the two steps need, taken when the frame is selected: its colour image,
depth, pose and identity. The worker runs the detector (through a synchronous
:class:`~detection.scheduling.DetectionScheduler`, for the class filter and frame tagging) and
fuses the boxes into the :class:`~objectfusion.targets.target_map.GlobalTargetMap` with that
frame's depth and pose (Algorithms 1-2), then runs the pipeline's ``follow_up`` on the fused
boxes: the half of the labelling (Algorithms 3-4) that reads only the job's render snapshot (which
surfels each box labels). What writes the map's per-surfel channels (fusing those observations,
eq. 16-18) and the segmentation masks read from them run on the loop's thread when the result is
applied, at a frame boundary: the SLAM loop grows and compacts the map every frame, so the
snapshot names surfels by stable ids (:mod:`objectfusion.labelling.surfel_ids`) that are turned
into the rows they have then.

Ownership of the target map (and of what ``follow_up`` uses: the dynamic tracks, the labeller's
random generator): while a job is in flight only the worker touches it; the pipeline reads it
(geometry updates, objects) only after :meth:`poll` / :meth:`drain` returned the job's result and
before it submits the next one, and at most one job is in flight, so the two threads never use it
at the same time.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable, Optional

import numpy as np

from detection.job_thread import JobThread
from detection.scheduling import DetectionScheduler
from detection.types import Detection
from surfels.camera import Intrinsics

from objectfusion.targets.boxes import Box
from objectfusion.targets.target_map import GlobalTargetMap


@dataclass
class SemanticJob:
    """What the semantic stage needs of a selected frame: its identity, colour (HxWx3 uint8 RGB),
    depth (HxW float32 metres) and pose (4x4 T_wc, metres)."""

    index: int
    timestamp: float
    source_index: int
    color: np.ndarray
    depth: np.ndarray
    pose: np.ndarray
    # Per target id, the fraction of its surfels front-most in the map rendered at ``pose`` (taken
    # on the loop's thread at submission: the visibility confirmation of the target map).
    rendered_fraction: Optional[dict] = None
    # HxW int target id of the labelled surfel each pixel of that render shows (0 none; the map's
    # resolution; taken with rendered_fraction): association through the surfels a box shows.
    rendered_instances: Optional[np.ndarray] = None
    # What ``follow_up`` needs of the map at ``pose`` (the pipeline's render snapshot), or None.
    view: Any = None
    # HxW bool at the map's (fusion) resolution: the frame's pixels showing moving objects (the
    # engine's dynamic mask), which must not label the static surfels rendered behind them.
    dynamic_mask: Optional[np.ndarray] = None


@dataclass
class SemanticResult:
    """A job's detections (class-filtered) and fused boxes with target ids; detector / target-map
    milliseconds."""

    job: SemanticJob
    raw: list[Detection]
    fused: list[Box]
    detector_ms: float
    targets_ms: float
    # ``follow_up(job, fused)``'s return value (None without one) and its milliseconds.
    follow_up: Any = None
    follow_up_ms: float = 0.0


class SemanticWorker:
    """Detection + target-map update, inline (``asynchronous=False``: :meth:`submit` returns after
    the job ran) or on one worker thread (at most one job in flight; :meth:`submit` refuses a job
    while busy). Errors on the worker are re-raised by the next :meth:`poll` / :meth:`drain`.
    ``follow_up(job, fused boxes)``, when given, runs after the target-map update, on the same
    thread; its result travels in :attr:`SemanticResult.follow_up`."""

    def __init__(self, scheduler: DetectionScheduler, targets: GlobalTargetMap, intrinsics: Intrinsics,
                 asynchronous: bool, follow_up: Optional[Callable[[SemanticJob, list], Any]] = None,
                 on_start: Optional[Callable[[], Any]] = None) -> None:
        if scheduler.asynchronous or scheduler.every_n != 1:
            raise ValueError("SemanticWorker needs a synchronous DetectionScheduler with every_n=1 "
                             "(frame selection and threading are the worker's)")
        self.scheduler = scheduler
        self.targets = targets
        self.intrinsics = intrinsics
        self.asynchronous = bool(asynchronous)
        self.follow_up = follow_up
        self.submitted = self.dropped_busy = 0
        self._unapplied: set[int] = set()  # frames submitted whose results poll() has not returned
        self._closed = False
        # on_start: run first on the worker thread (the pipeline lowers its priority there).
        self._jobs = JobThread(self._run, "semantic-worker", inline=not self.asynchronous, on_start=on_start)

    @property
    def busy(self) -> bool:
        return self._jobs.busy

    def _run(self, job: SemanticJob) -> SemanticResult:
        self.scheduler.submit(job.index, job.timestamp, job.color)
        (batch,) = self.scheduler.poll()
        t0 = time.perf_counter()
        fused = self.targets.update(batch.detections, job.depth, job.pose, self.intrinsics, job.index,
                                    rendered_fraction=job.rendered_fraction,
                                    rendered_instances=job.rendered_instances)
        t1 = time.perf_counter()
        extra = self.follow_up(job, fused) if self.follow_up is not None else None
        return SemanticResult(job, list(batch.detections), fused, batch.ms, (t1 - t0) * 1e3, extra,
                              (time.perf_counter() - t1) * 1e3)

    def submit(self, job: SemanticJob) -> bool:
        """Run ``job`` (now, or on the worker); False when the worker is busy (job dropped)."""
        if self._closed:
            raise RuntimeError("SemanticWorker.submit after close()")
        self._unapplied.add(job.index)  # before the job can finish and be polled
        if not self._jobs.submit(job):
            self._unapplied.discard(job.index)
            self.dropped_busy += 1
            return False
        self.submitted += 1
        return True

    def poll(self) -> list[SemanticResult]:
        """Finished results (oldest first); never blocks."""
        out, error = self._jobs.take()
        self._unapplied.difference_update(r.job.index for r in out)
        if error is not None:
            self._unapplied.clear()
            raise RuntimeError("the semantic stage failed on the worker thread") from error
        return out

    def in_flight(self) -> set[int]:
        """Indices of the frames submitted whose results :meth:`poll` has not returned yet."""
        return set(self._unapplied)

    def drain(self) -> list[SemanticResult]:
        """Wait for the job in flight, then return every finished result."""
        self._jobs.wait_idle()
        return self.poll()

    def close(self) -> None:
        """Stop the worker (after the job in flight)."""
        if self._closed:
            return
        self._closed = True
        self._jobs.close()
