"""Deformation graph (surfels.deformation_graph) and what moves with a loop closure's deformation."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from surfels.deformation_graph import DeformationGraph, DeformationGraphConfig
from surfels.loop_closure import MapDeformation
from surfels.map import SurfelMap


def _wall(nx: int = 201, ny: int = 101):
    """A flat wall z = 2 m, x in [-1, 1], y in [-0.5, 0.5]; mapped by a camera sweeping along +x,
    so creation time grows with x. Returns (flat points, times)."""
    xs, ys = np.meshgrid(np.linspace(-1, 1, nx), np.linspace(-0.5, 0.5, ny))
    flat = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, 2.0)], 1)
    times = np.round((flat[:, 0] + 1) * 50).astype(np.int64)
    return flat, times


def test_graph_restores_a_bent_wall_to_flat_within_2mm():
    flat, times = _wall()
    bend = 0.08 * ((flat[:, 0] + 1) / 2) ** 2  # drift grows along the sweep: 8 cm at the far end
    bent = flat.copy()
    bent[:, 2] += bend
    # Normals of the bent wall: the surface z = 2 + 0.02 (x + 1)^2 has slope 0.04 (x + 1).
    slope = 0.04 * (bent[:, 0] + 1)
    normals = np.stack([slope, np.zeros_like(slope), -np.ones_like(slope)], 1)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    rng = np.random.default_rng(0)
    c = rng.choice(len(flat), 200, replace=False)  # constraints at 200 of the 20k points
    g = DeformationGraph(bent, times, DeformationGraphConfig(num_nodes=100))
    err = g.optimise(bent[c], flat[c], times[c])
    assert err < 5e-4
    out, n = g.deform(bent, times, normals=normals)
    d = out.double().numpy() - flat
    assert np.abs(bend).max() > 0.079
    assert np.linalg.norm(d, axis=1).max() < 0.002
    # the normals come back to the flat wall's (0, 0, -1) within a degree
    assert np.degrees(np.arccos(np.clip(-n[:, 2].double().numpy(), -1, 1))).max() < 1.0


def test_rigid_motion_is_reproduced_exactly_and_pins_hold():
    """Points after t = 60 moved rigidly (2 degrees about a vertical axis through (0.5, 0, 2),
    then 3 cm along x), points before pinned: away from the step between them (20 time units
    either side) the graph moves each side as its constraints say, and rotations stay rotations."""
    flat, times = _wall(101, 51)
    a = np.radians(2.0)
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    c = np.array([0.5, 0.0, 2.0])
    late = times > 60
    dst = flat.copy()
    dst[late] = (flat[late] - c) @ R.T + c + np.array([0.03, 0.0, 0.0])
    g = DeformationGraph(flat, times, DeformationGraphConfig(num_nodes=100))
    g.optimise(flat[::7], dst[::7], times[::7])
    out, _ = g.deform(flat, times)
    err = np.linalg.norm(out.double().numpy() - dst, axis=1)
    assert err[times < 40].max() < 2e-3 and err[times > 80].max() < 2e-3
    away = (g.node_times < 40) | (g.node_times > 80)
    AtA = np.einsum("jba,jbc->jac", g.A[away], g.A[away])
    assert np.abs(AtA - np.eye(3)).max() < 1e-2


def test_same_place_different_time_moves_differently():
    """Two copies of one wall, mapped at t in [0, 100] and again at t in [1000, 1100] 4 cm off:
    the time-windowed node choice lets the graph pull the late copy onto the early one while the
    early copy, pinned, stays."""
    flat, times = _wall(61, 31)
    late = flat + np.array([0.0, 0.0, 0.04])
    pts = np.concatenate([flat, late])
    tim = np.concatenate([times, times + 1000])
    g = DeformationGraph(pts, tim, DeformationGraphConfig(num_nodes=120))
    src = np.concatenate([flat[::5], late[::5]])
    dst = np.concatenate([flat[::5], flat[::5]])
    g.optimise(src, dst, np.concatenate([times[::5], times[::5] + 1000]))
    out, _ = g.deform(pts, tim)
    assert np.abs(out.double().numpy() - np.concatenate([flat, flat])).max() < 3e-3


def test_poses_move_with_the_graph():
    flat, times = _wall(61, 31)
    shift = np.array([0.05, -0.02, 0.01])
    g = DeformationGraph(flat, times, DeformationGraphConfig(num_nodes=50))
    g.optimise(flat[::3], flat[::3] + shift, times[::3])
    T = np.tile(np.eye(4), (3, 1, 1))
    T[:, :3, 3] = [[-0.5, 0.0, 1.0], [0.0, 0.1, 1.0], [0.5, 0.0, 1.0]]
    out = g.deform_poses(T, np.array([25, 50, 75]))
    assert np.abs(out[:, :3, 3] - (T[:, :3, 3] + shift)).max() < 2e-3
    for Rm in out[:, :3, :3]:
        assert abs(np.linalg.det(Rm) - 1) < 1e-9 and np.degrees(np.arccos((np.trace(Rm) - 1) / 2)) < 0.5


def test_state_dict_round_trip():
    flat, times = _wall(31, 11)
    g = DeformationGraph(flat, times, DeformationGraphConfig(num_nodes=20))
    g.optimise(flat[::4], flat[::4] + 0.01, times[::4])
    h = DeformationGraph.from_state_dict(g.state_dict(), g.config)
    a, _ = g.deform(flat, times)
    b, _ = h.deform(flat, times)
    assert torch.equal(a, b)
    with pytest.raises(ValueError, match="do not fit"):
        DeformationGraph.from_state_dict({**g.state_dict(), "t": np.zeros((3, 3))})


def test_labels_and_target_anchors_move_with_a_deformation():
    """A labelled object (instance 7) on a wall whose late part a closure shifts 5 cm: the
    surfels carry their label rows to the new place and the target's anchor moves with them; a
    target without surfels moves with the graph at its centre."""
    from objectfusion.labelling.map_channels import ensure_label_channels, label_state
    from objectfusion.targets.map_deformation import apply_map_deformation
    from objectfusion.targets.target_map import GlobalTargetMap, Target
    from objectfusion.targets.boxes import Box

    flat, times = _wall(61, 31)
    smap = SurfelMap(1024)
    n = len(flat)
    smap.append(torch.as_tensor(flat, dtype=torch.float32), torch.tensor([[0, 0, -1.0]]).expand(n, 3),
                torch.full((n, 3), 0.5), torch.full((n,), 0.01), torch.full((n,), 20.0), torch.as_tensor(times, dtype=torch.int32))
    ensure_label_channels(smap, 4)
    state = label_state(smap)
    obj = (np.abs(flat[:, 0] - 0.6) < 0.1) & (np.abs(flat[:, 1]) < 0.1)  # in the late (moved) part
    state.instance[torch.as_tensor(obj)] = 7
    state.top[torch.as_tensor(obj)] = 41
    shift = np.array([0.05, 0.0, 0.0])
    dst = flat.copy()
    dst[times > 60] += shift
    g = DeformationGraph(flat, times, DeformationGraphConfig(num_nodes=60))
    g.optimise(flat[::3], dst[::3], times[::3])
    old = smap.position.clone()
    new, nn = g.deform(smap.position, smap.t0, normals=smap.normal)
    smap.position.copy_(new)
    smap.normal.copy_(nn)
    d = MapDeformation(10, "local", g, smap.generation, smap.position - old)

    tm = GlobalTargetMap()
    box = Box(0.0, 0.0, 10.0, 10.0, "cup", 41, 0.9)
    t7 = Target(7, "cup", 41, 0.9, np.array([0.6, 0.0, 2.0]), np.array([0.2, 0.2, 0.01]), 0, box)
    t8 = Target(8, "book", 73, 0.9, np.array([-0.8, 0.0, 2.0]), None, 0, box)  # early part: pinned
    _install_targets(tm, [t7, t8])
    assert apply_map_deformation(tm, d, label_state(smap).instance) == 2
    labelled = (label_state(smap).instance[:, 0] == 7).numpy()
    assert labelled.sum() == obj.sum()
    # the label rows went with their surfels: their positions are the object's moved ones
    np.testing.assert_allclose(smap.position.numpy()[labelled].mean(0), flat[obj].mean(0) + shift, atol=2e-3)
    np.testing.assert_allclose(tm.target(7).center_w, [0.65, 0.0, 2.0], atol=2e-3)
    np.testing.assert_allclose(tm.target(7).extent, [0.2, 0.2, 0.01])
    np.testing.assert_allclose(tm.target(8).center_w, [-0.8, 0.0, 2.0], atol=2e-3)


def _install_targets(tm, targets) -> None:
    """Targets put straight into a map (as its update would have created them)."""
    for t in targets:
        tm._targets[t.id] = t


# ------------------------------------------------------------------------------------------------
# SurfelSLAM end to end: an undetected odometry error is found and closed when the camera returns.


def _pan(n: int):
    """The camera near the room's centre pans right, back through its start, left and back
    (sin profile, +-40 degrees, <= 2.8 degrees per frame), looking slightly down: the start
    view's surfels go inactive while it looks right, and come back into view at frames 35-50."""
    from test_slam import look_at

    poses = []
    for i in range(n):
        a = math.radians(40.0) * math.sin(2 * math.pi * i / n)
        eye = [0.0, 0.2, 0.3]
        poses.append(look_at(eye, [2.0 * math.sin(a), 0.8, 0.3 + 2.0 * math.cos(a)]))
    return poses


