"""How many threads torch, OpenCV and onnxruntime may use in a run (``runtime`` config section).

Set once when a run starts. Each library defaults to one thread per core, and a run has up to four
threads of its own busy at once (SLAM loop, frame reader, image writer, detection worker); on a
2-core machine the defaults would put ~8 runnable threads on 2 cores, and torch's OpenMP pool,
whose threads wait for each other at the end of every kernel, is slowed most by such contention.

How those OpenMP threads wait cannot be set here: libgomp reads it from the environment once, when
torch loads, so ``import surfels`` sets it (a bounded spin, ``GOMP_SPINCOUNT``; measurements in
:mod:`surfels.omp_wait`) and :class:`ThreadBudget` only records it. onnxruntime's own pool never
spins (``allow_spinning`` off in :mod:`detection.onnx_model`), so the detector's threads do not
hold cores against torch's.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import cv2
import torch

from objectfusion.config.schema import RuntimeConfig


@dataclass
class ThreadBudget:
    """Threads per library chosen for a run (recorded in summary.json)."""

    torch: int
    opencv: int
    onnx: int
    omp_wait_policy: str

    def to_dict(self) -> dict:
        return {"torch": self.torch, "opencv": self.opencv, "onnx": self.onnx, "omp_wait_policy": self.omp_wait_policy}


def apply_thread_budget(runtime: RuntimeConfig, asynchronous_detection: bool) -> ThreadBudget:
    """Set torch's and OpenCV's thread counts from ``runtime`` (0 = one per core) and return them
    with the onnxruntime intra-op threads the detector should be built with (0 = one per core when
    detection runs synchronously, 1 on the worker beside the SLAM loop)."""
    cores = os.cpu_count() or 1
    n_torch = runtime.torch_threads or cores
    n_cv = runtime.opencv_threads or cores
    n_onnx = runtime.onnx_threads or (1 if asynchronous_detection else cores)
    if torch.get_num_threads() != n_torch:
        torch.set_num_threads(n_torch)
    cv2.setNumThreads(n_cv)
    return ThreadBudget(n_torch, n_cv, n_onnx, _omp_waiting())


def _omp_waiting() -> str:
    """How OpenMP threads wait, as set in the environment (surfels/omp_wait.py)."""
    policy = os.environ.get("OMP_WAIT_POLICY")
    spin = os.environ.get("GOMP_SPINCOUNT")
    if policy is None and spin is None:
        return "(OpenMP default)"
    return " ".join(f"{k}={v}" for k, v in (("OMP_WAIT_POLICY", policy), ("GOMP_SPINCOUNT", spin)) if v is not None)


class SemanticCoreYield:
    """While a semantic job runs on the worker thread (asynchronous detection), the SLAM loop's
    torch pool runs one thread fewer, so that the loop's kernels and the detector do not share the
    cores: an OpenMP kernel split over every core waits at its end for the chunk whose thread the
    worker preempted. ``update(busy)`` is called before each frame; it changes torch's thread
    count only when the state changes. Disabled (or with one torch thread) it does nothing."""

    def __init__(self, torch_threads: int, enabled: bool) -> None:
        self.full = int(torch_threads)
        self.reduced = max(1, self.full - 1)
        self.enabled = bool(enabled) and self.reduced < self.full
        self._now = self.full
        self.frames_reduced = 0  # frames stepped with the reduced pool (summary.json's threads)

    def update(self, worker_busy: bool) -> None:
        if not self.enabled:
            return
        want = self.reduced if worker_busy else self.full
        self.frames_reduced += want == self.reduced
        if want != self._now:
            torch.set_num_threads(want)
            self._now = want

    def restore(self) -> None:
        """Back to the full pool (the run ends, or the worker stops)."""
        if self.enabled and self._now != self.full:
            torch.set_num_threads(self.full)
            self._now = self.full
