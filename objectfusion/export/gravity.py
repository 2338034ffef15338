"""Which way is up in a run's map, and the export frame built on it.

A run's map frame is its first camera's frame (OpenCV axes: y down, z forward) unless the run
started at a ground-truth pose, so neither its y nor its z axis is vertical in general. The up
direction comes from, in order of trust (``estimate_up`` with ``method="auto"``):

1. ``ground_truth``: the dataset's ground-truth world, when the run's dataset has one whose up
   axis is known (``KNOWN_WORLD_UP``: TUM motion capture and the synthetic generator are +Z up),
   carried into the map frame by the rotation that aligns the run's trajectory to the ground truth.
2. ``plane``: the normal of the dominant large horizontal plane of the map (floor or table top):
   planes are peeled off the voxel-thinned points with RANSAC (open3d ``segment_plane``), largest
   first; among those within ``max_tilt_deg`` of the first camera's up axis (-y) the largest wins,
   and its normal is refit by least squares on its inliers and turned to point to the camera side.
3. ``camera``: the first camera's -y axis (a camera held level), when no plane qualifies.

The export frame (``export_frame``) puts that up on +Y (glTF) or +Z (the OBJ/PLY/USD default) and
the first camera's viewing direction, levelled, on -Z (Y up: what a glTF viewer's default camera
looks along) or +Y (Z up). Its origin is the map's (the first camera's position). Metres throughout.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Optional

import numpy as np
import open3d as o3d

from objectfusion.export.config import GravityConfig
from objectfusion.export.paths import ExportError

log = logging.getLogger(__name__)

UpMethod = Literal["auto", "ground_truth", "plane", "camera", "none"]
UP_METHODS = ("auto", "ground_truth", "plane", "camera", "none")
# Up axis of the ground-truth world of dataset layouts where it is known (unit vector, GT world).
# TUM RGB-D ground truth is motion capture with z up; `objectfusion synth` folders (TUM layout)
# and synthetic:NAME share the generator's z-up world (objectfusion/synthetic/config.py).
KNOWN_WORLD_UP = {"tum": np.array([0.0, 0.0, 1.0]), "synthetic": np.array([0.0, 0.0, 1.0])}


@dataclass
class UpEstimate:
    """Up direction ``up`` (3,) unit vector in the map frame and where it came from (``source``:
    ground_truth | plane | camera | none). For ``plane``: the plane's offset ``plane_d`` (n . x + d = 0,
    metres), its inlier count and the fraction of the thinned points it holds."""

    up: np.ndarray
    source: str
    plane_d: Optional[float] = None
    plane_inliers: int = 0
    plane_fraction: float = 0.0

    def to_dict(self) -> dict:
        d = {"up_in_map": [float(v) for v in self.up], "source": self.source}
        if self.plane_d is not None:
            d.update(plane_d_m=float(self.plane_d), plane_inliers=int(self.plane_inliers),
                     plane_fraction=round(float(self.plane_fraction), 4))
        return d


def _unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v)
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError(f"cannot normalise the zero vector {v!r}")
    return v / n


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two directions, degrees."""
    return float(np.degrees(np.arccos(np.clip(np.dot(_unit(a), _unit(b)), -1.0, 1.0))))


def camera_up(T_wc: np.ndarray) -> np.ndarray:
    """The up direction a level camera implies: its -y axis (OpenCV y points down), world frame."""
    return _unit(-np.asarray(T_wc, dtype=np.float64)[:3, 1])


def large_planes(points: np.ndarray, config: GravityConfig) -> list[tuple[np.ndarray, float, np.ndarray]]:
    """Planes peeled off ``points`` (N, 3) metres, largest first: [(unit normal, d, inlier points)].

    Stops when the next plane holds fewer than ``min_plane_fraction`` of the thinned points.
    """
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    if config.voxel_m > 0:
        pcd = pcd.voxel_down_sample(config.voxel_m)
    n_total = len(pcd.points)
    planes = []
    if n_total < 3:
        return planes
    o3d.utility.random.seed(int(config.seed))
    rest = pcd
    for _ in range(int(config.max_planes)):
        if len(rest.points) < max(3, config.min_plane_fraction * n_total):
            break
        model, inliers = rest.segment_plane(config.distance_threshold_m, 3, int(config.ransac_iterations))
        if len(inliers) < config.min_plane_fraction * n_total:
            break
        pts = np.asarray(rest.points)[inliers]
        normal, d = refit_plane(pts)
        planes.append((normal, d, pts))
        rest = rest.select_by_index(inliers, invert=True)
    return planes


