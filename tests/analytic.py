"""Exact RGB-D frames of a textured plane z_w = PLANE_Z seen by a moving camera (no renderer needed)."""

from __future__ import annotations

import numpy as np

from surfels.camera import Intrinsics, RGBDFrame, pixel_grid
from surfels.trajectory import quaternion_to_matrix

PLANE_Z = 2.0


def plane_frames(n: int = 8, intr: Intrinsics | None = None) -> tuple[list[RGBDFrame], Intrinsics]:
    intr = intr or Intrinsics(160, 120, 130.0, 130.0, 79.5, 59.5)
    u, v = pixel_grid(intr)
    rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], -1).astype(np.float64)
    frames = []
    for i in range(n):
        T = np.eye(4)
        T[:3, :3] = quaternion_to_matrix([0.01 * i, -0.02 * i, 0.005 * i, 1.0])
        T[:3, 3] = [0.03 * i, -0.01 * i, 0.02 * i]
        d_w = rays @ T[:3, :3].T
        s = (PLANE_Z - T[2, 3]) / d_w[..., 2]
        depth = s.astype(np.float32)  # ray z component in camera frame is 1
        hit = T[:3, 3] + s[..., None] * d_w
        pattern = (np.sin(hit[..., 0] * 23) + np.cos(hit[..., 1] * 31) + 2) / 4
        color = np.stack([pattern, 1 - pattern, (pattern * 3) % 1], -1)
        color = (color * 255).astype(np.uint8)
        depth[:2, :3] = 0  # a hole, as real sensors have
        frames.append(RGBDFrame(color=color, depth=depth, timestamp=100.0 + i / 30.0, index=i, gt_pose=T))
    return frames, intr
