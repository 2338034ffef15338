"""Thread limits of a worker process, set before torch loads."""

from __future__ import annotations

import os

_ENV_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def set_thread_env(threads: int) -> None:
    """Environment caps for the OpenMP/BLAS pools; they take effect only in a process that has not
    loaded torch yet (a worker's first act)."""
    for var in _ENV_VARS:
        os.environ[var] = str(max(1, int(threads)))


def limit_threads(threads: int) -> None:
    """Cap this process's torch and OpenCV threads, so N workers on N cores do not each start one
    thread per core and fight over them."""
    set_thread_env(threads)
    import cv2
    import torch

    torch.set_num_threads(max(1, int(threads)))
    cv2.setNumThreads(max(1, int(threads)))
