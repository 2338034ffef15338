"""SLAM box prediction (eq. 10-15) on analytic, noise-free depth images."""

from __future__ import annotations

import numpy as np
import pytest

from objectfusion.targets.prediction import (
    anchor_boxes,
    clip_boxes,
    patch_mean_depth,
    predict_boxes,
    project_3d_boxes,
)
from surfels.camera import Intrinsics, pixel_grid

INTR = Intrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)


def translation(t) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = t
    return T


def yaw(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    return T


def card_scene(intr: Intrinsics, T_wc: np.ndarray, card_z=1.5, wall_z=3.0, half=(0.2, 0.15)) -> np.ndarray:
    """Depth of a fronto-parallel card (|x| <= half[0], |y| <= half[1] at z_w = card_z) in front of
    a wall z_w = wall_z, seen from camera pose T_wc (world frame)."""
    u, v = pixel_grid(intr)
    rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], -1).astype(np.float64)
    d_w = rays @ T_wc[:3, :3].T
    o = T_wc[:3, 3]
    s_card = (card_z - o[2]) / d_w[..., 2]
    hit = o + s_card[..., None] * d_w
    on_card = (np.abs(hit[..., 0]) <= half[0]) & (np.abs(hit[..., 1]) <= half[1]) & (s_card > 0)
    s_wall = (wall_z - o[2]) / d_w[..., 2]
    return np.where(on_card, s_card, s_wall).astype(np.float32)  # ray z in the camera is 1


def card_box(intr: Intrinsics, T_wc: np.ndarray, card_z=1.5, half=(0.2, 0.15)) -> np.ndarray:
    """Exact 2D box (xywh) of the card: bounding rectangle of its projected corners."""
    corners = np.array([[sx * half[0], sy * half[1], card_z] for sx in (-1, 1) for sy in (-1, 1)])
    pc = (corners - T_wc[:3, 3]) @ T_wc[:3, :3]
    u = intr.fx * pc[:, 0] / pc[:, 2] + intr.cx
    v = intr.fy * pc[:, 1] / pc[:, 2] + intr.cy
    return np.array([u.min(), v.min(), u.max() - u.min(), v.max() - v.min()])


def test_patch_mean_ignores_holes_and_image_border():
    depth = np.zeros((10, 10), np.float32)
    depth[0:2, 0:2] = [[1.0, 2.0], [0.0, 3.0]]
    mean, count = patch_mean_depth(depth, np.array([0.2]), np.array([0.4]), 1)
    assert count[0] == 3 and mean[0] == pytest.approx(2.0)
    mean, count = patch_mean_depth(depth, np.array([8.0]), np.array([8.0]), 1)
    assert count[0] == 0 and np.isnan(mean[0])


@pytest.mark.parametrize("t", [(0.2, -0.1, 0.3), (-0.15, 0.05, -0.4)])
def test_pure_translation_puts_box_where_geometry_says(t):
    """Card at 1.5 m in front of a wall: its box in frame k predicted into frame p (camera moved by
    t) matches the card's exact box in frame p within 1 px, size scaled by z_k / z_p."""
    T_k, T_p = np.eye(4), translation(t)
    depth_k = card_scene(INTR, T_k)
    box_k = card_box(INTR, T_k)
    pred, keep = predict_boxes(box_k[None], depth_k, T_k, T_p, INTR, patch_radius=3)
    assert keep[0]
    np.testing.assert_allclose(pred[0], card_box(INTR, T_p), atol=1.0)
    assert pred[0, 2] == pytest.approx(box_k[2] * 1.5 / (1.5 - t[2]), rel=1e-6)


def test_prediction_with_negative_fy_and_holes():
    intr = Intrinsics(640, 480, 481.2, -480.0, 319.5, 239.5)  # ICL-NUIM style
    T_k, T_p = translation((0.05, 0.1, 0.0)), translation((0.25, -0.05, 0.2))
    depth_k = card_scene(intr, T_k)
    rng = np.random.default_rng(0)
    depth_k[rng.random(depth_k.shape) < 0.4] = 0.0  # 40 % holes: the patch mean of the rest is exact
    pred, keep = predict_boxes(card_box(intr, T_k)[None], depth_k, T_k, T_p, intr)
    assert keep[0]
    np.testing.assert_allclose(pred[0], card_box(intr, T_p), atol=1.0)


