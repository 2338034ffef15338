"""Frame-to-model tracking, image pyramids and frame-to-frame odometry on analytic scenes.

The scenes are ray-cast exactly here (a box-shaped room with two boxes in it, or one plane), with a
smooth procedural texture that is a function of the world point, so two views of the scene are
photometrically consistent and the true relative pose is known exactly.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from surfels.camera import Intrinsics, RGBDFrame, backproject, transform_points
from surfels.odometry import frame_to_frame_odometry, render_from_frame
from surfels.pyramid import downsample_depth, downsample_intensity, level_intrinsics, normals_from_vertices
from surfels.trajectory import rotation_angle_deg
from surfels.tracking import (
    FrameToModelTracker,
    TrackingConfig,
    predict_initial_pose,
    se3_exp,
)

ROOM = (np.array([-2.0, -1.5, -1.0]), np.array([2.0, 1.5, 3.5]))
BOXES = [
    (np.array([0.3, 0.2, 2.0]), np.array([0.3, 0.3, 0.3])),
    (np.array([-0.6, -0.3, 1.6]), np.array([0.2, 0.25, 0.2])),
]
# A "room" whose only visible wall is the plane z = 2 m: everything else is 100 m away.
PLANE_ONLY = (np.array([-100.0, -100.0, -100.0]), np.array([100.0, 100.0, 2.0]))

K_SMALL = Intrinsics(320, 240, 262.5, 262.5, 159.5, 119.5)
# A small motion: 2 cm / 1.5 cm / 1 cm translation and about 1.5 degrees of rotation.
XI_SMALL = np.array([0.02, -0.01, 0.015, 0.01, -0.02, 0.015])


def texture(p: np.ndarray) -> np.ndarray:
    """Smooth RGB texture in [0, 1] of world points (..., 3) in metres (wavelengths 6 to 29 cm)."""
    a = np.array([[1.0, 0.3, 0.7], [0.2, 1.0, -0.5], [-0.6, 0.4, 1.0]])
    ph = p @ a.T
    r = 0.5 + 0.2 * np.sin(2 * np.pi * ph[..., 0] / 0.23) + 0.15 * np.sin(2 * np.pi * ph[..., 1] / 0.07)
    g = 0.5 + 0.2 * np.sin(2 * np.pi * ph[..., 1] / 0.19) + 0.15 * np.sin(2 * np.pi * ph[..., 2] / 0.09)
    b = 0.5 + 0.2 * np.sin(2 * np.pi * ph[..., 2] / 0.29) + 0.15 * np.sin(2 * np.pi * ph[..., 0] / 0.06)
    return np.clip(np.stack([r, g, b], -1), 0.0, 1.0)


def render_scene(K: Intrinsics, T_wc: np.ndarray, room=ROOM, boxes=BOXES) -> tuple[np.ndarray, np.ndarray]:
    """Exact depth (HxW float32 m) and colour (HxWx3 uint8) of the scene seen from T_wc (any sign of fy)."""
    v, u = np.mgrid[0 : K.height, 0 : K.width].astype(np.float64)
    ray_c = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], -1)  # z = 1: t is the depth
    d = ray_c @ T_wc[:3, :3].T
    o = T_wc[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        lo, hi = room
        exit_t = np.where(d > 0, (hi - o) / d, (lo - o) / d)
        t = np.nanmin(np.where(np.isfinite(exit_t), exit_t, np.inf), -1)
        for c, h in boxes:
            t1, t2 = (c - h - o) / d, (c + h - o) / d
            t_near = np.nanmax(np.minimum(t1, t2), -1)
            t_far = np.nanmin(np.maximum(t1, t2), -1)
            hit = (t_near < t_far) & (t_near > 0) & (t_near < t)
            t = np.where(hit, t_near, t)
    color = (texture(o + d * t[..., None]) * 255).round().astype(np.uint8)
    return t.astype(np.float32), color


def pose_error(T: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(translation error in mm, rotation error in degrees) of T against T_true."""
    E = np.linalg.inv(T_true) @ T
    return float(np.linalg.norm(E[:3, 3]) * 1e3), rotation_angle_deg(E[:3, :3])


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def make_pair(K: Intrinsics, T_ref: np.ndarray, T_live: np.ndarray, **scene):
    d0, c0 = render_scene(K, T_ref, **scene)
    d1, c1 = render_scene(K, T_live, **scene)
    return render_from_frame(d0, c0, K, T_ref), d1, c1


