"""Merging the two copies of a surface after a loop closure (surfels.surfel_merge): known answers
on a synthetic double wall."""

from __future__ import annotations

import numpy as np
import torch

from surfels.map import SurfelMap
from surfels.surfel_merge import SurfelMergeConfig, in_view, merge_copies


def _wall(m: SurfelMap, z: float, conf: float, t: int, spacing: float = 0.01, n: int = 10, normal=(0.0, 0.0, -1.0)) -> None:
    """An n x n grid of surfels on the plane z (metres), facing -z, radius 1 cm."""
    g = (np.arange(n) - n / 2) * spacing
    x, y = np.meshgrid(g, g)
    pos = torch.tensor(np.stack([x.ravel(), y.ravel(), np.full(n * n, z)], 1), dtype=torch.float32)
    k = n * n
    m.append(pos, torch.tensor([normal], dtype=torch.float32).repeat(k, 1), torch.full((k, 3), 0.5),
             torch.full((k,), 0.01), torch.full((k,), conf), t)


def test_two_copies_5mm_apart_become_one_layer_at_the_confidence_weighted_depth():
    m = SurfelMap(capacity=64)
    _wall(m, 2.000, conf=30.0, t=0)     # old (inactive) copy, confident
    _wall(m, 2.005, conf=10.0, t=100)   # new (active) copy, 5 mm behind
    n = len(m) // 2
    source = torch.arange(len(m)) >= n
    remap, merged = merge_copies(m, source, ~source, SurfelMergeConfig())
    assert merged == n and len(m) == n
    assert (remap[:n] == torch.arange(n)).all() and (remap[n:] == -1).all()
    # (30 * 2.000 + 10 * 2.005) / 40 = 2.00125 m; confidences add; times span both copies
    assert torch.allclose(m.position[:, 2], torch.full((n,), 2.00125), atol=1e-6)
    assert torch.allclose(m.confidence, torch.full((n,), 40.0))
    assert int(m.t.min()) == 100 and int(m.t0.max()) == 0


def test_a_separate_surface_a_normal_apart_and_the_copy_own_neighbours_stay():
    m = SurfelMap(capacity=256)
    _wall(m, 2.00, conf=30.0, t=0)
    _wall(m, 2.03, conf=10.0, t=100)  # 3 cm behind: another surface, not a copy
    n = 100
    source = torch.arange(len(m)) >= n
    remap, merged = merge_copies(m, source, ~source, SurfelMergeConfig())
    assert merged == 0 and remap is None and len(m) == 2 * n
    # facing the other way (a thin board's back), 2 mm apart: not merged either
    m2 = SurfelMap(capacity=256)
    _wall(m2, 2.000, conf=30.0, t=0)
    _wall(m2, 2.002, conf=10.0, t=100, normal=(0.0, 0.0, 1.0))
    _, merged = merge_copies(m2, torch.arange(len(m2)) >= n, torch.arange(len(m2)) < n, SurfelMergeConfig())
    assert merged == 0
    # one copy alone: its neighbours (1 cm apart, radius 1 cm, overlapping discs) never merge
    m3 = SurfelMap(capacity=256)
    _wall(m3, 2.0, conf=30.0, t=0)
    _, merged = merge_copies(m3, torch.ones(n, dtype=torch.bool), torch.zeros(n, dtype=torch.bool), SurfelMergeConfig())
    assert merged == 0 and len(m3) == n


def test_in_view_selects_the_frustum():
    m = SurfelMap(capacity=8)
    pos = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [5.0, 0.0, 1.0], [0.0, 0.0, 9.0]])
    m.append(pos, torch.tensor([[0.0, 0.0, -1.0]]).repeat(4, 1), torch.zeros(4, 3), torch.full((4,), 0.01), torch.ones(4), 0)
    got = in_view(m, np.eye(4), 64, 48, 50.0, 50.0, 31.5, 23.5, max_depth_m=4.0)
    assert got.tolist() == [True, False, False, False]


def test_the_tolerance_grows_with_depth_as_fusion_association():
    """1 cm + 2 % of the distance from the closing camera: copies 3 cm apart are one surface 2 m
    away (tolerance 5 cm), two surfaces 0.5 m away (2 cm)."""
    for z, expect in ((2.0, 100), (0.5, 0)):
        m = SurfelMap(capacity=256)
        _wall(m, z, conf=30.0, t=0)
        _wall(m, z + 0.03, conf=10.0, t=100)
        source = torch.arange(len(m)) >= 100
        _, merged = merge_copies(m, source, ~source, SurfelMergeConfig(), eye=np.zeros(3))
        assert merged == expect
