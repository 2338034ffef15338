"""Rendering: z-buffered projection of surfels round-trips to the surfels; fy < 0; splatting; masks."""

import math

import numpy as np
import pytest
import torch

from surfels.camera import Intrinsics
from surfels.map import SurfelMap
from surfels.render import render_index, render_map

INTR = Intrinsics(160, 120, 130.0, 130.0, 79.5, 59.5)


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """Run single-threaded: on a shared 2-core machine torch's thread pool mostly waits on busy
    cores (measured 10x slower here); the previous setting is restored afterwards."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _pose(rx=0.0, ry=0.0, t=(0.0, 0.0, 0.0)):
    cx, sx, cy, sy = math.cos(rx), math.sin(rx), math.cos(ry), math.sin(ry)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    T = np.eye(4)
    T[:3, :3] = Ry @ Rx
    T[:3, 3] = t
    return T


def _plane_map(n_side=240, z=2.0, tilt=0.4, spacing=0.012, seed=0):
    """Surfels on the plane through (0, 0, z) with normal tilted about y, facing -z, world frame."""
    rng = np.random.default_rng(seed)
    n = np.array([math.sin(tilt), 0.0, -math.cos(tilt)])
    a = np.array([math.cos(tilt), 0.0, math.sin(tilt)])
    b = np.array([0.0, 1.0, 0.0])
    g = (np.arange(n_side) - n_side / 2) * spacing
    s, t = np.meshgrid(g, g)
    s = s.reshape(-1) + rng.uniform(-0.2, 0.2, s.size) * spacing
    t = t.reshape(-1) + rng.uniform(-0.2, 0.2, t.size) * spacing
    p = np.array([0.0, 0.0, z]) + s[:, None] * a + t[:, None] * b
    m = SurfelMap(capacity=p.shape[0])
    m.append(
        torch.tensor(p, dtype=torch.float32),
        torch.tensor(np.tile(n, (p.shape[0], 1)), dtype=torch.float32),
        torch.tensor(rng.uniform(0, 1, (p.shape[0], 3)), dtype=torch.float32),
        torch.full((p.shape[0],), spacing * 0.9, dtype=torch.float32),
        torch.full((p.shape[0],), 20.0),
        0,
    )
    return m, n


def _backproject_world(r, intr):
    v, u = torch.meshgrid(torch.arange(intr.height), torch.arange(intr.width), indexing="ij")
    z = r.depth
    pc = torch.stack([(u - intr.cx) / intr.fx * z, (v - intr.cy) / intr.fy * z, z], -1).double().numpy()
    T = r.T_wc
    return pc @ T[:3, :3].T + T[:3, 3]


@pytest.mark.parametrize("splat", [0, 1])
@pytest.mark.parametrize("fy_sign", [1.0, -1.0])
def test_round_trip_backprojection_lies_on_rendered_surfel(splat, fy_sign):
    intr = Intrinsics(INTR.width, INTR.height, INTR.fx, fy_sign * INTR.fy, INTR.cx, INTR.cy)
    m, n_plane = _plane_map()
    T = _pose(0.05, -0.1, (0.05, -0.02, 0.1))
    r = render_map(m, T, intr, splat_max=splat)
    valid = r.valid.numpy()
    assert valid.mean() > (0.9 if splat else 0.5)
    idx = r.index.numpy()[valid]
    X = _backproject_world(r, intr)[valid]
    P = m.position.double().numpy()[idx]
    N = m.normal.double().numpy()[idx]
    # The back-projected pixel lies on the winning surfel's disc...
    assert np.abs(((X - P) * N).sum(1)).max() < 1e-5
    # (within the radius when splatted; a point render's centre pixel may be up to a pixel off)
    pixel = 1.5 * X[:, 2].max() / INTR.fx
    assert np.linalg.norm(X - P, axis=1).max() <= m.radius.max().item() + pixel
    # ... the vertex map holds that point in the world frame, the normal and colour maps the surfel's.
    assert np.allclose(r.vertex.numpy()[valid], X, atol=1e-5)
    assert np.allclose(r.normal.numpy()[valid], N, atol=1e-6)
    assert np.allclose(r.color.numpy()[valid], m.color.numpy()[idx])
    assert np.all(r.depth.numpy()[~valid] == 0) and np.all(r.index.numpy()[~valid] == -1)
    if splat == 0:
        # Point render: every pixel shows a surfel whose centre projects into it.
        Tcw = np.linalg.inv(T)
        pc = P @ Tcw[:3, :3].T + Tcw[:3, 3]
        u = intr.fx * pc[:, 0] / pc[:, 2] + intr.cx
        v = intr.fy * pc[:, 1] / pc[:, 2] + intr.cy
        vv, uu = np.nonzero(valid)
        assert np.abs(u - uu).max() <= 0.5 + 1e-4 and np.abs(v - vv).max() <= 0.5 + 1e-4


def test_negative_fy_is_a_vertical_flip():
    m, _ = _plane_map()
    T = _pose(0.02, 0.03, (0.0, 0.01, 0.0))
    up = Intrinsics(INTR.width, INTR.height, INTR.fx, -INTR.fy, INTR.cx, INTR.height - 1 - INTR.cy)
    a = render_map(m, T, INTR, splat_max=0)
    b = render_map(m, T, up, splat_max=0)
    assert torch.equal(a.index.flip(0), b.index)
    assert torch.allclose(a.depth.flip(0), b.depth, atol=1e-6)
    # Splatted: the same surface (surfels on one plane tie in depth, so ids may differ at ties).
    a = render_map(m, T, INTR, splat_max=1)
    b = render_map(m, T, up, splat_max=1)
    assert torch.equal(a.valid.flip(0), b.valid)
    assert torch.allclose(a.depth.flip(0), b.depth, atol=1e-5)
    assert torch.allclose(a.vertex.flip(0), b.vertex, atol=1e-5)


def test_nearest_surface_wins():
    m, _ = _plane_map(tilt=0.0, z=2.0)
    far_n = len(m)
    near, _ = _plane_map(tilt=0.0, z=1.0, n_side=40, seed=1)
    m.append(near.position, near.normal, near.color, near.radius, near.confidence, 0)
    r = render_map(m, np.eye(4), INTR, splat_max=1)
    seen_near = r.index >= far_n
    # The near patch covers the image centre; there only near surfels may be seen, at z = 1.
    centre = seen_near[40:80, 60:100]
    assert centre.all()
    assert torch.allclose(r.depth[40:80, 60:100], torch.tensor(1.0), atol=1e-5)
    assert torch.allclose(r.depth[~seen_near & r.valid], torch.tensor(2.0), atol=1e-5)


def test_splatting_fills_holes_of_sparse_maps():
    # Surfels every ~1.5 px with radius ~1.3 px: points leave holes, splats do not.
    m, _ = _plane_map(tilt=0.0, z=2.0, n_side=90, spacing=0.035)
    m.radius[:] = 0.035 * 0.85
    T = _pose(t=(0.0, 0.0, -1.0))
    pts = render_map(m, T, INTR, splat_max=0).valid[30:90, 40:120].float().mean().item()
    spl = render_map(m, T, INTR, splat_max=1).valid[30:90, 40:120].float().mean().item()
    assert pts < 0.6 and spl > 0.99


def test_mask_and_stable_priority():
    m, _ = _plane_map(tilt=0.0, z=2.0)
    mask = torch.zeros(len(m), dtype=torch.bool)
    mask[::2] = True
    r = render_map(m, np.eye(4), INTR, mask=mask, splat_max=0)
    seen = r.index[r.valid]
    assert torch.all(seen % 2 == 0)
    idx = render_index(m, np.eye(4), INTR, mask=mask)
    assert torch.equal(idx, r.index)
    # An unstable surfel layer in front only shows where no stable surfel is drawn.
    near, _ = _plane_map(tilt=0.0, z=1.0, n_side=40, seed=1)
    n0 = len(m)
    m.append(near.position, near.normal, near.color, near.radius, torch.full((len(near),), 1.0), 0)
    r = render_map(m, np.eye(4), INTR, splat_max=1, stable_confidence=10.0)
    assert int((r.index >= n0).sum()) == 0
    r = render_map(m, np.eye(4), INTR, splat_max=1)
    assert int((r.index >= n0).sum()) > 1000


def test_empty_and_behind_camera():
    m = SurfelMap(capacity=4)
    r = render_map(m, np.eye(4), INTR)
    assert not r.valid.any()
    m2, _ = _plane_map()
    r = render_map(m2, _pose(t=(0.0, 0.0, 5.0)), INTR)  # camera behind the plane looking away
    assert not r.valid.any()