def test_rotation_and_world_frame_cancel_like_transf0():
    """Eq. 13 divides both poses by transf_0: changing the world frame must not change the result."""
    T_k, T_p = yaw(0.0), yaw(8.0) @ translation((0.1, 0.0, 0.1))
    depth_k = card_scene(INTR, T_k)
    box = card_box(INTR, T_k)[None]
    pred, keep = predict_boxes(box, depth_k, T_k, T_p, INTR)
    assert keep[0]
    G = yaw(-30.0) @ translation((1.0, 2.0, 3.0))  # transf_0^-1, any rigid change of world frame
    pred_g, keep_g = predict_boxes(box, depth_k, G @ T_k, G @ T_p, INTR)
    assert keep_g[0]
    np.testing.assert_allclose(pred_g, pred, atol=1e-6)
    # and the centre lands where the card's centre projects
    c = (np.array([0.0, 0.0, 1.5]) - T_p[:3, 3]) @ T_p[:3, :3]
    u = INTR.fx * c[0] / c[2] + INTR.cx
    assert pred[0, 0] + 0.5 * pred[0, 2] == pytest.approx(u, abs=1.0)


def test_box_over_depth_hole_widens_patch_or_drops_cleanly():
    T_k, T_p = np.eye(4), translation((0.1, 0.0, 0.2))
    depth_k = card_scene(INTR, T_k)
    box = card_box(INTR, T_k)
    cu, cv = int(round(box[0] + box[2] / 2)), int(round(box[1] + box[3] / 2))
    small = depth_k.copy()
    small[cv - 6 : cv + 7, cu - 6 : cu + 7] = 0.0  # hole larger than the 7x7 patch, smaller than the card
    pred, keep = predict_boxes(box[None], small, T_k, T_p, INTR, patch_radius=3, max_patch_radius=16)
    assert keep[0]
    np.testing.assert_allclose(pred[0], card_box(INTR, T_p), atol=1.0)
    # no depth at all near the box: dropped, no exception, nothing non-finite leaks out
    none = depth_k.copy()
    none[cv - 40 : cv + 41, cu - 40 : cu + 41] = 0.0
    pred, keep = predict_boxes(box[None], none, T_k, T_p, INTR, patch_radius=3, max_patch_radius=16)
    assert not keep[0] and np.isfinite(pred).all()
    # but a stored 3D centre rescues it
    a = anchor_boxes(box[None], none, T_k, INTR, 3, 16, fallback_centers_w=np.array([[0.0, 0.0, 1.5]]))
    assert a.valid[0] and a.z[0] == pytest.approx(1.5)


def test_boxes_leaving_the_image_or_behind_the_camera():
    T_k = np.eye(4)
    depth_k = card_scene(INTR, T_k)
    box = card_box(INTR, T_k)[None]
    # half out of the image: kept and clipped
    pred, keep = predict_boxes(box, depth_k, T_k, translation((0.9, 0, 0)), INTR, min_visible_fraction=0.25)
    assert keep[0] and pred[0, 0] == 0.0 and 0 < pred[0, 2] < box[0, 2]
    # fully out of the image: dropped
    _, keep = predict_boxes(box, depth_k, T_k, translation((3.0, 0, 0)), INTR)
    assert not keep[0]
    # camera turned around: behind, dropped
    _, keep = predict_boxes(box, depth_k, T_k, yaw(180.0), INTR)
    assert not keep[0]


def test_clip_boxes_visible_fraction():
    clipped, frac = clip_boxes(np.array([[-10.0, 0, 20, 10], [700, 0, 10, 10], [np.nan, 0, 1, 1]]), INTR)
    np.testing.assert_allclose(clipped[0], [0, 0, 10, 10])
    assert frac.tolist() == [0.5, 0.0, 0.0]


def test_project_3d_box_matches_corner_projection_with_negative_fy():
    intr = Intrinsics(640, 480, 500.0, -500.0, 320.0, 240.0)
    xywh, z, ok = project_3d_boxes(np.array([[0.0, 0.0, 2.0]]), np.array([[0.4, 0.2, 0.0]]), np.eye(4), intr, 0.1)
    assert ok[0] and z[0] == pytest.approx(2.0)
    np.testing.assert_allclose(xywh[0], [320 - 50, 240 - 25, 100, 50])
    _, _, ok = project_3d_boxes(np.array([[0.0, 0.0, 0.1]]), np.array([[0.4, 0.2, 0.4]]), np.eye(4), intr, 0.1)
    assert not ok[0]  # straddles the camera plane