def _shift_active(slam, W: np.ndarray) -> None:
    """An odometry error: the last pose, the motion model's poses and the active surfels move by
    the world motion ``W`` (the inactive map stays), as if the tracker had drifted by ``W``."""
    act = slam.active_mask()
    R = torch.as_tensor(W[:3, :3], dtype=torch.float32)
    t = torch.as_tensor(W[:3, 3], dtype=torch.float32)
    slam.map.position[act] = slam.map.position[act] @ R.T + t
    slam.map.normal[act] = slam.map.normal[act] @ R.T
    slam._poses[-1] = W @ slam._poses[-1]
    slam._good_poses[-2:] = [W @ p for p in slam._good_poses[-2:]]


def _closing_slam(enabled: bool):
    """A SurfelSLAM on the test room whose start view turns inactive after 8 frames, with loop
    closure (``enabled``) trying a local closure every frame."""
    import test_slam

    from surfels.config import SLAMConfig
    from surfels.slam import SurfelSLAM

    cfg = SLAMConfig()
    cfg.map.active_window = 8
    cfg.loop_closure.enabled = enabled
    cfg.loop_closure.local_every = 1
    cfg.loop_closure.min_inactive_surfels = 500
    cfg.loop_closure.min_inactive_coverage = 0.1
    return SurfelSLAM(cfg, test_slam.INTR)


