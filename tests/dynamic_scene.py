"""A small ray-cast room (floor and three walls) with an optional box that slides across it.

Exact RGB-D frames (no noise) for the dynamic-scene tests: world z up, the camera at the room's
open side looking along +y. Colours are a smooth procedural pattern of the world hit point, so
the box's texture moves with it (it is evaluated in the box's own frame).
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
import open3d.core as o3c

from surfels.camera import Intrinsics, RGBDFrame

INTR = Intrinsics(160, 120, 130.0, 130.0, 79.5, 59.5)


def _box_mesh(size, center) -> o3d.geometry.TriangleMesh:
    m = o3d.geometry.TriangleMesh.create_box(*size)
    m.translate(np.asarray(center, float) - np.asarray(size, float) / 2)
    return m


def _scene(meshes) -> o3d.t.geometry.RaycastingScene:
    s = o3d.t.geometry.RaycastingScene()
    for m in meshes:
        s.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))
    return s


ROOM = [_box_mesh((6, 6, 0.1), (0, 2, -0.05)), _box_mesh((6, 0.1, 3), (0, 3.2, 1.5)),
        _box_mesh((0.1, 6, 3), (-1.8, 2, 1.5)), _box_mesh((0.1, 6, 3), (1.8, 2, 1.5)),
        _box_mesh((0.5, 0.4, 0.7), (-0.9, 2.4, 0.35))]  # a cabinet, so that x is constrained by more than walls
BOX_SIZE = (0.35, 0.35, 0.5)


def camera_pose(i: int, moving: bool) -> np.ndarray:
    """T_wc looking along +y from (x, 0.2, 1.2), tilted down 20 degrees; x drifts 1 cm/frame when moving."""
    a = np.radians(20.0)
    R = np.array([[1, 0, 0], [0, -np.sin(a), np.cos(a)], [0, -np.cos(a), -np.sin(a)]], float)  # cols: x, y, z of camera
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = (0.01 * i if moving else 0.0, 0.2, 1.2)
    return T


def _pattern(p: np.ndarray) -> np.ndarray:
    s = (np.sin(p[..., 0] * 17) * np.cos(p[..., 1] * 13) + np.sin(p[..., 2] * 19 + p[..., 0] * 7) + 2) / 4
    return (np.stack([s, 1 - s, (2 * s) % 1], -1) * 255).astype(np.uint8)


def room_frames(n: int, box_speed: float | None, camera_moves: bool = False):
    """n frames; box_speed (m/frame) slides a box along x at 1.5 m in front of the camera (None = no box).

    Returns (frames, box positions (n, 3) world, the static scene, the box's scene in its own frame).
    """
    static = _scene(ROOM)
    box = _scene([_box_mesh(BOX_SIZE, (0, 0, BOX_SIZE[2] / 2))])
    u, v = np.meshgrid(np.arange(INTR.width), np.arange(INTR.height))
    d_c = np.stack([(u - INTR.cx) / INTR.fx, (v - INTR.cy) / INTR.fy, np.ones_like(u, float)], -1)
    frames, centers = [], []
    for i in range(n):
        T = camera_pose(i, camera_moves)
        d_w = d_c @ T[:3, :3].T
        rays = np.concatenate([np.broadcast_to(T[:3, 3], d_w.shape), d_w], -1).astype(np.float32)
        t = static.cast_rays(o3c.Tensor(rays))["t_hit"].numpy()
        pts = T[:3, 3] + t[..., None] * d_w
        c = np.array([-0.6 + (box_speed or 0.0) * i, 1.6, 0.0])
        centers.append(c)
        if box_speed is not None:
            local = rays.copy()
            local[..., :3] -= c.astype(np.float32)
            tb = box.cast_rays(o3c.Tensor(local))["t_hit"].numpy()
            near = tb < t
            t = np.where(near, tb, t)
            pts = np.where(near[..., None], T[:3, 3] - c + tb[..., None] * d_w, pts)  # box texture in its own frame
        depth = np.where(np.isfinite(t), t, 0).astype(np.float32)
        frames.append(RGBDFrame(color=_pattern(pts), depth=depth, timestamp=i / 30.0, index=i, gt_pose=T))
    return frames, np.array(centers), static, box
