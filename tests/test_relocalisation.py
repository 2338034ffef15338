"""Failure detection, keyframe retrieval (ferns), PnP and relocalisation on an analytic room.

Scenes: test_slam's box room (exact depth, camera looking down at the floor and the far wall so
that all 6 DoF are constrained), painted with 10 cm cells of random colour (a function of the world point, so every view sees the same crisp corners,
as ORB needs; the smooth sinusoids of render_scene's own texture give poorly localised corners).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from surfels.camera import Intrinsics, RGBDFrame
from surfels.config import SLAMConfig
from surfels.ferns import FernConfig, FernDatabase, FernEncoder
from surfels.keyframes import KeyframeDatabase, OrbExtractor, gray_image
from surfels.relocalisation import RelocalisationConfig, pnp_pose
from surfels.slam import SurfelSLAM
from surfels.tracking import se3_exp
from surfels.tracking_quality import TrackingMonitor, TrackingQualityConfig, assess_tracking
from test_slam import look_at, room_frame
from test_tracking import pose_error

K = Intrinsics(320, 240, 262.5, 262.5, 159.5, 119.5)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def yaw_pose(x: float, yaw_deg: float) -> np.ndarray:
    """Camera at (x, 0, -1) looking down at the floor and the far wall (z = 2.5 m), turned by
    yaw_deg about the vertical."""
    a = math.radians(yaw_deg)
    eye = np.array([x, 0.0, -1.0])
    return look_at(eye, eye + [3.0 * math.sin(a), 1.2, 3.0 * math.cos(a)])


_CELL_COLOURS = np.random.default_rng(7).integers(20, 236, size=(4096, 3), dtype=np.uint8)


def blocky_scene(intr: Intrinsics, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(depth, colour) of the room from T_wc with a colour per 10 cm cell of the world. Every
    wall lies on a multiple of 0.5 m, i.e. 0.317 cells from a cell boundary with the 3.17 cm
    offset, so no wall sits on a boundary."""
    depth = room_frame(T, 0, intr).depth
    v, u = np.mgrid[0 : intr.height, 0 : intr.width].astype(np.float64)
    p_c = np.stack([(u - intr.cx) / intr.fx * depth, (v - intr.cy) / intr.fy * depth, depth], -1)
    p_w = p_c @ T[:3, :3].T + T[:3, 3]
    cell = np.floor((p_w + 0.0317) / 0.1).astype(np.int64)
    h = (cell[..., 0] * 73856093) ^ (cell[..., 1] * 19349663) ^ (cell[..., 2] * 83492791)
    return depth, _CELL_COLOURS[h % len(_CELL_COLOURS)]


def frame_at(T: np.ndarray, index: int, intr: Intrinsics = K) -> RGBDFrame:
    depth, color = blocky_scene(intr, T)
    return RGBDFrame(color=color, depth=depth, timestamp=index / 30.0, index=index, gt_pose=T)


def test_assess_tracking_reads_each_piece_of_evidence():
    cfg = TrackingQualityConfig()
    good = {"inliers": 9000, "inlier_ratio": 0.9, "associated": 9500, "icp_rmse_m": 0.004, "rgb_rmse": 0.03,
            "min_eigenvalue": 0.05, "translation_jump_m": 0.01, "rotation_jump_deg": 0.5}
    mon = TrackingMonitor(cfg)
    assert mon.reference() == {"frames": 0}
    for _ in range(5):
        mon.record_evidence(good)
    ref = mon.reference()
    assert ref == pytest.approx({"frames": 5, "explained": 0.9, "inlier_fraction": 9000 / 9500, "icp_rmse_m": 0.004, "rgb_rmse": 0.03})
    assert assess_tracking(good, cfg, ref) == ""
    for key, value, reason in [
        ("inlier_ratio", 0.4, "little depth explained"),  # below half of the recent 0.9
        ("associated", 17000, "few inliers among associations"),  # 0.53 against 0.95
        ("icp_rmse_m", 0.013, "high icp residual"),  # over 3x the recent 4 mm
        ("icp_rmse_m", 0.04, "high icp residual"),
        ("rgb_rmse", 0.08, "high photometric residual"),
        ("min_eigenvalue", 1e-5, "ill-conditioned"),
        ("translation_jump_m", 0.4, "jump from motion model"),
        ("rotation_jump_deg", 25.0, "jump from motion model"),
    ]:
        assert assess_tracking({**good, key: value}, cfg, ref) == reason, (key, value)
    # Without history only the absolute floors apply: a noisy scene's 0.4 is fine there.
    assert assess_tracking({**good, "inlier_ratio": 0.4}, cfg) == ""
    assert assess_tracking({**good, "icp_rmse_m": 0.012, "rgb_rmse": 0.1}, cfg) == ""  # noisy, but no history to compare
    assert assess_tracking({**good, "inlier_ratio": 0.4}, cfg, {**ref, "frames": 4}) == ""  # too short a history
    assert assess_tracking({**good, "inlier_ratio": 0.1}, cfg) == "little depth explained"
    assert assess_tracking({**good, "rgb_rmse": float("nan")}, cfg, ref) == ""  # no RGB term: not tested
    assert assess_tracking({**good, "inlier_ratio": 0.1}, TrackingQualityConfig(enabled=False), ref) == ""


def test_monitor_counts_lost_intervals_with_frame_numbers():
    mon = TrackingMonitor(TrackingQualityConfig(lost_after=3))
    for f in (10, 11):
        mon.failed(f, "x")
    assert not mon.lost
    mon.succeeded(12)  # two failures in a row are bridged
    for f in (20, 21, 22, 23):
        mon.failed(f, "x")
    assert mon.lost
    mon.relocalised(24, {"source": "pnp"})
    mon.succeeded(24)
    ev = mon.events.to_dict()
    assert [x["frame"] for x in ev["failures"]] == [10, 11, 20, 21, 22, 23]
    assert ev["lost_intervals"] == [[20, 23]]
    assert ev["relocalisations"] == [{"frame": 24, "source": "pnp"}]