def test_revisit_registers_against_the_inactive_model_and_state_survives():
    """No drift: when the start view's surfels, inactive by then, come back into view, the
    closure registers the frame against them; registrations that find them aligned make them
    active again (fusion merges into them) without deforming anything. Every frame stays tracked,
    and the closure record survives a state_dict round trip (checkpoint / resume)."""
    from dataclasses import replace as dc_replace

    import test_slam
    from test_slam import room_frame

    from surfels.slam import SurfelSLAM

    torch.set_num_threads(1)
    poses = _pan(90)[:60]
    slam = _closing_slam(True)
    cfg = slam.config
    for i, T in enumerate(poses):
        r = slam.step(dc_replace(room_frame(T, i), gt_pose=None))
        assert r.tracking_ok
    ev = slam.events
    assert ev.closure_reactivations >= 1
    # the start view's active copy, mapped again while it came back, coincides with the old one
    # and was merged into it (surfels.surfel_merge)
    assert slam._closer.stats["merged_surfels"] > 0
    # every accepted closure corrected the pose by less than the tracker's gate and its graph met
    # its constraints within the acceptance bound
    for c in ev.loop_closures:
        assert c["correction_m"] < cfg.loop_closure.max_local_correction_m
        assert c["constraint_error_m"] <= cfg.loop_closure.max_constraint_error_m
    state = slam.state_dict()
    fresh = SurfelSLAM(cfg, test_slam.INTR)
    fresh.load_state_dict(state, slam.map)
    assert fresh.events.closure_reactivations == ev.closure_reactivations
    assert fresh.events.rejected_closures == ev.rejected_closures
    assert fresh.events.loop_closures == ev.loop_closures
    assert fresh._closer.stats == slam._closer.stats


def test_loop_closure_is_on_by_default():
    from surfels.config import SLAMConfig

    assert SLAMConfig().loop_closure.enabled is True


def _plane_render(z: float, T_wc: np.ndarray):
    """A MapRender of the plane z = ``z`` (world = camera frame at identity) seen from ``T_wc``
    at 64x48, every pixel a surfel (world-frame vertices and normals)."""
    from surfels.camera import Intrinsics
    from surfels.records import MapRender

    K = Intrinsics(64, 48, 50.0, 50.0, 32.0, 24.0)
    v, u = np.mgrid[0:48, 0:64].astype(np.float64)
    cam_z = z - T_wc[2, 3]
    pc = np.stack([(u - K.cx) / K.fx * cam_z, (v - K.cy) / K.fy * cam_z, np.full_like(u, cam_z)], -1)
    pw = pc @ T_wc[:3, :3].T + T_wc[:3, 3]
    n = np.zeros_like(pw)
    n[..., 2] = -1.0
    t = lambda a: torch.as_tensor(a, dtype=torch.float32)  # noqa: E731
    return MapRender(index=torch.arange(48 * 64).reshape(48, 64), depth=t(pc[..., 2]), color=torch.zeros(48, 64, 3),
                     vertex=t(pw), normal=t(n), T_wc=T_wc, intrinsics=K)


def test_alignment_rmse_measures_how_far_two_copies_lie_apart():
    from surfels.loop_closure import alignment_rmse

    T = np.eye(4)
    active, inactive = _plane_render(2.01, T), _plane_render(2.0, T)  # a copy 1 cm behind the old wall
    before, n = alignment_rmse(active, inactive, np.eye(4), 0.1, 30.0)
    assert before == pytest.approx(0.01, abs=1e-4) and n > 1000
    H = np.eye(4)
    H[2, 3] = -0.01  # the correction that brings the copy back
    after, _ = alignment_rmse(active, inactive, H, 0.1, 30.0)
    assert after < 1e-4
    H[2, 3] = -0.2  # beyond the association gate: no pairs
    assert math.isnan(alignment_rmse(active, inactive, H, 0.1, 30.0)[0])


