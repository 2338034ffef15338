"""Rotation pre-alignment (surfels.rotation_prealign) and fast-rotation tracking on the analytic
room of test_tracking (exact ray casting, a smooth texture that is a function of the world point)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from surfels.camera import Intrinsics
from surfels.odometry import render_from_frame
from surfels.rotation_prealign import prealign_coarse_to_fine, prealign_rotation, pixel_rays
from surfels.tracking import FrameToModelTracker, TrackingConfig, se3_exp
from surfels.trajectory import rotation_angle_deg
from tests.test_tracking import K_SMALL, make_pair, pose_error, render_scene

from objectfusion.synthetic.fast_rotation import yaw_sweep_poses


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _rot(axis, deg):
    return se3_exp(np.concatenate([np.zeros(3), np.radians(deg) * np.asarray(axis, float) / np.linalg.norm(axis)]))


def _photo(model, tracker, level):
    """The tracker's model image (intensity, scaled gradients, validity) at ``level``."""
    return tracker._model_pyramid(model, torch.device("cpu"))[level]


def test_prealign_recovers_a_pure_rotation_from_intensity_alone():
    # Live camera turned 2.5 degrees about a tilted axis: about 11 px at 320x240, 6 px at 160x120
    # (the test texture's shortest wavelength is ~4 px there: one level alone stops near 1 deg).
    T_live = _rot([0.2, 1.0, 0.1], 2.5)
    model, d1, c1 = make_pair(K_SMALL, np.eye(4), T_live)
    tracker = FrameToModelTracker(K_SMALL, TrackingConfig(pyramid_levels=2, iterations=(10, 5)))
    live = tracker._live_pyramid(torch.from_numpy(d1), torch.from_numpy(c1.astype(np.float32).mean(-1) / 255.0))
    mdl = _photo(model, tracker, 1)
    K1 = K_SMALL.scaled(0.5)
    # The tracker's own live intensity (luma) at level 1.
    from surfels.pyramid import downsample_intensity, intensity_from_rgb

    img1, _ = downsample_intensity(intensity_from_rgb(torch.from_numpy(c1)))
    res = prealign_coarse_to_fine(img1, K1, mdl.photo, mdl.intrinsics, np.eye(3), stop_level=0)
    assert res.applied and res.rmse_after < 0.5 * res.rmse_before, res
    err = rotation_angle_deg(res.R_rc.T @ T_live[:3, :3])
    assert err < 0.05, err  # from 2.5 degrees off to a small fraction of a coarse pixel (0.44 deg)
    # Stopping one level coarser (the default, 80x60 here: 0.87 deg pixels) is still well inside
    # the ICP + RGB solve's basin.
    res = prealign_coarse_to_fine(img1, K1, mdl.photo, mdl.intrinsics, np.eye(3))
    assert res.applied
    assert rotation_angle_deg(res.R_rc.T @ T_live[:3, :3]) < 0.2
    single = prealign_rotation(img1, pixel_rays(K1), mdl.photo, mdl.intrinsics, np.eye(3))
    assert rotation_angle_deg(single.R_rc.T @ T_live[:3, :3]) > 0.5  # why the coarser levels are needed
    assert live[1] is not None


def test_prealign_is_not_applied_when_it_cannot_help():
    # Already aligned: no step lowers the error, so the input rotation comes back unchanged.
    model, d1, c1 = make_pair(K_SMALL, np.eye(4), np.eye(4))
    tracker = FrameToModelTracker(K_SMALL, TrackingConfig(pyramid_levels=2, iterations=(10, 5)))
    from surfels.pyramid import downsample_intensity, intensity_from_rgb

    img1, _ = downsample_intensity(intensity_from_rgb(torch.from_numpy(c1)))
    mdl = _photo(model, tracker, 1)
    R0 = np.eye(3)
    res = prealign_rotation(img1, pixel_rays(K_SMALL.scaled(0.5)), mdl.photo, mdl.intrinsics, R0)
    assert rotation_angle_deg(res.R_rc) < 0.05
    # A featureless (constant) model gives no gradient: nothing is applied.
    flat = mdl.photo.clone()
    flat[0, 1:3] = 0.0
    res = prealign_rotation(img1, pixel_rays(K_SMALL.scaled(0.5)), flat, mdl.intrinsics, _rot([0, 1, 0], 2.0)[:3, :3])
    assert not res.applied
    assert np.allclose(res.R_rc, _rot([0, 1, 0], 2.0)[:3, :3])


def test_tracker_with_prealignment_converges_from_a_fast_turn():
    # 3 degrees of yaw between the render and the live frame (a 90 deg/s turn at 30 Hz starting
    # from rest, so the constant-velocity guess is the render's pose): ~14 px at 320x240.
    T_live = _rot([0.0, 1.0, 0.0], 3.0) @ se3_exp(np.array([0.01, 0.0, 0.005, 0.0, 0.0, 0.0]))
    model, d1, c1 = make_pair(K_SMALL, np.eye(4), T_live)
    cfg = TrackingConfig(rotation_prealign=False)
    pre = FrameToModelTracker(K_SMALL, TrackingConfig(rotation_prealign=True)).track(d1, c1, model, np.eye(4))
    assert pre.ok, pre.reason
    assert pre.stats["prealign_applied"]
    dt_mm, dr_deg = pose_error(pre.T_wc, T_live)
    assert dt_mm < 2.0 and dr_deg < 0.1, (dt_mm, dr_deg)
    plain = FrameToModelTracker(K_SMALL, cfg).track(d1, c1, model, np.eye(4))
    plain_err = pose_error(plain.T_wc if plain.ok else plain.stats["T_wc_estimate"], T_live)
    # Without it the same start slides into the rotation / translation ambiguity (the turn is
    # explained partly as a sideways move: ~16 cm off here) or fails.
    assert plain_err[0] > 20.0 or plain_err[1] > 1.0 or not plain.ok, plain_err


def test_yaw_sweep_poses_peak_rate_and_fixed_centres():
    from objectfusion.synthetic.trajectory import path_speeds

    base = np.tile(np.eye(4), (91, 1, 1))
    base[:, :3, 3] = np.linspace(0, 1, 91)[:, None] * np.array([0.3, 0.0, 0.1])
    poses = yaw_sweep_poses(base, 30.0, peak_rate_deg_s=90.0, amplitude_deg=30.0)
    assert np.allclose(poses[:, :3, 3], base[:, :3, 3])  # the yaw turns about the camera centre
    _, ang = path_speeds(poses, 30.0)
    # Peak 90 deg/s (sampled at 30 Hz: the chord rate is within 0.5 % of the peak).
    assert 89.0 < np.degrees(ang.max()) <= 90.0
    yaw = np.degrees(np.arctan2(poses[:, 1, 0], poses[:, 0, 0]))
    assert abs(yaw.max() - 30.0) < 0.5 and abs(yaw.min() + 30.0) < 0.5
    with pytest.raises(ValueError, match="base_poses"):
        yaw_sweep_poses(np.eye(4), 30.0)
