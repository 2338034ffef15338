"""SurfelSLAM end to end on an analytic textured room: ground-truth-pose mapping, failures, tracking ATE."""

import math

import numpy as np
import pytest
import torch

from surfels.camera import Intrinsics, RGBDFrame
from surfels.config import SLAMConfig
from surfels.evaluation import ate_rmse
from surfels.slam import SurfelSLAM

INTR = Intrinsics(160, 120, 130.0, 130.0, 79.5, 59.5)
HALF = np.array([2.0, 1.5, 2.5])  # the room is the box |x| <= 2, |y| <= 1.5, |z| <= 2.5 (metres)


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """Run single-threaded: on a shared 2-core machine torch's thread pool mostly waits on busy
    cores (measured 10x slower here); the previous setting is restored afterwards."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def look_at(eye, target, up=(0.0, -1.0, 0.0)):
    """T_wc of a camera at ``eye`` looking at ``target`` (OpenCV axes: y down)."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(np.asarray(up, float), z)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(z, x), z, eye
    return T


def room_frame(T_wc, index, intr=INTR):
    """Exact depth and a smooth texture of the room's walls, ray-cast from T_wc."""
    v, u = np.mgrid[0 : intr.height, 0 : intr.width].astype(np.float64)
    d_w = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], -1) @ T_wc[:3, :3].T
    o = T_wc[:3, 3]
    s = np.full(u.shape, np.inf)
    for a in range(3):
        for sign in (-1.0, 1.0):
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (sign * HALF[a] - o[a]) / d_w[..., a]
            s = np.minimum(s, np.where(t > 0, t, np.inf))
    p = o + d_w * s[..., None]
    col = np.stack(
        [0.5 + 0.4 * np.sin(9 * p[..., 0]) * np.cos(7 * p[..., 1]), 0.5 + 0.4 * np.sin(8 * p[..., 2] + 3 * p[..., 1]), 0.5 + 0.3 * np.cos(11 * p[..., 0] - 6 * p[..., 2])],
        -1,
    )
    color = (np.clip(col, 0, 1) * 255).astype(np.uint8)
    return RGBDFrame(color=color, depth=s.astype(np.float32), timestamp=index / 30.0, index=index, gt_pose=T_wc)


def trajectory(n):
    """A smooth hand-held-like path looking at the far wall (about 1 cm and 0.5 degrees per frame)."""
    poses = []
    for i in range(n):
        a = 2 * math.pi * i / 120.0
        eye = [0.4 * math.sin(a), 0.15 * math.sin(2 * a), -1.0 + 0.2 * math.cos(a)]
        # Looking down at the far wall, the floor and a side wall: a scene that constrains all 6 DoF.
        target = [1.2 * math.sin(a + 0.5), 1.0 + 0.2 * math.cos(a), 2.5]
        poses.append(look_at(eye, target))
    return poses


def wall_distance(p):
    return np.min(np.abs(np.abs(p) - HALF), axis=1)


def test_ground_truth_mapping_puts_surfels_on_the_walls():
    slam = SurfelSLAM(SLAMConfig(pose_source="ground_truth"), INTR)
    poses = trajectory(8)
    for i, T in enumerate(poses):
        r = slam.step(room_frame(T, i))
        assert r.tracking_ok and np.allclose(r.pose, T)
        assert {"ms_preprocess", "ms_fuse", "ms_total", "surfels", "new", "fused"} <= set(r.stats)
    d = wall_distance(slam.map.position.double().numpy())
    assert len(slam.map) > 0.8 * INTR.width * INTR.height
    assert np.quantile(d, 0.99) < 1e-3 and d.max() < 0.01
    ts, Ts = slam.trajectory()
    assert ts.shape == (8,) and Ts.shape == (8, 4, 4) and np.allclose(Ts, np.stack(poses))


def test_frame_without_depth_is_a_failure_and_not_fused():
    slam = SurfelSLAM(SLAMConfig(pose_source="ground_truth"), INTR)
    poses = trajectory(3)
    empty = room_frame(poses[0], 0)
    empty.depth[:] = 0.0
    r = slam.step(empty)  # no depth before anything was mapped
    assert not r.tracking_ok and r.reason == "no depth" and len(slam.map) == 0
    slam.step(room_frame(poses[1], 1))
    n, pos = len(slam.map), slam.map.position.clone()
    f = room_frame(poses[2], 2)
    f.depth[:] = 0.0
    r = slam.step(f)
    assert not r.tracking_ok and r.reason == "no depth"
    assert len(slam.map) == n and (slam.map.position == pos).all()
    assert slam.tracking_ok.tolist() == [False, True, False]
    # Ground-truth mode without a ground-truth pose fails the same way.
    f = room_frame(poses[2], 3)
    f.gt_pose = None
    r = slam.step(f)
    assert not r.tracking_ok and r.reason == "no ground-truth pose" and len(slam.map) == n


def test_tracking_60_frames_end_to_end():
    intr = INTR
    slam = SurfelSLAM(SLAMConfig(pose_source="tracking"), intr)  # default tracker: ICP + RGB, 3 levels
    poses = trajectory(60)
    fails = 0
    for i, T in enumerate(poses):
        r = slam.step(room_frame(T, i, intr))
        fails += not r.tracking_ok
    assert fails == 0
    ts, est = slam.trajectory()
    res = ate_rmse(ts, est, ts, np.stack(poses))
    assert res["pairs"] == 60
    # Noise-free data at 160x120: millimetre-level drift over 60 frames (~0.5 m of travel).
    assert res["ate_rmse_m"] < 0.005
    # The map, built at the tracked poses (first pose = identity), fits the walls once aligned.
    A = np.asarray(res["alignment"])
    p = slam.map.position.double().numpy() @ A[:3, :3].T + A[:3, 3]
    assert np.median(wall_distance(p)) < 0.005


def test_odd_frame_size_fuses_at_the_size_downsampling_gives():
    # 643x481 is halved twice (to <= 320 wide) by dropping the odd last column / row each time:
    # the fusion camera must describe the 160x120 arrays that come out, not round(643 / 4) = 161.
    from surfels.preprocess import downsample_frame, fusion_intrinsics

    K = Intrinsics(643, 481, 500.0, 500.0, 321.0, 240.0)
    d = np.full((481, 643), 1.5, np.float32)
    c = np.zeros((481, 643, 3), np.uint8)
    d_f, c_f = downsample_frame(d, c, 2)
    assert d_f.shape == c_f.shape[:2] == (120, 160)
    K_f = fusion_intrinsics(K, 2)
    assert (K_f.width, K_f.height) == (160, 120)
    assert K_f.fx == 125.0 and K_f.cx == (321.0 + 0.5) * 0.25 - 0.5
    slam = SurfelSLAM(SLAMConfig(pose_source="ground_truth"), K)
    res = slam.step(RGBDFrame(color=c, depth=d, timestamp=0.0, index=0, gt_pose=np.eye(4)))
    assert res.tracking_ok and slam.fuse_intrinsics == K_f and len(slam.map) > 0