def test_no_false_closure_after_an_odometry_error_on_a_smooth_room():
    """A 2 cm + 2 cm odometry error while the start view is inactive (the active map moves with
    the camera, the inactive one stays), in a room of smooth walls where a registration can slide
    along a wall: whatever closures are accepted, none moves the pose farther from the truth
    (a global closure from a keyframe's PnP pose once slid 12 cm along a wall here at a 5.6 mm
    residual, under a 1 cm residual floor)."""
    from dataclasses import replace as dc_replace

    from test_slam import room_frame

    torch.set_num_threads(1)
    poses = _pan(90)[:60]
    W = np.eye(4)
    W[:3, 3] = [0.02, 0.0, 0.02]
    T0inv = np.linalg.inv(poses[0])
    errors = {}
    for enabled in (False, True):
        slam = _closing_slam(enabled)
        for i, T in enumerate(poses):
            r = slam.step(dc_replace(room_frame(T, i), gt_pose=None))
            assert r.tracking_ok
            if i == 20:
                _shift_active(slam, W)
        errors[enabled] = [float(np.linalg.norm(p[:3, 3] - (T0inv @ T)[:3, 3])) for p, T in zip(slam._poses, poses)]
        if enabled:
            assert sum(slam.events.rejected_closures.values()) > 0  # closures were tried
    assert min(errors[False][21:]) > 0.02  # the error stays without loop closure
    assert max(errors[True][21:]) < max(errors[False][21:]) + 0.002, (max(errors[True]), max(errors[False]))


def test_time_interpolated_history_spreads_the_correction_between_its_times():
    from scipy.spatial.transform import Rotation

    from surfels.loop_closure import time_interpolated_history

    poses = np.repeat(np.eye(4)[None], 9, axis=0)
    poses[:, 0, 3] = np.arange(9) * 0.1  # the camera moves along x
    H = np.eye(4)
    H[:3, :3] = Rotation.from_rotvec([0.0, 0.0, 0.02]).as_matrix()
    H[:3, 3] = [0.0, 0.04, 0.0]
    out = time_interpolated_history(poses, H, t_from=2, t_to=6)
    np.testing.assert_allclose(out[:3], poses[:3], atol=1e-12)  # up to t_from: unchanged
    for k in (6, 7, 8):  # from t_to on: all of H
        np.testing.assert_allclose(out[k], H @ poses[k], atol=1e-12)
    half = np.eye(4)
    half[:3, :3] = Rotation.from_rotvec([0.0, 0.0, 0.01]).as_matrix()
    half[:3, 3] = [0.0, 0.02, 0.0]
    np.testing.assert_allclose(out[4], half @ poses[4], atol=1e-12)  # halfway: half of it


def test_deformation_rows_follow_the_map_through_appends_and_removals():
    """A closure's per-surfel displacements stay row-aligned with the map while the rest of the
    frame appends new surfels (not moved: zero) and cleaning removes some (their rows go), so the
    pipeline can apply the deformation with the map's instance ids after the step."""
    m = SurfelMap(16)
    pos = torch.tensor([[float(i), 0.0, 1.0] for i in range(4)])
    m.append(pos, torch.tensor([[0.0, 0.0, -1.0]]).repeat(4, 1), torch.zeros(4, 3), torch.full((4,), 0.01), torch.ones(4), 0)
    disp = torch.tensor([[1.0, 0, 0], [2.0, 0, 0], [3.0, 0, 0], [4.0, 0, 0]])
    d = MapDeformation(5, "local", None, m.generation, disp)
    m.append(pos[:2] + 10, torch.tensor([[0.0, 0.0, -1.0]]).repeat(2, 1), torch.zeros(2, 3), torch.full((2,), 0.01), torch.ones(2), 5)
    drop = torch.tensor([False, True, False, False, True, False])  # an old row and a new one
    remap = m.remove(drop)
    d.follow(m, remap)
    assert d.map_generation == m.generation and len(d.surfel_displacement) == len(m) == 4
    assert d.surfel_displacement[:, 0].tolist() == [1.0, 3.0, 4.0, 0.0]
    m.append(pos[:1], torch.tensor([[0.0, 0.0, -1.0]]), torch.zeros(1, 3), torch.full((1,), 0.01), torch.ones(1), 6)
    d.follow(m)
    assert d.surfel_displacement[:, 0].tolist() == [1.0, 3.0, 4.0, 0.0, 0.0]
