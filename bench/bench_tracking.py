"""Tracking benchmark: chained frame-to-frame odometry on a TUM RGB-D folder, side by side.

Runs, in one process on the same frames: this project's tracker (ICP only, and ICP + RGB: the
colour ablation), at full resolution (L0: 3 levels, 10/5/4 iterations) and stopping at half
resolution (L1: 4 levels, 10/5/4 iterations on levels 1-3, i.e. 320x240 finest), and open3d's multi-scale
RGB-D odometry (point-to-plane; hybrid with float [0, 1] colour; hybrid with raw uint8 colour,
the input format that made hybrid look worse than depth-only). Prints ATE / RPE against the
ground truth, ms per frame and the speed ratio to open3d point-to-plane measured in the same run.

    .venv/bin/python bench/bench_tracking.py [--data DIR] [--frames N] [--threads 2] [--methods a,b]

The model for the tracker is the previous frame back-projected (no surfel map), i.e. this measures
the tracker itself; frame-to-model tracking inside SurfelSLAM is measured by the SLAM benchmark.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from surfels.camera import Intrinsics, RGBDFrame
from surfels.evaluation import evaluate_poses
from surfels.odometry import frame_to_frame_odometry
from surfels.trajectory import read_tum_trajectory
from surfels.tracking import TrackingConfig, predict_initial_pose

DEFAULT_DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "tum_fr1_xyz_250"


def read_tum_folder(folder: Path, max_frames: int | None = None) -> tuple[list[RGBDFrame], Intrinsics, tuple]:
    """Frames, intrinsics and the ground truth (stamps, poses) of a TUM RGB-D folder, read by the
    project's own reader (``objectfusion.datasets``: frames stamped by their depth image)."""
    from objectfusion.datasets import DatasetConfig, open_dataset

    ds = open_dataset(folder, DatasetConfig(max_frames=max_frames))
    frames = [ds[i] for i in range(len(ds))]
    gt = read_tum_trajectory(folder / "groundtruth.txt")
    return frames, ds.intrinsics, gt


def first_gt_pose(frames: list[RGBDFrame], gt: tuple) -> np.ndarray:
    """Ground-truth pose nearest in time to the first frame (start the chain there; ATE aligns anyway)."""
    i = int(np.argmin(np.abs(gt[0] - frames[0].timestamp)))
    return gt[1][i]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--frames", type=int, default=None, help="first N frames (default: all)")
    ap.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    ap.add_argument("--methods", type=str, default=None, help="comma-separated subset of the method names below")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    frames, K, gt = read_tum_folder(args.data, args.frames)
    T0 = first_gt_pose(frames, gt)

    # max_track_width=0: really track down to full resolution (the default moves 640x480 to 320x240).
    full = TrackingConfig(pyramid_levels=3, iterations=(10, 5, 4), finest_level=0, max_track_width=0)
    half = TrackingConfig(pyramid_levels=4, iterations=(10, 10, 5, 4), finest_level=1)
    runs = {
        "o3d_point_to_plane": ("open3d_point_to_plane", None),
        "o3d_hybrid_float01": ("open3d_hybrid", None),
        "o3d_hybrid_uint8": ("open3d_hybrid_uint8", None),
        "tracker_icp_L0": ("tracker", replace(full, use_rgb=False)),
        "tracker_icp_rgb_L0": ("tracker", full),
        "tracker_icp_L1": ("tracker", replace(half, use_rgb=False)),
        "tracker_icp_rgb_L1": ("tracker", half),
        # The ICP : RGB weighting (ElasticFusion's 10:1 is the default above).
        "tracker_icp_rgb_L1_w1": ("tracker", replace(half, icp_weight=1.0)),
        "tracker_icp_rgb_L1_w3": ("tracker", replace(half, icp_weight=3.0)),
        "tracker_icp_rgb_L1_w30": ("tracker", replace(half, icp_weight=30.0)),
        # Frame-to-model: the same tracker inside SurfelSLAM (model = the fused surfel map rendered
        # at the previous pose); ms/frame here is the tracking time only. f2m_icp / f2m_icp_rgb
        # use the tracker's defaults (what SurfelSLAM runs), the others the schedules above.
        "f2m_icp": ("slam", TrackingConfig(use_rgb=False)),
        "f2m_icp_rgb": ("slam", TrackingConfig()),
        "f2m_icp_L1": ("slam", replace(half, use_rgb=False)),
        "f2m_icp_rgb_L1": ("slam", half),
        "f2m_icp_rgb_L1_w1": ("slam", replace(half, icp_weight=1.0)),
        "f2m_icp_L0": ("slam", replace(full, use_rgb=False)),
        "f2m_icp_rgb_L0": ("slam", full),
    }
    if args.methods:
        wanted = args.methods.split(",")
        unknown = [m for m in wanted if m not in runs]
        if unknown:
            raise SystemExit(f"unknown methods {unknown}; choose from {list(runs)}")
        runs = {k: v for k, v in runs.items() if k in wanted}

    print(f"# {args.data.name}: {len(frames)} frames {K.width}x{K.height}; machine: {platform.processor() or platform.machine()} "
          f"2-core CPU shared, torch threads {args.threads}")
    results = {}
    for name, (method, cfg) in runs.items():
        t0 = time.perf_counter()
        if method == "slam":
            res = _frame_to_model(frames, K, T0, cfg)
        elif method == "open3d_hybrid_uint8":
            res = _o3d_uint8_hybrid(frames, K, T0)
        else:
            res = frame_to_frame_odometry(frames, K, method=method, tracking_config=cfg, T_first=T0)
        wall = time.perf_counter() - t0
        ev = evaluate_poses(res.timestamps, res.poses, gt[0], gt[1])
        results[name] = dict(ev, ms_per_frame=res.ms_per_frame, failures=len(res.failures), wall_s=wall)
        print(f"{name:22s} ATE {ev['ate_rmse_m']:.4f} m  RPE {ev['rpe_trans_rmse_m']:.4f} m {ev['rpe_rot_rmse_deg']:.3f} deg  "
              f"{res.ms_per_frame:6.1f} ms/frame  failures {len(res.failures)}", flush=True)

    ref = results.get("o3d_point_to_plane")
    print("\n# summary (speed ratio = open3d point-to-plane ms / method ms, same run)")
    for name, r in results.items():
        ratio = f"{ref['ms_per_frame'] / r['ms_per_frame']:.2f}x" if ref else "n/a"
        ate_ratio = f"{r['ate_rmse_m'] / ref['ate_rmse_m']:.2f}" if ref else "n/a"
        print(f"{name:22s} ATE {r['ate_rmse_m']:.4f} m (x{ate_ratio} of o3d p2p)  {r['ms_per_frame']:6.1f} ms/frame  speed {ratio}")
    for a, b in (("tracker_icp_L0", "tracker_icp_rgb_L0"), ("tracker_icp_L1", "tracker_icp_rgb_L1"), ("f2m_icp", "f2m_icp_rgb"),
                 ("f2m_icp_L1", "f2m_icp_rgb_L1"), ("f2m_icp_L0", "f2m_icp_rgb_L0")):
        if a in results and b in results:
            print(f"# colour ablation {b} / {a}: ATE ratio {results[b]['ate_rmse_m'] / results[a]['ate_rmse_m']:.2f} "
                  f"(< 1 means the RGB term helps)")