def refit_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane of (N, 3) points: (unit normal, d) with n . x + d = 0."""
    c = points.mean(0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    n = vt[2]
    return n, float(-n @ c)


def plane_up(points: np.ndarray, reference_up: np.ndarray, config: GravityConfig | None = None,
             n_points_total: Optional[int] = None) -> Optional[UpEstimate]:
    """Up from the dominant large plane within ``max_tilt_deg`` of ``reference_up`` (None if none)."""
    config = config or GravityConfig()
    ref = _unit(reference_up)
    planes = large_planes(points, config)
    if not planes:
        return None
    total = sum(len(p) for _, _, p in planes)
    best = None
    for normal, d, pts in planes:
        if normal @ ref < 0:
            normal, d = -normal, -d
        if angle_deg(normal, ref) <= config.max_tilt_deg and (best is None or len(pts) > len(best[2])):
            best = (normal, d, pts)
    if best is None:
        log.info("no large plane within %.0f deg of the camera's up axis (of %d planes)", config.max_tilt_deg,
                 len(planes))
        return None
    normal, d, pts = best
    thinned = n_points_total or total
    return UpEstimate(normal, "plane", d, len(pts), len(pts) / max(1, thinned))


def align_rotation(est_poses: np.ndarray, gt_poses: np.ndarray) -> np.ndarray:
    """Rotation R (3, 3) from the estimate's world to the ground truth's that best maps the
    camera orientations (chordal mean of R_gt_i R_est_i^T, Kabsch on matched pose pairs).

    Orientations rather than positions: they pin the rotation down even when the camera moved
    little or along a line, as in short hand-held sequences.
    """
    M = np.einsum("nij,nkj->ik", gt_poses[:, :3, :3], est_poses[:, :3, :3])
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def ground_truth_up_from_poses(est_stamps: np.ndarray, est_poses: np.ndarray, gt_stamps: np.ndarray,
                               gt_poses: np.ndarray, world_up: np.ndarray, max_dt: float = 0.02) -> Optional[np.ndarray]:
    """The ground-truth world's up axis in the map frame, from time-associated pose pairs (None
    when fewer than 3 pairs match within ``max_dt`` seconds)."""
    from surfels.evaluation import associate

    ie, ig = associate(np.asarray(est_stamps), np.asarray(gt_stamps), max_dt)
    if len(ie) < 3:
        return None
    R = align_rotation(np.asarray(est_poses)[ie], np.asarray(gt_poses)[ig])
    return _unit(R.T @ _unit(world_up))


def _resolve_dataset(spec: str, run_dir: Path) -> Optional[str]:
    if spec.startswith("synthetic:"):
        return spec
    for p in (Path(spec), run_dir / spec):
        if p.is_dir():
            return str(p)
    return None


def ground_truth_up(run) -> Optional[np.ndarray]:
    """Up of the run's dataset's ground-truth world in the map frame, or None when the run's
    summary.json names no readable dataset of a layout in ``KNOWN_WORLD_UP`` with ground truth.

    ``run`` is an ``objectfusion.run_folder.RunFolder``.
    """
    summary = run.summary()
    spec, layout = summary.get("dataset"), summary.get("layout")
    if not spec or layout not in KNOWN_WORLD_UP:
        return None
    where = _resolve_dataset(str(spec), run.path)
    if where is None:
        log.info("ground-truth up: dataset %s of the run is not here; estimating up from the map", spec)
        return None
    from objectfusion.datasets import DatasetError, open_dataset
    from objectfusion.run_folder.read import RunFolderError

    try:
        ds = open_dataset(where)
        if not ds.has_ground_truth:
            return None
        gt_stamps, gt_poses = ds.ground_truth()
        stamps, poses = run.trajectory()
    except (DatasetError, RunFolderError, OSError, ValueError) as exc:  # unreadable GT: fall back to the map
        log.info("ground-truth up unavailable (%s); estimating up from the map", exc)
        return None
    return ground_truth_up_from_poses(stamps, poses, gt_stamps, gt_poses, KNOWN_WORLD_UP[layout])


def estimate_up(points: np.ndarray, first_pose: Optional[np.ndarray], method: UpMethod = "auto",
                config: GravityConfig | None = None, gt_up: Optional[np.ndarray] = None) -> UpEstimate:
    """The map's up direction by ``method`` (see the module docstring). ``points`` (N, 3) map
    frame, metres; ``first_pose`` T_wc of the first camera (None: the map frame's -y is taken);
    ``gt_up`` the ground-truth up in the map frame when known."""
    if method not in UP_METHODS:
        raise ExportError(f"up method must be one of {', '.join(UP_METHODS)}, got {method!r}")
    ref = camera_up(first_pose) if first_pose is not None else np.array([0.0, -1.0, 0.0])
    if method == "none":
        return UpEstimate(np.array([0.0, -1.0, 0.0]), "none")
    if method in ("auto", "ground_truth") and gt_up is not None:
        return UpEstimate(_unit(gt_up), "ground_truth")
    if method == "ground_truth":
        raise ExportError("up from the ground truth: the run's dataset has no ground truth with a known up axis here")
    if method in ("auto", "plane"):
        est = plane_up(points, ref, config)
        if est is not None:
            return est
        if method == "plane":
            raise ExportError("up from a plane: the map has no large plane near the camera's up axis")
    return UpEstimate(ref, "camera")


def export_frame(up: np.ndarray, forward: np.ndarray, up_axis: Literal["y", "z"]) -> np.ndarray:
    """4x4 rigid transform map -> export: ``up`` onto +Y or +Z, the levelled ``forward`` (the
    first camera's viewing direction) onto -Z (Y up) or +Y (Z up); origin kept."""
    u = _unit(up)
    f = np.asarray(forward, dtype=np.float64) - (np.asarray(forward, dtype=np.float64) @ u) * u
    if np.linalg.norm(f) < 1e-6:  # looking straight down: any level direction will do
        f = np.cross(u, [1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.cross(u, [0.0, 1.0, 0.0])
    f = _unit(f)
    r = np.cross(f, u)
    if up_axis == "y":
        R = np.stack([r, u, -f])
    elif up_axis == "z":
        R = np.stack([r, f, u])
    else:
        raise ValueError(f"up axis must be 'y' or 'z', got {up_axis!r}")
    T = np.eye(4)
    T[:3, :3] = R
    return T
