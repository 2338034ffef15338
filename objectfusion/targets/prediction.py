"""SLAM prediction of boxes from one frame into another (paper §3.4, eq. 10-15), vectorised over boxes.

A box of frame k is anchored in 3D by back-projecting its centre (u_k, v_k) with the MEAN of the
valid depths in a small square patch around it (eq. 10-12; the paper uses the patch mean because
depth images have holes). The 3D point goes from camera k to camera p with the two poses and is
projected into frame p (eq. 13-15). The box keeps its size in metres, so its width and height in
pixels scale by z_k / z_p.

Poses are camera-to-world ``T_wc`` (project convention), so eq. 13,
``p_p = inv(transf_p / transf_0) (transf_k / transf_0) p_k``, is ``inv(T_wc_p) @ T_wc_k @ p_k``:
the initial pose transf_0 cancels. Intrinsics may have negative focal lengths (ICL-NUIM fy < 0);
nothing takes an absolute value, and box extents in pixels come from min/max of projected points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from surfels.camera import Intrinsics


def patch_mean_depth(depth: np.ndarray, u: np.ndarray, v: np.ndarray, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean of the valid (> 0) depths in the (2r+1)^2 patch around each pixel (u, v).

    depth: HxW float metres, 0 = no measurement. u, v: (N,) pixel coordinates (column, row),
    rounded to the nearest pixel; the patch is cut at the image border.
    Returns (mean depth (N,) metres with nan where the patch has no valid depth, valid count (N,)).
    """
    u = np.asarray(u, dtype=np.float64).reshape(-1)
    v = np.asarray(v, dtype=np.float64).reshape(-1)
    n = len(u)
    if n == 0:
        return np.zeros(0), np.zeros(0, dtype=np.int64)
    h, w = depth.shape
    finite = np.isfinite(u) & np.isfinite(v)
    ui = np.rint(np.where(finite, u, -1e9)).astype(np.int64)
    vi = np.rint(np.where(finite, v, -1e9)).astype(np.int64)
    offs = np.arange(-radius, radius + 1)
    cols = ui[:, None] + offs  # (N, P)
    rows = vi[:, None] + offs
    inside = ((rows >= 0) & (rows < h))[:, :, None] & ((cols >= 0) & (cols < w))[:, None, :]
    vals = depth[np.clip(rows, 0, h - 1)[:, :, None], np.clip(cols, 0, w - 1)[:, None, :]]  # (N, P, P)
    ok = inside & (vals > 0) & np.isfinite(vals)
    count = ok.reshape(n, -1).sum(axis=1)
    total = np.where(ok, vals, 0.0).reshape(n, -1).sum(axis=1, dtype=np.float64)
    mean = np.full(n, np.nan)
    has = count > 0
    mean[has] = total[has] / count[has]
    return mean, count


def centre_depth(depth: np.ndarray, u: np.ndarray, v: np.ndarray, radius: int, max_radius: int) -> np.ndarray:
    """Patch-mean depth at each (u, v), widening the patch (radius doubling up to ``max_radius``)
    for the points whose patch holds no valid depth. Returns (N,) metres, nan where none was found."""
    z, _ = patch_mean_depth(depth, u, v, radius)
    r = radius
    while r < max_radius and np.isnan(z).any():
        r = min(max(2 * r, 1), max_radius)
        todo = np.isnan(z)
        z_wide, _ = patch_mean_depth(depth, np.asarray(u)[todo], np.asarray(v)[todo], r)
        z[todo] = z_wide
    return z