def _frame_to_model(frames: list[RGBDFrame], K: Intrinsics, T0: np.ndarray, cfg: TrackingConfig):
    """Run SurfelSLAM (the other half of surfels/) with this tracking config; poses start at T0."""
    from surfels.config import SLAMConfig
    from surfels.odometry import OdometryResult
    from surfels.slam import SurfelSLAM

    slam = SurfelSLAM(SLAMConfig(tracking=cfg), K)
    ms = []
    for f in frames:
        r = slam.step(f)
        if "ms_track" in r.stats:
            ms.append(r.stats["ms_track"])
    stamps, poses = slam.trajectory()
    failures = [i for i, ok in enumerate(slam.tracking_ok) if not ok]
    return OdometryResult(stamps, T0 @ poses, failures, float(np.mean(ms)) if ms else float("nan"))


def _o3d_uint8_hybrid(frames: list[RGBDFrame], K: Intrinsics, T0: np.ndarray):
    """open3d hybrid odometry fed the raw uint8 colour (what a naive call does), for comparison."""
    import open3d as o3d

    from surfels.odometry import OdometryResult

    odo = o3d.t.pipelines.odometry
    Kt = o3d.core.Tensor(K.K)
    crit = [odo.OdometryConvergenceCriteria(n) for n in (10, 5, 3)]

    def rgbd(f):
        return o3d.t.geometry.RGBDImage(o3d.t.geometry.Image(np.ascontiguousarray(f.color)), o3d.t.geometry.Image(f.depth))

    poses, stamps, el = [T0], [frames[0].timestamp], 0.0
    prev = rgbd(frames[0])
    for f in frames[1:]:
        cur = rgbd(f)
        t0 = time.perf_counter()
        init = np.linalg.inv(poses[-1]) @ predict_initial_pose(poses[-2:], "constant_velocity")
        r = odo.rgbd_odometry_multi_scale(cur, prev, Kt, o3d.core.Tensor(init), 1.0, 3.0, crit, odo.Method.Hybrid)
        el += time.perf_counter() - t0
        poses.append(poses[-1] @ r.transformation.numpy())
        stamps.append(f.timestamp)
        prev = cur
    return OdometryResult(np.array(stamps), np.array(poses), [], el / max(len(frames) - 1, 1) * 1e3)


if __name__ == "__main__":
    main()
