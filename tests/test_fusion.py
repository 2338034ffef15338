"""ElasticFusion surfel fusion: measurement maps, association, weighted averaging, bounded growth, cleaning."""

import math

import numpy as np
import pytest
import torch

from surfels.camera import Intrinsics
from surfels.config import FusionConfig, MapConfig
from surfels.fusion import SurfelFusion, clean_map
from surfels.map import SurfelMap
from surfels.preprocess import MeasurementBuilder

INTR = Intrinsics(160, 120, 130.0, 130.0, 79.5, 59.5)
GRAY = np.full((120, 160, 3), 128, np.uint8)


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """Run single-threaded: on a shared 2-core machine torch's thread pool mostly waits on busy
    cores (measured 10x slower here); the previous setting is restored afterwards."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _plane_depth(intr, z0=2.0, T_wc=None, noise=0.0, seed=0):
    """Depth of the world plane z = z0 (normal -z, facing the camera) seen from T_wc."""
    T = np.eye(4) if T_wc is None else T_wc
    v, u = np.mgrid[0 : intr.height, 0 : intr.width].astype(np.float64)
    d_w = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], -1) @ T[:3, :3].T
    s = (z0 - T[2, 3]) / d_w[..., 2]
    if noise:
        s = s + np.random.default_rng(seed).normal(0, noise, s.shape)
    return s.astype(np.float32)


def _translate(x=0.0, y=0.0, z=0.0):
    T = np.eye(4)
    T[:3, 3] = [x, y, z]
    return T


def test_measurement_maps_match_ef_formulas():
    cfg = FusionConfig(bilateral_filter=False)
    for fy in (130.0, -130.0):
        intr = Intrinsics(160, 120, 130.0, fy, 79.5, 59.5)
        mb = MeasurementBuilder(intr, cfg)
        m = mb.build(_plane_depth(intr), GRAY)
        inner = m.valid[1:-1, 1:-1]
        assert inner.all() and not m.valid[0].any()
        n = m.normal[m.valid]
        assert torch.allclose(n, torch.tensor([0.0, 0.0, -1.0]).expand_as(n), atol=1e-5)
        # radius = sqrt(2) z / f / cos(angle between normal and ray), capped at 2 sqrt(2) z / f
        v, u = 10, 150
        x, y = (u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy
        cos = 1.0 / math.sqrt(x * x + y * y + 1.0)
        base = math.sqrt(2) * 2.0 / 130.0
        assert m.radius[v, u].item() == pytest.approx(min(base / cos, 2 * base), rel=1e-5)
        assert m.radius[60, 80].item() == pytest.approx(base, rel=1e-3)
        # confidence = exp(-gamma^2 / (2 * 0.6^2)), gamma = radial distance / half diagonal
        gamma = math.hypot(u - intr.cx, v - intr.cy) / math.hypot(80, 60)
        assert m.confidence[v, u].item() == pytest.approx(math.exp(-gamma**2 / 0.72), rel=1e-5)
        assert m.vertex[60, 80, 2].item() == pytest.approx(2.0, abs=1e-6)


def test_bilateral_filter_keeps_holes_and_edges():
    cfg = FusionConfig(bilateral_filter=True)
    d = _plane_depth(INTR, noise=0.003)
    d[50:70, 70:90] = 0.0  # a hole
    d[:, :40] = 1.0  # a step edge at column 40
    m = MeasurementBuilder(INTR, cfg).build(d, GRAY)
    assert not m.valid[50:70, 70:90].any() and not m.has_depth[50:70, 70:90].any()
    assert not m.valid[:, 39:41].any()  # no normal across the step
    # Raw positions are kept (EF fuses raw depth); normals come from the smoothed depth.
    assert torch.equal(m.vertex[..., 2], torch.from_numpy(np.where((d >= cfg.depth_min) & (d <= cfg.depth_max), d, 0)))
    angle = torch.rad2deg(torch.arccos((-m.normal[m.valid][:, 2]).clamp(max=1)))
    raw = MeasurementBuilder(INTR, FusionConfig(bilateral_filter=False)).build(d, GRAY)
    angle_raw = torch.rad2deg(torch.arccos((-raw.normal[raw.valid][:, 2]).clamp(max=1)))
    assert angle.median() < 0.6 * angle_raw.median()


def _fuser(**kw):
    fcfg = FusionConfig(bilateral_filter=False, **kw)
    mcfg = MapConfig()
    return SurfelFusion(INTR, fcfg, mcfg), MeasurementBuilder(INTR, fcfg), fcfg, mcfg


def test_repeated_noisy_plane_stays_planar_and_bounded():
    fuser, mb, fcfg, mcfg = _fuser()
    m = SurfelMap(capacity=1000)
    counts, errs = [], []
    for i in range(16):
        T = _translate(0.004 * math.sin(i), 0.003 * math.cos(i), 0.0)  # small jitter of the viewpoint
        meas = mb.build(_plane_depth(INTR, T_wc=T, noise=0.004, seed=i), GRAY)
        fuser.fuse(m, meas, T, i)
        clean_map(m, i, mcfg, fcfg)
        counts.append(len(m))
        errs.append((m.position[:, 2] - 2.0).abs().mean().item())
    pixels = (INTR.width - 2) * (INTR.height - 2)
    assert counts[0] == pixels
    assert max(counts) <= 1.1 * pixels  # revisiting the view does not grow the map
    # Averaging shrinks the noise (4 mm per measurement, 16 measurements).
    assert errs[-1] < 0.5 * errs[0]
    stable = m.confidence >= mcfg.confidence_threshold
    # sum of 16 weights exp(-gamma^2 / 0.72) >= 10 within gamma ~0.58: about half of the image
    assert stable.float().mean() > 0.4
    assert (m.position[stable, 2] - 2.0).abs().max() < 0.008
    n = m.normal[stable]
    # Averaged normals of 4 mm noise (about 10 degrees per measurement, no bilateral filter here).
    assert n[:, 2].mean() < -0.995 and torch.quantile(n[:, 2], 0.99) < -0.98


def test_sweep_and_return_does_not_duplicate():
    fuser, mb, fcfg, mcfg = _fuser()
    m = SurfelMap(capacity=1000)
    xs = list(np.linspace(0.0, 0.3, 8)) + list(np.linspace(0.3, 0.0, 8))
    counts = []
    for i, x in enumerate(xs):
        T = _translate(x)
        fuser.fuse(m, mb.build(_plane_depth(INTR, T_wc=T), GRAY), T, i)
        clean_map(m, i, mcfg, fcfg)
        counts.append(len(m))
    # The sweep sees a strip 0.3 m wider than one view: about 1.3x one view's surfels.
    one_view = counts[0]
    assert counts[7] < 1.5 * one_view
    assert counts[-1] <= counts[7] * 1.02  # coming back adds (almost) nothing
    assert (m.position[:, 2] - 2.0).abs().max() < 1e-4


def test_weighted_average_and_radius_rule():
    fuser, mb, fcfg, mcfg = _fuser()
    m = SurfelMap(capacity=1000)
    near = _translate(z=1.0)  # plane at 1 m from the camera: small radii
    fuser.fuse(m, mb.build(_plane_depth(INTR, T_wc=near), GRAY), near, 0)
    p0, c0, r0 = m.position.clone(), m.confidence.clone(), m.radius.clone()
    # A view from 3 m has radii 3x larger: > (1 + 0.5) x, so it only adds confidence.
    far = _translate(z=-1.0)
    d = _plane_depth(INTR, z0=2.01, T_wc=far)  # measured 1 cm deeper
    st = fuser.fuse(m, mb.build(d, GRAY), far, 1)
    assert st["fused"] > 0
    upd = m.t[: len(p0)] == 1
    assert upd.sum() == st["fused"]
    assert torch.equal(m.position[: len(p0)][upd], p0[upd])
    assert torch.equal(m.radius[: len(p0)][upd], r0[upd])
    assert (m.confidence[: len(p0)][upd] > c0[upd]).all()
    # A view at the same distance (same radii) averages: z moves to the confidence-weighted mean.
    m2 = SurfelMap(capacity=1000)
    fuser.fuse(m2, mb.build(_plane_depth(INTR), GRAY), np.eye(4), 0)
    c_old = m2.confidence[5000].item()
    fuser.fuse(m2, mb.build(_plane_depth(INTR, z0=2.004), GRAY), np.eye(4), 1)
    row = 5000
    a_new = m2.confidence[row].item() - c_old
    expected = (c_old * 2.0 + a_new * 2.004) / (c_old + a_new)
    assert m2.position[row, 2].item() == pytest.approx(expected, abs=2e-5)


def test_normal_threshold_blocks_association():
    fuser, mb, fcfg, mcfg = _fuser(assoc_normal_angle_deg=20.0)
    m = SurfelMap(capacity=1000)
    fuser.fuse(m, mb.build(_plane_depth(INTR), GRAY), np.eye(4), 0)
    n0 = len(m)
    m.normal[:] = torch.tensor([math.sin(math.radians(30)), 0.0, -math.cos(math.radians(30))])
    st = fuser.fuse(m, mb.build(_plane_depth(INTR), GRAY), np.eye(4), 1)
    assert st["fused"] == 0 and st["new"] == n0


def test_cleaning_removes_unstable_and_free_space_surfels():
    fuser, mb, fcfg, mcfg = _fuser()
    m = SurfelMap(capacity=1000)
    meas = mb.build(_plane_depth(INTR), GRAY)
    fuser.fuse(m, meas, np.eye(4), 0)
    m.confidence[:] = 20.0  # a stable wall at z = 2
    n_wall = len(m)
    # An unstable floating patch at z = 1 in front of the wall, and an old unconfirmed surfel.
    k = 10  # about one surfel per pixel: each is seen (point render) and tested
    pos = torch.tensor([[0.0, 0.0, 1.0]]).repeat(k, 1)
    pos[:, 0] = torch.linspace(-0.05, 0.05, k)
    m.append(pos, torch.tensor([[0.0, 0.0, -1.0]]).repeat(k, 1), torch.zeros(k, 3), torch.full((k,), 0.01), torch.ones(k), 0)
    m.append(torch.tensor([[5.0, 5.0, 5.0]]), torch.tensor([[0.0, 0.0, -1.0]]), torch.zeros(1, 3), torch.full((1,), 0.01), torch.ones(1), 0)
    m.add_channel("tag", None, torch.int32, fill=0)
    m.channel("tag")[:n_wall] = 1
    frame = 1
    st = fuser.fuse(m, meas, np.eye(4), frame)
    removed = clean_map(m, frame, mcfg, fcfg, meas, st["index"], np.eye(4))
    floating = (m.position[:, 2] < 1.5).sum().item()
    assert floating == 0 and removed >= 1
    assert (m.channel("tag") == 1).sum().item() == n_wall  # the wall and its channel survive, aligned
    assert (m.position[:, 0] > 4).sum().item() == 1  # old unconfirmed surfel: not yet past the window
    late = mcfg.unstable_window + 1
    clean_map(m, late, mcfg, fcfg)
    assert (m.position[:, 0] > 4).sum().item() == 0
    assert (m.confidence >= mcfg.confidence_threshold).sum().item() == n_wall