def backproject_pixels(u: np.ndarray, v: np.ndarray, z: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Eq. 10-12: (N,) pixels with depth z (metres) -> (N, 3) points in the camera frame (metres)."""
    x = (np.asarray(u, dtype=np.float64) - intrinsics.cx) * z / intrinsics.fx
    y = (np.asarray(v, dtype=np.float64) - intrinsics.cy) * z / intrinsics.fy
    return np.stack([x, y, np.asarray(z, dtype=np.float64)], axis=-1)


def project_camera_points(points_c: np.ndarray, intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. 14-15: (..., 3) camera-frame points -> (u, v, z); u = v = nan where z <= 0 (behind)."""
    z = points_c[..., 2]
    safe = np.where(z > 0, z, np.nan)
    u = intrinsics.fx * points_c[..., 0] / safe + intrinsics.cx
    v = intrinsics.fy * points_c[..., 1] / safe + intrinsics.cy
    return u, v, z


def world_to_camera(T_wc: np.ndarray, points_w: np.ndarray) -> np.ndarray:
    """World points (..., 3) into the camera of pose ``T_wc`` (camera-to-world): inv(T_wc) @ p."""
    R = T_wc[:3, :3]
    return (points_w - T_wc[:3, 3]) @ R  # R^T (p - t), row-vector form


def camera_to_world(T_wc: np.ndarray, points_c: np.ndarray) -> np.ndarray:
    return points_c @ T_wc[:3, :3].T + T_wc[:3, 3]


@dataclass
class BoxAnchors:
    """Boxes of one frame anchored in 3D, ready to be projected into any other frame.

    centers_w: (N, 3) world-frame box centres (metres); nan rows where no depth was found.
    z: (N,) depth of the centre along the anchoring camera's optical axis (metres; nan = none).
    size_px: (N, 2) box width, height (pixels) in the anchoring frame.
    valid: (N,) bool, the box has a 3D anchor.
    """

    centers_w: np.ndarray
    z: np.ndarray
    size_px: np.ndarray
    valid: np.ndarray

    def __len__(self) -> int:
        return len(self.z)


def anchor_boxes(
    xywh: np.ndarray,
    depth: np.ndarray,
    T_wc: np.ndarray,
    intrinsics: Intrinsics,
    patch_radius: int,
    max_patch_radius: int,
    fallback_centers_w: np.ndarray | None = None,
) -> BoxAnchors:
    """Back-project box centres (eq. 10-12) with the patch-mean depth and move them to the world.

    xywh: (N, 4) boxes in pixels of the frame whose ``depth`` (HxW metres) and pose ``T_wc`` are
    given. A box whose patch has no valid depth even after widening uses the matching row of
    ``fallback_centers_w`` ((N, 3) world points, nan rows = none), e.g. the target's stored 3D
    centre, when that point lies in front of the camera; otherwise it is left unanchored.
    """
    xywh = np.asarray(xywh, dtype=np.float64).reshape(-1, 4)
    u = xywh[:, 0] + 0.5 * xywh[:, 2]
    v = xywh[:, 1] + 0.5 * xywh[:, 3]
    z = centre_depth(depth, u, v, patch_radius, max_patch_radius)
    centers_w = camera_to_world(T_wc, backproject_pixels(u, v, np.nan_to_num(z), intrinsics))
    centers_w[np.isnan(z)] = np.nan
    if fallback_centers_w is not None and np.isnan(z).any():
        fb = np.asarray(fallback_centers_w, dtype=np.float64).reshape(-1, 3)
        fb_c = world_to_camera(T_wc, fb)
        use = np.isnan(z) & np.isfinite(fb).all(axis=1) & (fb_c[:, 2] > 0)
        centers_w[use] = fb[use]
        z = np.where(use, fb_c[:, 2], z)
    valid = np.isfinite(z) & (z > 0)
    return BoxAnchors(centers_w=centers_w, z=z, size_px=xywh[:, 2:].copy(), valid=valid)


def project_anchors(anchors: BoxAnchors, T_wc_p: np.ndarray, intrinsics: Intrinsics, min_depth: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. 13-15: project anchored boxes into frame p (pose ``T_wc_p``).

    The predicted box is centred on the projected 3D centre with width/height scaled by
    z_k / z_p (the object keeps its metric size). Returns (xywh (N, 4) pixels, unclipped; z_p (N,)
    metres; ok (N,) bool: anchored and at least ``min_depth`` metres in front of camera p).
    """
    n = len(anchors)
    if n == 0:
        return np.zeros((0, 4)), np.zeros(0), np.zeros(0, dtype=bool)
    p_c = world_to_camera(T_wc_p, np.nan_to_num(anchors.centers_w))
    u, v, z_p = project_camera_points(p_c, intrinsics)
    ok = anchors.valid & (z_p >= min_depth) & np.isfinite(u) & np.isfinite(v)
    scale = np.where(ok, anchors.z / np.where(ok, z_p, 1.0), 1.0)
    wh = anchors.size_px * scale[:, None]
    xywh = np.stack([u - 0.5 * wh[:, 0], v - 0.5 * wh[:, 1], wh[:, 0], wh[:, 1]], axis=1)
    xywh[~ok] = np.nan
    return xywh, z_p, ok


def project_3d_boxes(centers_w: np.ndarray, extents: np.ndarray, T_wc: np.ndarray, intrinsics: Intrinsics, min_depth: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """2D boxes of world-axis-aligned 3D boxes (centre (N, 3), full extent (N, 3), metres): the
    bounding rectangle of the 8 projected corners. A box with any corner closer than ``min_depth``
    (straddling the camera plane) is not ok. Returns (xywh (N, 4), z of the centre (N,), ok (N,))."""
    centers_w = np.asarray(centers_w, dtype=np.float64).reshape(-1, 3)
    extents = np.asarray(extents, dtype=np.float64).reshape(-1, 3)
    n = len(centers_w)
    if n == 0:
        return np.zeros((0, 4)), np.zeros(0), np.zeros(0, dtype=bool)
    signs = np.array([[sx, sy, sz] for sx in (-0.5, 0.5) for sy in (-0.5, 0.5) for sz in (-0.5, 0.5)])
    corners_w = centers_w[:, None, :] + signs[None, :, :] * extents[:, None, :]
    corners_c = world_to_camera(T_wc, corners_w)
    u, v, z = project_camera_points(corners_c, intrinsics)
    ok = (z >= min_depth).all(axis=1) & np.isfinite(centers_w).all(axis=1) & np.isfinite(extents).all(axis=1)
    # fy < 0 flips v: min / max (not the first / last corner) give the rectangle either way
    uu, vv = np.where(ok[:, None], u, 0.0), np.where(ok[:, None], v, 0.0)
    x0, x1, y0, y1 = uu.min(axis=1), uu.max(axis=1), vv.min(axis=1), vv.max(axis=1)
    xywh = np.stack([x0, y0, x1 - x0, y1 - y0], axis=1)
    xywh[~ok] = np.nan
    z_c = world_to_camera(T_wc, np.nan_to_num(centers_w))[:, 2]
    return xywh, z_c, ok


def clip_boxes(xywh: np.ndarray, intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Clip boxes to the image [0, width] x [0, height] (pixels).

    Returns (clipped xywh (N, 4), visible fraction (N,) = clipped area / full area, 0 for a box
    entirely outside, with zero area, or with nan coordinates)."""
    xyxy = np.asarray(xywh, dtype=np.float64).reshape(-1, 4).copy()
    xyxy[:, 2:] += xyxy[:, :2]
    area = xywh[:, 2] * xywh[:, 3] if len(xyxy) else np.zeros(0)
    c = np.empty_like(xyxy)
    c[:, 0] = np.clip(xyxy[:, 0], 0.0, intrinsics.width)
    c[:, 2] = np.clip(xyxy[:, 2], 0.0, intrinsics.width)
    c[:, 1] = np.clip(xyxy[:, 1], 0.0, intrinsics.height)
    c[:, 3] = np.clip(xyxy[:, 3], 0.0, intrinsics.height)
    cw, ch = c[:, 2] - c[:, 0], c[:, 3] - c[:, 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(np.isfinite(area) & (area > 0), cw * ch / np.where(area > 0, area, 1.0), 0.0)
    frac = np.nan_to_num(frac, nan=0.0)
    return np.stack([c[:, 0], c[:, 1], cw, ch], axis=1), frac


def depth_check(depth: np.ndarray, xywh: np.ndarray, z_near: np.ndarray, z_far: np.ndarray, radius: int,
                occlusion_margin: float, free_space_margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Compare the measured depth around predicted box centres with where the target should be.

    xywh: (N, 4) predicted boxes (pixels); z_near / z_far: (N,) nearest / farthest depth (metres)
    the target's surface at the box centre may have (equal for a point anchor).
    Returns (occluded, absent), (N,) bool each: ``occluded`` when the measured patch-mean depth is
    more than ``occlusion_margin`` in front of z_near (something hides the target), ``absent`` when
    it is more than ``free_space_margin`` behind z_far (the camera sees through the place the target
    should fill: it moved away, or the prediction is wrong). A margin <= 0 disables its test;
    unknown measured depth gives neither.
    """
    xywh = np.asarray(xywh, dtype=np.float64).reshape(-1, 4)
    n = len(xywh)
    if n == 0:
        return np.zeros(0, dtype=bool), np.zeros(0, dtype=bool)
    z_obs, _ = patch_mean_depth(depth, xywh[:, 0] + 0.5 * xywh[:, 2], xywh[:, 1] + 0.5 * xywh[:, 3], radius)
    known = np.isfinite(z_obs) & np.isfinite(z_near) & np.isfinite(z_far)
    z_obs = np.where(known, z_obs, 0.0)
    occ = known & (occlusion_margin > 0) & (z_obs < np.nan_to_num(z_near) - occlusion_margin)
    absent = known & (free_space_margin > 0) & (z_obs > np.nan_to_num(z_far) + free_space_margin)
    return occ, absent


def predict_boxes(
    xywh_k: np.ndarray,
    depth_k: np.ndarray,
    T_wc_k: np.ndarray,
    T_wc_p: np.ndarray,
    intrinsics: Intrinsics,
    patch_radius: int = 3,
    max_patch_radius: int = 12,
    min_depth: float = 0.05,
    min_visible_fraction: float = 0.25,
) -> tuple[np.ndarray, np.ndarray]:
    """Predict frame k's boxes (N, 4 xywh pixels) in frame p (eq. 10-15), in one call.

    Returns (clipped boxes (N, 4) in frame p, keep (N,) bool). A box is dropped (keep False) when
    its patch has no valid depth, its centre falls behind camera p, or less than
    ``min_visible_fraction`` of the predicted box lies inside image p; kept boxes are clipped.
    """
    anchors = anchor_boxes(xywh_k, depth_k, T_wc_k, intrinsics, patch_radius, max_patch_radius)
    xywh_p, _, ok = project_anchors(anchors, T_wc_p, intrinsics, min_depth)
    clipped, frac = clip_boxes(np.nan_to_num(xywh_p), intrinsics)
    keep = ok & (frac >= min_visible_fraction)
    return clipped, keep
