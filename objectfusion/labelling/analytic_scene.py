"""Analytic views of axis-aligned boxes standing on a floor (with an optional back wall), ray-cast
exactly: a ground-truth stand-in for a map render, used by the labelling tests and benchmark.

World frame: z up, floor at ``floor_z``; the wall (if any) is the plane y = ``wall_y``. Each hit
pixel becomes one "surfel" whose id is its position in row-major order among the hit pixels.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from surfels.camera import Intrinsics, pixel_grid


@dataclass
class AnalyticBox:
    """An axis-aligned box: corners ``lo`` / ``hi`` (3,) world metres, COCO class id, target id."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    class_id: int
    target_id: int


@dataclass
class AnalyticView:
    """One ray-cast view. index: HxW int64 surfel id (-1 none); vertex: HxWx3 float32 world
    metres; points: (N,3) float32 world position of surfel i; class_mask: HxW uint8 class_id + 1
    (0 floor / wall / nothing); instance_mask: HxW int32 target id (0 none); boxes: per visible
    object (x0, y0, x1, y1, class_id, target_id) tight pixel boxes (x1, y1 exclusive)."""

    index: np.ndarray
    vertex: np.ndarray
    points: np.ndarray
    class_mask: np.ndarray
    instance_mask: np.ndarray
    boxes: list = field(default_factory=list)


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """4x4 camera-to-world pose (OpenCV axes: z forward, y down) at ``eye`` looking at ``target``."""
    eye, target, up = (np.asarray(a, dtype=np.float64) for a in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def raycast_view(intrinsics: Intrinsics, T_wc: np.ndarray, boxes: list[AnalyticBox], floor_z: float = 0.0,
                 wall_y: float | None = None, max_range: float = 20.0) -> AnalyticView:
    """Ray-cast the scene from camera pose ``T_wc``; nearest hit wins (vectorised over pixels)."""
    u, v = pixel_grid(intrinsics)
    d_c = np.stack([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy, np.ones_like(u)], -1)
    d = d_c.reshape(-1, 3).astype(np.float64) @ T_wc[:3, :3].T
    o = T_wc[:3, 3]
    n_pix = len(d)
    best_t = np.full(n_pix, np.inf)
    best_obj = np.full(n_pix, -1)  # -1 floor / wall, >= 0 box index
    with np.errstate(divide="ignore", invalid="ignore"):
        t_floor = (floor_z - o[2]) / d[:, 2]
        hit = (t_floor > 0) & (t_floor < max_range)
        best_t = np.where(hit, t_floor, best_t)
        if wall_y is not None:
            t_wall = (wall_y - o[1]) / d[:, 1]
            hit = (t_wall > 0) & (t_wall < best_t)
            best_t = np.where(hit, t_wall, best_t)
        for b, box in enumerate(boxes):  # loop over the few boxes, vectorised over pixels
            t1 = (np.asarray(box.lo) - o) / d
            t2 = (np.asarray(box.hi) - o) / d
            t_near = np.nanmax(np.minimum(t1, t2), axis=1)
            t_far = np.nanmin(np.maximum(t1, t2), axis=1)
            hit = (t_near <= t_far) & (t_near > 0) & (t_near < best_t)
            best_t = np.where(hit, t_near, best_t)
            best_obj = np.where(hit, b, best_obj)
    valid = np.isfinite(best_t)
    h, w = intrinsics.height, intrinsics.width
    pts = (o + best_t[:, None] * d).astype(np.float32)
    index = np.full(n_pix, -1, dtype=np.int64)
    index[valid] = np.arange(int(valid.sum()))
    vertex = np.where(valid[:, None], pts, 0).reshape(h, w, 3).astype(np.float32)
    class_lut = np.array([bx.class_id + 1 for bx in boxes] + [0], dtype=np.uint8)
    tid_lut = np.array([bx.target_id for bx in boxes] + [0], dtype=np.int32)
    obj = np.where(valid, best_obj, -1).reshape(h, w)
    class_mask, instance_mask = class_lut[obj], tid_lut[obj]
    boxes_2d = []
    for b, box in enumerate(boxes):
        rows, cols = np.nonzero(obj == b)
        if len(rows):
            boxes_2d.append((float(cols.min()), float(rows.min()), float(cols.max() + 1), float(rows.max() + 1),
                             box.class_id, box.target_id))
    return AnalyticView(index=index.reshape(h, w), vertex=vertex, points=pts[valid], class_mask=class_mask,
                        instance_mask=instance_mask, boxes=boxes_2d)
