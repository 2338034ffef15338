"""Pieces of one object seen as two targets: partly overlapping 3D boxes whose union is hardly
larger than the larger of the two along any axis.

On real frames one object is often labelled in pieces: a chair's back by one detector box and its
seat by another, a monitor's top edge by a box that slid up. The two surfel boxes then overlap
partly, and their IoU is small (the pieces are of different sizes), so the IoU rule misses them.
What marks them as one object is that together they are no bigger than one of them: along every
axis the union of the two intervals is at most ``1 + max_growth`` times the longer interval. Two
separate objects of a kind side by side (two chairs at a desk, two monitors) double the union
along the axis that separates them, and objects that do not touch do not overlap at all.

A box mostly *inside* the other (``contained >= fragment_min_contained``) is left to the
fragment rule of ``GlobalTargetMap.merge_overlapping``: a swollen box (a few stray surfels)
contains its neighbours without being the same object.
"""

from __future__ import annotations

import numpy as np


def overlapping_pieces(lo: np.ndarray, hi: np.ndarray, inter: np.ndarray, contained: np.ndarray, max_growth: float,
                       fragment_min_contained: float) -> np.ndarray:
    """(N, N) bool: boxes i and j are pieces of one object (see the module docstring).

    lo, hi: (N, 3) box corners, metres; inter: (N, N) intersection volumes, m^3; contained: (N, N)
    intersection / the smaller volume. max_growth < 0 disables (all False).
    """
    n = len(lo)
    if max_growth < 0 or n == 0:
        return np.zeros((n, n), dtype=bool)
    length = hi - lo
    union = np.maximum(hi[:, None], hi[None]) - np.minimum(lo[:, None], lo[None])  # (N, N, 3)
    longer = np.maximum(length[:, None], length[None])
    small_growth = (union <= (1.0 + max_growth) * longer + 1e-12).all(axis=2)
    return small_growth & (inter > 0) & (contained < fragment_min_contained) & ~np.eye(n, dtype=bool)
