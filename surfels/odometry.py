"""Plain frame-to-frame RGB-D odometry: the baseline that the frame-to-model tracker must beat.

Each frame is aligned to the previous one and the relative motions are chained, so errors
accumulate (drift). Three methods:

- "tracker": :class:`surfels.tracking.FrameToModelTracker` against the previous frame
  back-projected into a :class:`surfels.records.MapRender` (:func:`render_from_frame`).
- "open3d_point_to_plane" / "open3d_hybrid": ``open3d.t.pipelines.odometry.rgbd_odometry_multi_scale``
  (depth-only point-to-plane, or depth + intensity). Colour is handed to open3d as float32 RGB
  in [0, 1] (its intensity Huber delta of 0.1 assumes that range; uint8 0..255 input makes the
  photometric term dominate by a factor of ~255 and degrades it), depth as float32 metres.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Iterable

import cv2
import numpy as np
import torch

from surfels.camera import Intrinsics, RGBDFrame
from surfels.pyramid import backproject_torch, normals_from_vertices, to_tensor
from surfels.records import MapRender
from surfels.tracking import FrameToModelTracker, TrackingConfig, predict_initial_pose

METHODS = ("tracker", "open3d_point_to_plane", "open3d_hybrid")


def render_from_frame(
    depth: np.ndarray,
    color: np.ndarray,
    intrinsics: Intrinsics,
    T_wc: np.ndarray,
    depth_min_m: float = 0.1,
    depth_max_m: float = 4.0,
    device: str | torch.device = "cpu",
    normal_smoothing_m: float = 0.03,
) -> MapRender:
    """A :class:`MapRender` made from one RGB-D frame (no surfel map): every pixel with depth in
    [depth_min_m, depth_max_m] and a valid normal becomes a "surfel" with index = its pixel number.

    depth: HxW float32 metres; color: HxWx3 uint8 RGB; T_wc: 4x4 camera-to-world pose. Vertex and
    normal maps are in the world frame, colour float32 in [0, 1], as a map render would give.
    """
    d = to_tensor(depth, device).to(torch.float32)
    d = torch.where(torch.isfinite(d) & (d >= depth_min_m) & (d <= depth_max_m), d, torch.zeros_like(d))
    vert_c = backproject_torch(d, intrinsics)
    if normal_smoothing_m > 0:
        d_np = d.cpu().numpy()
        smooth = cv2.bilateralFilter(d_np, 5, normal_smoothing_m, 2.0)
        smooth = torch.from_numpy(np.where(d_np > 0, smooth, 0.0).astype(np.float32)).to(d.device)
        nrm_c, nvalid = normals_from_vertices(backproject_torch(smooth, intrinsics), d > 0)
    else:
        nrm_c, nvalid = normals_from_vertices(vert_c, d > 0)
    valid = (d > 0) & nvalid
    T = torch.as_tensor(np.asarray(T_wc, dtype=np.float64), dtype=torch.float32, device=d.device)
    R, t = T[:3, :3], T[:3, 3]
    zero3 = torch.zeros_like(vert_c)
    vert_w = torch.where(valid[..., None], vert_c @ R.T + t, zero3)
    nrm_w = torch.where(valid[..., None], nrm_c @ R.T, zero3)
    h, w = d.shape
    index = torch.arange(h * w, device=d.device, dtype=torch.int64).reshape(h, w)
    index = torch.where(valid, index, torch.full_like(index, -1))
    col = to_tensor(color, device).to(torch.float32) / 255.0
    return MapRender(
        index=index,
        depth=torch.where(valid, d, torch.zeros_like(d)),
        color=col,
        vertex=vert_w,
        normal=nrm_w,
        T_wc=np.asarray(T_wc, dtype=np.float64).copy(),
        intrinsics=intrinsics,
    )


@dataclass
class OdometryResult:
    """Chained frame-to-frame trajectory.

    timestamps: (N,) seconds; poses: (N, 4, 4) T_wc with the first frame at ``T_first``;
    failures: frame indices where the alignment was flagged (the predicted pose was kept);
    ms_per_frame: mean alignment time per frame (excluding the first) in milliseconds.
    """

    timestamps: np.ndarray
    poses: np.ndarray
    failures: list[int] = field(default_factory=list)
    ms_per_frame: float = 0.0


def _o3d_rgbd(frame: RGBDFrame):
    import open3d as o3d

    color = o3d.t.geometry.Image(np.ascontiguousarray(frame.color, dtype=np.float32) / 255.0)
    depth = o3d.t.geometry.Image(np.ascontiguousarray(frame.depth, dtype=np.float32))
    return o3d.t.geometry.RGBDImage(color, depth)


def frame_to_frame_odometry(
    frames: Iterable[RGBDFrame],
    intrinsics: Intrinsics,
    method: str = "tracker",
    tracking_config: TrackingConfig | None = None,
    init: str = "constant_velocity",
    T_first: np.ndarray | None = None,
    depth_max_m: float = 3.0,
) -> OdometryResult:
    """Run chained frame-to-frame odometry over ``frames`` with ``method`` (one of METHODS).

    init: "constant_velocity" or "identity" initial guess of each relative motion.
    depth_max_m: depth truncation for the open3d methods (open3d's default is 3 m).
    """
    if method not in METHODS:
        raise ValueError(f"frame_to_frame_odometry: method must be one of {METHODS}, got {method!r}")
    T_first = np.eye(4) if T_first is None else np.asarray(T_first, dtype=np.float64)
    stamps: list[float] = []
    poses: list[np.ndarray] = []
    failures: list[int] = []
    elapsed = 0.0
    prev = None
    prev_o3d = None
    tracker = None
    if method == "tracker":
        tracker = FrameToModelTracker(intrinsics, tracking_config or TrackingConfig(init=init))
    else:
        import open3d as o3d

        odo = o3d.t.pipelines.odometry
        K = o3d.core.Tensor(intrinsics.K, dtype=o3d.core.Dtype.Float64)
        o3d_method = odo.Method.PointToPlane if method == "open3d_point_to_plane" else odo.Method.Hybrid
        criteria = [odo.OdometryConvergenceCriteria(n) for n in (10, 5, 3)]

    for frame in frames:
        if prev is None:
            pose = T_first.copy()
        else:
            T_pred = predict_initial_pose(poses[-2:], init)
            t0 = time.perf_counter()
            if tracker is not None:
                model = render_from_frame(
                    prev.depth, prev.color, intrinsics, poses[-1], tracker.config.depth_min_m, tracker.config.depth_max_m
                )
                res = tracker.track(frame.depth, frame.color, model, T_pred)
                pose = res.T_wc
                if not res.ok:
                    failures.append(frame.index)
            else:
                cur_o3d = _o3d_rgbd(frame)
                # open3d's transform maps source (current) points into the target (previous) camera.
                init_rel = np.linalg.inv(poses[-1]) @ T_pred
                res = odo.rgbd_odometry_multi_scale(
                    cur_o3d,
                    prev_o3d,
                    K,
                    o3d.core.Tensor(init_rel),
                    1.0,
                    depth_max_m,
                    criteria,
                    o3d_method,
                )
                T_rel = res.transformation.numpy()
                if not np.all(np.isfinite(T_rel)) or res.fitness == 0:
                    failures.append(frame.index)
                    T_rel = init_rel
                pose = poses[-1] @ T_rel
                prev_o3d = cur_o3d
            elapsed += time.perf_counter() - t0
        if prev is None and tracker is None:
            prev_o3d = _o3d_rgbd(frame)
        stamps.append(frame.timestamp)
        poses.append(pose)
        prev = frame
    n = max(len(poses) - 1, 1)
    return OdometryResult(np.array(stamps), np.array(poses).reshape(-1, 4, 4), failures, elapsed / n * 1e3)
