"""A small top-down image of a run's map for the batch report.

"Up" is taken from the camera: the mean of the cameras' image-down axes (their y axis in the world)
over the trajectory points to the floor for a camera carried upright, whatever the world frame's
own axes are; without a trajectory the map's direction of least spread is used. The image looks
down that axis (the highest surfel per pixel wins), with the mean viewing direction pointing up the
image and the camera path drawn on top.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from objectfusion.run_folder.layout import MAP_FILE, TRAJECTORY_FILE

THUMBNAIL_SIZE = 256
"""Longest side of the image, pixels."""
_BACKGROUND = (245, 245, 245)
_PATH_COLOR = (220, 40, 40)


def _read_map(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(N,3) positions (m, world) and (N,3) RGB in [0, 1] of a map.surfels file (an .npz archive)."""
    with np.load(path, allow_pickle=False) as z:
        return np.asarray(z["position"], dtype=np.float64), np.asarray(z["color"], dtype=np.float64)


def _axes(points: np.ndarray, poses: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit vectors (down, image-up, image-right) in the world frame."""
    if poses is not None and len(poses):
        down = poses[:, :3, 1].mean(axis=0)
        forward = poses[:, :3, 2].mean(axis=0)
    else:
        centred = points - points.mean(axis=0)
        _, _, vt = np.linalg.svd(centred[:: max(1, len(centred) // 20000)], full_matrices=False)
        down, forward = vt[2], vt[0]
    down = down / (np.linalg.norm(down) or 1.0)
    forward = forward - down * (forward @ down)
    if np.linalg.norm(forward) < 1e-6:  # looking straight down: any horizontal direction
        forward = np.cross(down, [1.0, 0.0, 0.0] if abs(down[0]) < 0.9 else [0.0, 1.0, 0.0])
    forward /= np.linalg.norm(forward)
    return down, forward, np.cross(down, forward)


def render_topdown(points: np.ndarray, colors: np.ndarray, poses: np.ndarray | None = None,
                   size: int = THUMBNAIL_SIZE) -> np.ndarray:
    """HxWx3 uint8 RGB top-down image of coloured points (and the camera path of ``poses``)."""
    img = np.empty((size, size, 3), np.uint8)
    img[:] = _BACKGROUND
    if len(points) == 0:
        return img
    down, up_img, right = _axes(points, poses)
    u, v, height = points @ right, points @ up_img, -(points @ down)
    lo_u, hi_u = np.percentile(u, [0.5, 99.5])
    lo_v, hi_v = np.percentile(v, [0.5, 99.5])
    span = max(hi_u - lo_u, hi_v - lo_v, 1e-6)
    scale = (size - 1) / span
    # Centre the occupied square in the image.
    off_u, off_v = (size - 1 - (hi_u - lo_u) * scale) / 2, (size - 1 - (hi_v - lo_v) * scale) / 2

    def pixels(uu, vv):
        return np.round((uu - lo_u) * scale + off_u).astype(int), np.round((hi_v - vv) * scale + off_v).astype(int)

    x, y = pixels(u, v)
    inside = (x >= 0) & (x < size) & (y >= 0) & (y < size)
    x, y, height, rgb = x[inside], y[inside], height[inside], colors[inside]
    pix = y * size + x
    order = np.lexsort((height, pix))  # by pixel, then height: the last of each run is the highest
    pix_sorted = pix[order]
    last = order[np.r_[pix_sorted[1:] != pix_sorted[:-1], True]]
    flat = img.reshape(-1, 3)
    flat[pix[last]] = np.clip(rgb[last] * 255.0 + 0.5, 0, 255).astype(np.uint8)
    if poses is not None and len(poses) > 1:
        c = poses[:, :3, 3]
        px, py = pixels(c @ right, c @ up_img)
        cv2.polylines(img, [np.stack([px, py], axis=1).astype(np.int32)], False, _PATH_COLOR, 1, cv2.LINE_AA)
    return img


def write_topdown(run_dir: Path, out_png: Path, size: int = THUMBNAIL_SIZE) -> Path | None:
    """Render ``run_dir``'s map.surfels (and trajectory.txt) to ``out_png``; None without a map."""
    from surfels.trajectory import read_tum_trajectory

    from objectfusion.run_folder.write import atomic_write_png

    map_path = Path(run_dir) / MAP_FILE
    if not map_path.is_file():
        return None
    points, colors = _read_map(map_path)
    poses = None
    traj = Path(run_dir) / TRAJECTORY_FILE
    if traj.is_file() and traj.stat().st_size > 0:
        poses = read_tum_trajectory(traj)[1]
    atomic_write_png(Path(out_png), render_topdown(points, colors, poses, size))
    return Path(out_png)