# ------------------------------------------------------------------------------ SE(3) and init


def test_se3_exp_matches_matrix_exponential():
    from scipy.linalg import expm

    xi = np.array([0.1, -0.2, 0.3, 0.4, -0.1, 0.25])
    A = np.zeros((4, 4))
    v, w = xi[:3], xi[3:]
    A[:3, :3] = [[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]
    A[:3, 3] = v
    np.testing.assert_allclose(se3_exp(xi), expm(A), atol=1e-12)
    np.testing.assert_allclose(se3_exp(np.zeros(6)), np.eye(4))


def test_predict_initial_pose_constant_velocity_and_identity():
    step = se3_exp(np.array([0.01, 0.0, 0.02, 0.0, 0.03, 0.0]))
    T0 = se3_exp(np.array([1.0, 2.0, 3.0, 0.1, 0.2, 0.3]))
    T1 = T0 @ step
    np.testing.assert_allclose(predict_initial_pose([T0, T1], "constant_velocity"), T1 @ step, atol=1e-12)
    np.testing.assert_allclose(predict_initial_pose([T0, T1], "identity"), T1)
    np.testing.assert_allclose(predict_initial_pose([T1], "constant_velocity"), T1)
    np.testing.assert_allclose(predict_initial_pose([], "identity"), np.eye(4))
    with pytest.raises(ValueError, match="mode"):
        predict_initial_pose([T0], "bogus")


# ------------------------------------------------------------------------------ pyramid


def test_downsample_depth_averages_valid_and_drops_discontinuities():
    d = torch.tensor([[1.0, 1.02, 2.0, 0.0], [1.0, 1.02, 1.0, 0.0]])
    out = downsample_depth(d)
    assert out.shape == (1, 2)
    assert out[0, 0] == pytest.approx(1.01)  # plain average of a smooth block
    assert out[0, 1] == 0.0  # 1 m and 2 m in one block: a discontinuity, no depth


def test_downsample_intensity_ignores_invalid_pixels():
    img = torch.full((8, 8), 0.5)
    valid = torch.ones(8, 8, dtype=torch.bool)
    img[:, :4] = 7.0  # garbage where there is no data
    valid[:, :4] = False
    out, ok = downsample_intensity(img, valid)
    assert out.shape == (4, 4)
    assert torch.allclose(out[ok], torch.tensor(0.5))  # garbage never leaks into valid pixels
    assert not ok[:, 0].any() and ok[:, 3].all()


def test_level_intrinsics_keep_a_plane_consistent_across_levels():
    # A fronto-parallel plane at 2 m, down-sampled, must back-project to the same plane with the
    # level's intrinsics (checks the pixel-centre convention of the pyramid).
    K = Intrinsics(64, 48, 50.0, -45.0, 31.0, 24.0)
    T = np.eye(4)
    T[:3, :3] = se3_exp(np.array([0, 0, 0, 0.3, -0.2, 0.0]))[:3, :3]
    depth, _ = render_scene(K, T, room=PLANE_ONLY, boxes=[])
    d1 = downsample_depth(torch.from_numpy(depth)).numpy()
    K1 = level_intrinsics(K, 2)[1]
    pts = transform_points(T, backproject(d1, K1))[d1 > 0]
    assert len(pts) > 0.9 * d1.size
    np.testing.assert_allclose(pts[:, 2], 2.0, atol=2e-3)


def test_normals_face_the_camera_for_either_sign_of_fy():
    for fy in (262.5, -262.5):
        K = Intrinsics(32, 24, 262.5, fy, 15.5, 11.5)
        depth, _ = render_scene(K, np.eye(4), room=PLANE_ONLY, boxes=[])
        v = torch.from_numpy(backproject(depth, K))
        n, ok = normals_from_vertices(v, torch.from_numpy(depth > 0))
        assert ok.sum() == (32 - 2) * (24 - 2)
        assert torch.allclose(n[ok], torch.tensor([0.0, 0.0, -1.0]), atol=1e-5)


# ------------------------------------------------------------------------------ tracking


@pytest.mark.parametrize("use_rgb", [False, True])
def test_tracker_recovers_known_small_motion(use_rgb):
    T_ref = se3_exp(np.array([0.1, -0.05, 0.2, 0.05, 0.1, -0.02]))  # a non-trivial world frame
    T_live = T_ref @ se3_exp(XI_SMALL)
    model, d1, c1 = make_pair(K_SMALL, T_ref, T_live)
    res = FrameToModelTracker(K_SMALL, TrackingConfig(use_rgb=use_rgb)).track(d1, c1, model, T_ref)
    assert res.ok, res.reason
    assert res.reason == ""
    dt_mm, dr_deg = pose_error(res.T_wc, T_live)
    assert dt_mm < 1.0 and dr_deg < 0.1, (dt_mm, dr_deg)
    assert pose_error(T_ref, T_live)[0] > 20.0  # the motion to recover was not trivial
    assert res.stats["inlier_ratio"] > 0.8
    assert res.stats["icp_rmse_m"] < 1e-3
    if use_rgb:
        assert res.stats["rgb_pixels"] > 0.5 * d1.size and res.stats["rgb_rmse"] < 0.02


def test_tracker_with_negative_fy():
    K = Intrinsics(320, 240, 262.5, -262.5, 159.5, 119.5)  # ICL-NUIM style: image y axis flipped
    T_live = se3_exp(XI_SMALL)
    model, d1, c1 = make_pair(K, np.eye(4), T_live)
    res = FrameToModelTracker(K, TrackingConfig()).track(d1, c1, model, np.eye(4))
    assert res.ok, res.reason
    dt_mm, dr_deg = pose_error(res.T_wc, T_live)
    assert dt_mm < 1.0 and dr_deg < 0.1, (dt_mm, dr_deg)


def test_tracker_stopping_at_half_resolution_is_still_accurate():
    T_live = se3_exp(XI_SMALL)
    model, d1, c1 = make_pair(K_SMALL, np.eye(4), T_live)
    res = FrameToModelTracker(K_SMALL, TrackingConfig(finest_level=1)).track(d1, c1, model, np.eye(4))
    assert res.ok, res.reason
    dt_mm, dr_deg = pose_error(res.T_wc, T_live)
    assert dt_mm < 2.0 and dr_deg < 0.1, (dt_mm, dr_deg)


def test_tracker_accepts_a_model_rendered_at_its_finest_level():
    # The model prediction rendered directly at 160x120 (level 1) serves a tracker that stops at
    # level 1: same accuracy bound as the full-resolution model above, without the 4x larger render.
    T_live = se3_exp(XI_SMALL)
    tracker = FrameToModelTracker(K_SMALL, TrackingConfig(finest_level=1))
    K_half = tracker.render_intrinsics()
    assert (K_half.width, K_half.height) == (160, 120)
    d0, c0 = render_scene(K_half, np.eye(4))
    model_half = render_from_frame(d0, c0, K_half, np.eye(4))
    d1, c1 = render_scene(K_SMALL, T_live)
    assert tracker.model_level(model_half) == 1
    res = tracker.track(d1, c1, model_half, np.eye(4))
    assert res.ok, res.reason
    dt_mm, dr_deg = pose_error(res.T_wc, T_live)
    assert dt_mm < 2.0 and dr_deg < 0.1, (dt_mm, dr_deg)
    # A full-resolution model is level 0; a render of an unrelated size is its own level 0.
    assert tracker.model_level(render_from_frame(*render_scene(K_SMALL, np.eye(4)), K_SMALL, np.eye(4))) == 0
    K_odd = Intrinsics(100, 80, 80.0, 80.0, 49.5, 39.5)
    assert tracker.model_level(render_from_frame(*render_scene(K_odd, np.eye(4)), K_odd, np.eye(4))) == 0


def test_schedule_moves_down_to_the_width_cap():
    # 640x480 frames: the default (2 levels, 10/5, finest 0) becomes the CPU preset at 320x240.
    cfg = TrackingConfig()
    eff = cfg.for_width(640)
    assert (eff.pyramid_levels, eff.iterations, eff.finest_level) == (3, (10, 10, 5), 1)
    assert FrameToModelTracker(Intrinsics(640, 480, 525.0, 525.0, 319.5, 239.5), cfg).render_intrinsics().width == 320
    two = cfg.for_width(1280)
    assert (two.pyramid_levels, two.iterations, two.finest_level) == (4, (10, 10, 10, 5), 2)
    ef = TrackingConfig(pyramid_levels=3, iterations=(10, 5, 4)).for_width(640)  # ElasticFusion's schedule
    assert (ef.pyramid_levels, ef.iterations, ef.finest_level) == (4, (10, 10, 5, 4), 1)
    # At or below the cap, or with the cap off, the schedule is the one given.
    assert cfg.for_width(320) is cfg and TrackingConfig(max_track_width=0).for_width(640).finest_level == 0
    preset = TrackingConfig(pyramid_levels=4, iterations=(10, 10, 5, 4), finest_level=1)
    assert preset.for_width(640) is preset
    with pytest.raises(ValueError, match="max_track_width"):
        TrackingConfig(max_track_width=-1)


def test_frame_without_depth_fails_with_reason():
    model, d1, c1 = make_pair(K_SMALL, np.eye(4), se3_exp(XI_SMALL))
    T_init = se3_exp(np.array([0.5, 0, 0, 0, 0, 0]))
    res = FrameToModelTracker(K_SMALL).track(np.zeros_like(d1), c1, model, T_init)
    assert not res.ok and res.reason == "no depth"
    np.testing.assert_array_equal(res.T_wc, T_init)


def test_empty_model_fails_with_reason():
    model, d1, c1 = make_pair(K_SMALL, np.eye(4), se3_exp(XI_SMALL))
    model.index[:] = -1  # nothing rendered (e.g. an empty map)
    res = FrameToModelTracker(K_SMALL).track(d1, c1, model, np.eye(4))
    assert not res.ok and res.reason == "no model"


def test_single_plane_is_singular_for_icp_but_solved_with_rgb():
    # A textured plane: ICP cannot see sliding along it (3 unobservable directions); colour can.
    T_live = se3_exp(XI_SMALL)
    model, d1, c1 = make_pair(K_SMALL, np.eye(4), T_live, room=PLANE_ONLY, boxes=[])
    icp = FrameToModelTracker(K_SMALL, TrackingConfig(use_rgb=False)).track(d1, c1, model, np.eye(4))
    assert not icp.ok and icp.reason == "singular system"
    np.testing.assert_array_equal(icp.T_wc, np.eye(4))  # a failed frame keeps the initial guess
    assert np.all(np.isfinite(icp.stats["T_wc_estimate"]))  # the truncated solve never explodes
    rgb = FrameToModelTracker(K_SMALL, TrackingConfig(use_rgb=True)).track(d1, c1, model, np.eye(4))
    assert rgb.ok, rgb.reason
    dt_mm, dr_deg = pose_error(rgb.T_wc, T_live)
    assert dt_mm < 1.0 and dr_deg < 0.1, (dt_mm, dr_deg)


def test_huge_wrong_initial_guess_is_flagged():
    T_live = se3_exp(XI_SMALL)
    model, d1, c1 = make_pair(K_SMALL, np.eye(4), T_live)
    T_bad = se3_exp(np.array([0.0, 0.0, 0.0, 0.0, np.radians(120.0), 0.0]))  # facing another wall
    res = FrameToModelTracker(K_SMALL).track(d1, c1, model, T_bad)
    assert not res.ok, res.stats
    assert res.reason in ("too few inliers", "implausible jump", "singular system")


def test_implausible_jump_is_flagged():
    T_live = se3_exp(XI_SMALL)  # 2.7 cm away from the initial guess
    model, d1, c1 = make_pair(K_SMALL, np.eye(4), T_live)
    res = FrameToModelTracker(K_SMALL, TrackingConfig(max_translation_jump_m=0.01)).track(d1, c1, model, np.eye(4))
    assert not res.ok and res.reason == "implausible jump"
    assert pose_error(res.stats["T_wc_estimate"], T_live)[0] < 1.0  # the estimate itself was right


def test_bad_inputs_raise_clear_errors():
    model, d1, c1 = make_pair(K_SMALL, np.eye(4), np.eye(4))
    tr = FrameToModelTracker(K_SMALL)
    with pytest.raises(ValueError, match="depth must be 240x320"):
        tr.track(d1[:100], c1, model, np.eye(4))
    with pytest.raises(ValueError, match="T_init"):
        tr.track(d1, c1, model, np.eye(3))
    with pytest.raises(ValueError, match="iterations"):
        TrackingConfig(pyramid_levels=4, iterations=(10, 5, 4))
    with pytest.raises(ValueError, match="init"):
        TrackingConfig(init="zero")


def test_render_from_frame_is_in_the_world_frame():
    T = se3_exp(np.array([0.3, -0.2, 0.1, 0.2, 0.1, -0.3]))
    depth, color = render_scene(K_SMALL, T)
    m = render_from_frame(depth, color, K_SMALL, T)
    valid = m.valid.numpy()
    assert valid.mean() > 0.9
    expected = transform_points(T, backproject(depth, K_SMALL))
    np.testing.assert_allclose(m.vertex.numpy()[valid], expected[valid], atol=1e-5)
    # Normals face the camera: (camera centre - point) . n > 0.
    to_cam = T[:3, 3] - m.vertex.numpy()[valid]
    assert np.all((to_cam * m.normal.numpy()[valid]).sum(-1) > 0)


# ------------------------------------------------------------------------------ odometry baseline


def _sequence(K: Intrinsics, n: int) -> tuple[list[RGBDFrame], list[np.ndarray]]:
    step = se3_exp(np.array([0.01, 0.004, -0.008, 0.004, 0.01, 0.003]))
    poses = [np.eye(4)]
    for _ in range(n - 1):
        poses.append(poses[-1] @ step)
    frames = []
    for i, T in enumerate(poses):
        d, c = render_scene(K, T)
        frames.append(RGBDFrame(color=c, depth=d, timestamp=0.1 * i, index=i))
    return frames, poses


@pytest.mark.parametrize("method, tol_mm", [("tracker", 1.0), ("open3d_point_to_plane", 3.0)])
def test_frame_to_frame_odometry_follows_a_short_sequence(method, tol_mm):
    frames, poses = _sequence(K_SMALL, 4)
    # The room's back wall is 3.5 m away: raise open3d's default 3 m depth cut-off to see it.
    res = frame_to_frame_odometry(frames, K_SMALL, method=method, depth_max_m=5.0)
    assert res.poses.shape == (4, 4, 4) and res.failures == []
    np.testing.assert_allclose(res.timestamps, [0.0, 0.1, 0.2, 0.3])
    for T, T_true in zip(res.poses, poses):
        dt_mm, dr_deg = pose_error(T, T_true)
        assert dt_mm < tol_mm and dr_deg < 0.2, (method, dt_mm, dr_deg)


def test_frame_to_frame_odometry_rejects_unknown_method():
    with pytest.raises(ValueError, match="method"):
        frame_to_frame_odometry([], K_SMALL, method="magic")


def test_icp_scale_floor_follows_the_depth_noise_model():
    K = Intrinsics(320, 240, 262.0, 262.0, 160.0, 120.0)
    sigma_1m = 0.0012 + 0.0019 * (1.0 - 0.4) ** 2  # the noise model at 1 m (Nguyen et al. 2012)
    on = FrameToModelTracker(K, TrackingConfig(icp_sigma_noise_floor=True))
    assert on._icp_sigma_floor(0) == pytest.approx(sigma_1m)
    assert on._icp_sigma_floor(1) == pytest.approx(sigma_1m / 2)  # mean of 4 raw depths
    off = FrameToModelTracker(K, TrackingConfig(icp_sigma_noise_floor=False))
    assert off._icp_sigma_floor(0) == pytest.approx(0.0005)
    plain = FrameToModelTracker(K, TrackingConfig(icp_sigma_noise_floor=True, icp_depth_noise_weighting=False))
    assert plain._icp_sigma_floor(0) == pytest.approx(0.0005)


def test_noisy_320_frames_follow_the_camera():
    """Noisy 320x240 frames (the known problem of issue 11): with the ICP scale floored at the
    sensor's noise the estimate follows the camera (mean position error 3.0 mm over 30 frames of
    'multi', seed 1); with the scale free to fall below it, the ICP term locks the pose to the
    previous one (7.6 mm)."""
    from objectfusion.synthetic.sequence import SyntheticSequence
    from surfels.config import SLAMConfig
    from surfels.slam import SurfelSLAM

    seq = SyntheticSequence(preset="multi", frames=30, seed=1, noise=True, width=320, height=240)
    errors = {}
    for floor in (True, False):
        cfg = SLAMConfig()
        cfg.tracking.icp_sigma_noise_floor = floor
        slam = SurfelSLAM(cfg, seq.intrinsics)
        T0inv, err = np.linalg.inv(seq.pose(0)), []
        for i in range(30):
            r = slam.step(seq[i])
            est = np.linalg.inv(slam.trajectory()[1][0]) @ r.pose
            err.append(np.linalg.norm(est[:3, 3] - (T0inv @ seq.pose(i))[:3, 3]))
        errors[floor] = float(np.mean(err))
    assert errors[True] < 0.005
    assert errors[False] > errors[True] + 0.002


def test_color_time_motion_scales_the_last_motion_to_the_gap():
    from surfels.tracking import color_time_motion

    step = se3_exp(np.array([0.0, 0.0, 0.0, 0.0, np.radians(0.9), 0.0]))  # one frame (1/30 s)
    step[:3, 3] = [0.012, 0.0, -0.006]
    prev = [np.eye(4), step]
    T = color_time_motion(prev, [0.0, 1 / 30], t_depth=2 / 30, t_color=2 / 30 + 1 / 60)  # colour half a frame later
    np.testing.assert_allclose(T[:3, 3], [0.006, 0.0, -0.003], atol=1e-12)
    assert abs(rotation_angle_deg(T[:3, :3]) - 0.45) < 1e-9
    back = color_time_motion(prev, [0.0, 1 / 30], t_depth=1.0, t_color=1.0 - 1 / 60)  # colour earlier
    np.testing.assert_allclose(back[:3, 3], -T[:3, 3], atol=1e-12)
    np.testing.assert_allclose(back[:3, :3] @ T[:3, :3], np.eye(3), atol=1e-12)
    assert color_time_motion(prev, [0.0, 1 / 30], 1.0, 1.0) is None  # same instant
    assert color_time_motion(prev[1:], [1 / 30], 1.0, 1.01) is None  # no velocity yet
    assert color_time_motion(prev, [0.0, 1.0], 1.0, 1.01) is None  # poses too far apart in time


def test_colour_taken_at_another_instant_is_compared_from_where_it_was_taken():
    # A textured plane: only colour sees sliding along it, so a colour image taken 1 cm further
    # along (another instant) moves the estimate there unless the tracker knows the gap.
    T_live = se3_exp(XI_SMALL)
    T_dc = se3_exp(np.array([0.01, 0.004, 0.0, 0.0, 0.0, 0.0]))  # colour camera in the depth camera's frame
    model, _, _ = make_pair(K_SMALL, np.eye(4), T_live, room=PLANE_ONLY, boxes=[])
    d1, _ = render_scene(K_SMALL, T_live, room=PLANE_ONLY, boxes=[])
    _, c1 = render_scene(K_SMALL, T_live @ T_dc, room=PLANE_ONLY, boxes=[])
    tracker = FrameToModelTracker(K_SMALL, TrackingConfig(use_rgb=True))
    plain = tracker.track(d1, c1, model, np.eye(4))
    known = tracker.track(d1, c1, model, np.eye(4), color_motion=T_dc)
    assert plain.ok and known.ok, (plain.reason, known.reason)
    assert pose_error(plain.T_wc, T_live)[0] > 7.0  # pulled towards the colour instant
    dt_mm, dr_deg = pose_error(known.T_wc, T_live)
    assert dt_mm < 1.0 and dr_deg < 0.1, (dt_mm, dr_deg)


def test_fill_holes_sets_a_hole_to_the_mean_of_its_valid_neighbours():
    from surfels.pyramid import fill_holes

    img = torch.tensor([[1.0, 2.0, 3.0], [4.0, 0.0, 6.0], [7.0, 8.0, 0.0]])
    valid = torch.tensor([[True, True, True], [True, False, True], [True, True, False]])
    out, v = fill_holes(img, valid, 1)
    assert v.all()
    assert out[1, 1].item() == pytest.approx((1 + 2 + 3 + 4 + 6 + 7 + 8) / 7)
    assert out[2, 2].item() == pytest.approx((6 + 8) / 2)  # its valid neighbours before the pass
    assert torch.equal(out[valid], img[valid])