def test_ferns_identical_codes_and_revisited_keyframe_among_200():
    small = Intrinsics(160, 120, 131.25, 131.25, 79.5, 59.5)
    enc = FernEncoder(FernConfig())
    db = FernDatabase(enc.config.num_ferns)
    rng = np.random.default_rng(3)
    poses = []
    for i in range(200):
        xi = np.concatenate([rng.uniform([-1.2, -0.8, -0.5], [1.2, 0.8, 1.0]), rng.uniform(-0.6, 0.6, 3)])
        T = se3_exp(xi)
        poses.append(T)
        d, c = blocky_scene(small, T)
        db.add(enc.encode(c, d), i)
    d, c = blocky_scene(small, poses[137])
    code = enc.encode(c, d)
    assert np.array_equal(code, enc.encode(c.copy(), d.copy()))  # deterministic
    assert np.array_equal(code, FernEncoder(FernConfig()).encode(c, d))  # same seed, same encoder
    assert db.nearest(code, 1) == [(137, 0.0)]
    # A revisit 2 cm / 1.5 degrees away from keyframe 137 retrieves it first.
    d, c = blocky_scene(small, poses[137] @ se3_exp(np.array([0.02, -0.01, 0.01, 0.01, 0.02, -0.01])))
    (key, dis), second = db.nearest(enc.encode(c, d), 2)
    assert key == 137 and dis < 0.15 and second[1] > dis + 0.08


def test_pnp_recovers_a_wide_baseline_pose():
    T_kf, T_q = yaw_pose(0.0, 0.0), yaw_pose(0.25, 12.0) @ se3_exp(np.array([0.0, 0.05, 0.05, 0.03, 0.0, 0.02]))
    db = KeyframeDatabase(K)
    d, c = blocky_scene(K, T_kf)
    kf = db.add(0, T_kf, c, d)
    assert len(kf.points_c) > 100
    d, c = blocky_scene(K, T_q)
    uv, desc = OrbExtractor().extract(gray_image(c))
    T, n_in = pnp_pose(kf, uv, desc, db.extractor.norm, K, RelocalisationConfig())
    assert T is not None and n_in >= 20
    # ORB corners are localised to about a pixel (coarser on its upper pyramid levels): a
    # centimetre-level pose, which verification by ICP then refines.
    t_mm, r_deg = pose_error(T, T_q)
    assert t_mm < 30.0 and r_deg < 1.0


def teleport_sequence():
    """20 frames moving 0.5 m sideways while turning 40 degrees (2.5 cm, 2 degrees per frame),
    then a teleport back to where the camera was at frame 3 (50 cm / 40 degrees away) and the
    same path again from there."""
    path = [yaw_pose(-0.25 + 0.5 * i / 19, -20.0 + 40.0 * i / 19) for i in range(20)]
    return path + path[3:13]


def board_frame(index: int) -> RGBDFrame:
    """A view the map does not explain: a random-colour board 1 m in front of the camera."""
    rng = np.random.default_rng(index)
    depth = np.full((K.height, K.width), 1.0, np.float32)
    color = np.repeat(np.repeat(rng.integers(0, 256, (K.height // 8, K.width // 8, 3), dtype=np.uint8), 8, 0), 8, 1)
    return RGBDFrame(color=color, depth=depth, timestamp=index / 30.0, index=index, gt_pose=None)


def test_teleport_is_flagged_not_fused_and_relocalised():
    poses = teleport_sequence()
    slam = SurfelSLAM(SLAMConfig(initial_pose="ground_truth"), K)
    sizes = []
    for i, T in enumerate(poses):
        r = slam.step(frame_at(T, i))
        sizes.append(len(slam.map))
        if i < 20:
            assert r.tracking_ok, (i, r.reason)
    ok = slam.tracking_ok
    # The teleport frame is flagged and not fused; so are the frames until the system is lost.
    lost_after = slam.config.quality.lost_after
    assert not ok[20:20 + lost_after].any()
    assert sizes[20 + lost_after - 1] == sizes[19]
    ev = slam.events
    # Relocalised on the first lost frame, in the same map, at the true pose (and once more on
    # the next frame at most, where the motion model has no velocity yet).
    reloc = [r["frame"] for r in ev.relocalisations]
    assert reloc[0] == 20 + lost_after and reloc[-1] <= 21 + lost_after, reloc
    assert ev.lost_intervals == [[20, 19 + lost_after]]
    assert ok[20 + lost_after:].all()
    _, est = slam.trajectory()
    for i in range(20 + lost_after, len(poses)):
        t_mm, r_deg = pose_error(est[i], poses[i])
        assert t_mm < 10.0 and r_deg < 0.5, (i, t_mm, r_deg)
    assert len(slam.keyframes) >= 2


def test_lost_in_an_unknown_view_accepts_no_candidate():
    path = teleport_sequence()[:12]
    slam = SurfelSLAM(SLAMConfig(initial_pose="ground_truth"), K)
    for i, T in enumerate(path):
        assert slam.step(frame_at(T, i)).tracking_ok
    n = len(slam.map)
    for i in range(12, 18):
        r = slam.step(board_frame(i))
        assert not r.tracking_ok
    ev = slam.events
    assert ev.relocalisations == [] and ev.rejected_candidates > 0
    assert ev.lost_intervals == [[12, None]] and slam.lost and len(slam.map) == n
