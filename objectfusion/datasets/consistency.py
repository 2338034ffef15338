"""Checks that a dataset's poses, intrinsics and depth agree with each other."""

from __future__ import annotations

import numpy as np

from surfels.camera import Intrinsics, RGBDFrame, backproject, project, transform_points


def depth_warp_residual(a: RGBDFrame, b: RGBDFrame, intrinsics: Intrinsics) -> tuple[float, int]:
    """Median |z_predicted - z_measured| (metres) of frame a's depth warped into frame b.

    Every valid pixel of a is back-projected, moved into b's camera with the ground-truth poses
    (``inv(T_wb) @ T_wa``), projected with the intrinsics and compared with b's depth at the nearest
    pixel. The median is robust to the few pixels that are occluded in b. Returns (median, count).
    A wrong pose convention, a transposed rotation or a wrong focal length shows up as centimetres.
    """
    if a.gt_pose is None or b.gt_pose is None:
        raise ValueError("depth_warp_residual needs ground-truth poses on both frames")
    pts = backproject(a.depth, intrinsics)[a.depth > 0]
    T_ba = np.linalg.inv(b.gt_pose) @ a.gt_pose
    u, v, z = project(transform_points(T_ba, pts.astype(np.float64)), intrinsics)
    ui, vi = np.round(u), np.round(v)
    inside = (z > 0) & (ui >= 0) & (ui < intrinsics.width) & (vi >= 0) & (vi < intrinsics.height)
    ui, vi, z = ui[inside].astype(int), vi[inside].astype(int), z[inside]
    measured = b.depth[vi, ui]
    ok = measured > 0
    if not np.any(ok):
        return float("nan"), 0
    res = np.abs(z[ok] - measured[ok])
    return float(np.median(res)), int(ok.sum())
