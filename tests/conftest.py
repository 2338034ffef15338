"""Shared fixtures: the TUM sample (skipped when absent), one torch thread."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

import surfels  # noqa: F401  (sets how OpenMP threads wait before torch loads; see surfels/omp_wait.py)
import torch

# Two cores: keep torch from oversubscribing when several test modules use it.
torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))

REPO = Path(__file__).resolve().parents[1]
TUM_SAMPLE = REPO.parent / "shared" / "data" / "tum_fr1_xyz_250"


@pytest.fixture(scope="session")
def tum_sample() -> Path:
    if not (TUM_SAMPLE / "associations.txt").is_file():
        pytest.skip(f"TUM sample not present at {TUM_SAMPLE}")
    return TUM_SAMPLE


@pytest.fixture
def one_torch_thread():
    """Torch on one intra-op thread for the test (restored after): the test machine's cores are
    shared, and one thread keeps OpenMP from spin-waiting against the other processes."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
