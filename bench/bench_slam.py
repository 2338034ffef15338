"""SLAM benchmark (issue 3 §7): this engine vs Open3D's dense SLAM vs frame-to-frame odometry.

Runs every method on the same frames, each in its own child process (so that peak memory, the
child's max RSS, is per method), and prints ATE RMSE (rigid Umeyama alignment, TUM definition),
frames/s over tracking + mapping (frame loading excluded), peak memory, the final surfel count, and
the speed ratio to Open3D's dense SLAM measured in the same run. A diagnostic column gives each
method's ATE with its timestamps shifted by the best offset in [-80, +40] ms (not the benchmark's
measure, which is at zero offset).

Datasets:
- ``tum``: a TUM RGB-D folder (default ../shared/data/tum_fr1_xyz_250; all frames, 640x480).
- ``loop`` / ``loop_noise``: a synthetic loop, noise-free and with a Kinect-like noise model.
  Uses ``objectfusion.synthetic.SyntheticSequence`` when importable, else an analytic textured
  box room (same noise model: sigma_z = 0.0012 + 0.0019 (z - 0.4)^2 m, Nguyen et al. 2012).

Methods: ``surfels`` (SurfelSLAM defaults: frame-to-model ICP + RGB at 320x240, EF fusion at
320x240 for 640x480 frames), ``surfels_fullres`` (tracking and fusion at full resolution against a
full-resolution render: the pre-speed-up baseline), ``surfels_fullres_fusion`` (today's tracker,
fusion and map at full resolution, as EF), ``open3d`` (
``open3d.t.pipelines.slam.Model``: voxel 0.0058 m, 16^3 blocks, 40000 blocks, depth max 3 m,
point-to-plane frame-to-model), ``surfels_plain_tracking`` (the defaults without the rotation
pre-alignment and the depth-noise ICP weights), ``odometry`` (chained frame-to-frame, ``surfels.odometry``).

    .venv/bin/python bench/bench_slam.py [--datasets tum,loop,loop_noise] [--frames N]
        [--methods surfels,open3d,odometry] [--threads 2] [--loop-frames 120] [--json OUT]
    .venv/bin/python bench/bench_slam.py --render-only     # renderer timings at 640x480
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import platform
import resource
import time
from pathlib import Path

import numpy as np

DEFAULT_TUM = Path(__file__).resolve().parents[2] / "shared" / "data" / "tum_fr1_xyz_250"


# ------------------------------------------------------------------------------------ data


def read_tum(folder: Path, max_frames: int | None, start: int = 0):
    """(frames, intrinsics, (gt stamps, gt poses)) of a TUM folder, through the project's reader,
    from frame ``start`` (0-based) on."""
    from objectfusion.datasets import DatasetConfig, open_dataset
    from surfels.trajectory import read_tum_trajectory

    ds = open_dataset(folder, DatasetConfig(start=start, max_frames=max_frames or None))
    frames = [f for f in ds]
    for f in frames:
        f.gt_pose = None  # the engines under test must not see the ground truth
    return frames, ds.intrinsics, read_tum_trajectory(folder / "groundtruth.txt")


def _look_at(eye, target, up=(0.0, -1.0, 0.0)):
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(np.asarray(up, float), z)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(z, x), z, eye
    return T


def _kinect_noise(depth: np.ndarray, rng) -> np.ndarray:
    sigma = 0.0012 + 0.0019 * (depth - 0.4) ** 2
    out = depth + rng.normal(0.0, 1.0, depth.shape) * sigma
    return np.where(depth > 0, out, 0).astype(np.float32)


def analytic_loop(n: int, noise: bool):
    """A textured box room (4 x 3 x 5 m) with boxes on the floor, seen along a closed loop."""
    from surfels.camera import Intrinsics, RGBDFrame

    K = Intrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)
    half = np.array([2.0, 1.5, 2.5])
    boxes = [((-0.8, 1.0, 1.2), (0.3, 0.5, 0.3)), ((0.7, 1.1, 0.6), (0.25, 0.4, 0.4)), ((0.0, 1.3, 1.8), (0.5, 0.2, 0.3))]
    v, u = np.mgrid[0 : K.height, 0 : K.width].astype(np.float64)
    rays = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], -1)
    rng = np.random.default_rng(0)
    frames, stamps, poses = [], [], []
    for i in range(n):
        a = 2 * math.pi * i / n
        T = _look_at([0.6 * math.sin(a), 0.2 * math.sin(2 * a) - 0.3, -1.2 + 0.4 * math.cos(a)], [0.5 * math.sin(a), 0.8, 2.5])
        d_w = rays @ T[:3, :3].T
        o = T[:3, 3]
        s = np.full(u.shape, np.inf)
        with np.errstate(divide="ignore", invalid="ignore"):
            for ax in range(3):
                for sign in (-1.0, 1.0):
                    t = (sign * half[ax] - o[ax]) / d_w[..., ax]
                    s = np.minimum(s, np.where(t > 0, t, np.inf))
            for c, e in boxes:  # slab intersection with axis-aligned boxes
                lo = (np.asarray(c) - e - o) / d_w
                hi = (np.asarray(c) + e - o) / d_w
                tn = np.minimum(lo, hi).max(-1)
                tf = np.maximum(lo, hi).min(-1)
                hit = (tn <= tf) & (tn > 0)
                s = np.where(hit, np.minimum(s, tn), s)
        p = o + d_w * s[..., None]
        col = np.stack([0.5 + 0.4 * np.sin(6 * p[..., 0]) * np.cos(5 * p[..., 1]), 0.5 + 0.4 * np.sin(5 * p[..., 2] + 2 * p[..., 1]), 0.5 + 0.3 * np.cos(7 * p[..., 0] - 3 * p[..., 2])], -1)
        depth = s.astype(np.float32)
        if noise:
            depth = _kinect_noise(depth, rng)
        t = i / 30.0
        frames.append(RGBDFrame((np.clip(col, 0, 1) * 255).astype(np.uint8), depth, t, i, gt_pose=T))
        stamps.append(t)
        poses.append(T)
    return frames, K, (np.asarray(stamps), np.stack(poses))


def synthetic_loop(n: int, noise: bool):
    try:
        from objectfusion.synthetic import SyntheticSequence

        seq = SyntheticSequence(preset="multi", frames=n, seed=0, noise=noise)
        frames = list(seq)
        K = getattr(seq, "intrinsics")
        gt = (np.array([f.timestamp for f in frames]), np.stack([f.gt_pose for f in frames]))
        return frames, K, gt, "objectfusion.synthetic multi"
    except Exception as e:  # not importable yet, or a different interface
        frames, K, gt = analytic_loop(n, noise)
        return frames, K, gt, f"analytic room (SyntheticSequence unavailable: {type(e).__name__})"


def load_dataset(name: str, args):
    if name == "tum":
        frames, K, gt = read_tum(Path(args.data), args.frames)
        return frames, K, gt, f"TUM {Path(args.data).name}"
    if name in ("loop", "loop_noise"):
        return synthetic_loop(args.loop_frames, name == "loop_noise")
    raise ValueError(f"unknown dataset {name!r}")


# ------------------------------------------------------------------------------------ methods


def run_surfels(frames, K, config=None):
    from surfels.config import SLAMConfig
    from surfels.slam import SurfelSLAM

    slam = SurfelSLAM(config or SLAMConfig(), K)
    stage: dict[str, float] = {}
    stage_frames: dict[str, int] = {}
    fails = keyframes = 0
    curve = []  # (frames stepped, surfels): does revisiting the same view grow the map?
    # The trust decision's evidence (surfels.tracking_quality) over the tracked frames: its
    # extremes say how far each threshold is from what this dataset produces.
    evidence = {k: [] for k in ("inlier_ratio", "associated_inlier_fraction", "icp_rmse_m", "rgb_rmse", "min_eigenvalue",
                                "translation_jump_m", "rotation_jump_deg")}
    t0 = time.perf_counter()
    for i, f in enumerate(frames):
        r = slam.step(f)
        fails += not r.tracking_ok
        keyframes += bool(r.stats.get("keyframe", False))
        if (i + 1) % 25 == 0 or i + 1 == len(frames):
            curve.append((i + 1, len(slam.map)))
        for k, v in r.stats.items():
            if k.startswith("ms_"):
                stage[k] = stage.get(k, 0.0) + v
                stage_frames[k] = stage_frames.get(k, 0) + 1
        if "track_inlier_ratio" in r.stats:
            st = r.stats
            for k in evidence:
                if k == "associated_inlier_fraction":
                    if st.get("track_associated", 0) > 0:
                        evidence[k].append(st["track_inliers"] / st["track_associated"])
                elif f"track_{k}" in st:
                    evidence[k].append(float(st[f"track_{k}"]))
    elapsed = time.perf_counter() - t0
    ts, poses = slam.trajectory()
    ok = slam.tracking_ok
    ev = slam.events.to_dict()
    extra = {"failures": fails, "surfels": len(slam.map), "surfels_curve": curve,
             "ms_per_stage": {k: v / len(frames) for k, v in stage.items()},
             # Per stage: mean ms over the frames that ran it, and the fraction of frames that did.
             "ms_per_call": {k: stage[k] / stage_frames[k] for k in stage},
             "fraction_of_frames": {k: stage_frames[k] / len(frames) for k in stage},
             "keyframes": keyframes, "lost_intervals": ev["lost_intervals"],
             "relocalisations": [r["frame"] for r in ev["relocalisations"]],
             "rejected_candidates": ev["rejected_candidates"],
             "evidence_range": {k: [float(np.nanmin(v)), float(np.nanmax(v))] for k, v in evidence.items() if v}}
    # Lost / failed frames have no estimate: they are left out of the trajectory (and the ATE).
    return ts[ok], poses[ok], elapsed, extra


def run_open3d(frames, K):
    import open3d as o3d

    dev = o3d.core.Device("CPU:0")
    intr = o3d.core.Tensor(K.K, dtype=o3d.core.Dtype.Float64)
    depth_scale, depth_max, depth_min = 5000.0, 3.0, 0.1
    T = o3d.core.Tensor(np.eye(4))
    model = o3d.t.pipelines.slam.Model(0.0058, 16, 40000, T, dev)
    inp = o3d.t.pipelines.slam.Frame(K.height, K.width, intr, dev)
    ray = o3d.t.pipelines.slam.Frame(K.height, K.width, intr, dev)
    # Open3D consumes uint16 depth and uint8 colour images; convert before timing.
    images = [
        (o3d.t.geometry.Image(o3d.core.Tensor(np.round(f.depth * depth_scale).astype(np.uint16))), o3d.t.geometry.Image(o3d.core.Tensor(np.ascontiguousarray(f.color))))
        for f in frames
    ]
    poses, fails = [], 0
    t0 = time.perf_counter()
    for i, (d, c) in enumerate(images):
        inp.set_data_from_image("depth", d)
        inp.set_data_from_image("color", c)
        if i > 0:
            try:
                res = model.track_frame_to_model(inp, ray, depth_scale, depth_max)
                T = T @ res.transformation
            except RuntimeError:
                fails += 1
        poses.append(T.numpy().copy())
        model.update_frame_pose(i, T)
        model.integrate(inp, depth_scale, depth_max)
        model.synthesize_model_frame(ray, depth_scale, depth_min, depth_max)
    elapsed = time.perf_counter() - t0
    return np.array([f.timestamp for f in frames]), np.stack(poses), elapsed, {"failures": fails}


def run_odometry(frames, K):
    from surfels.odometry import frame_to_frame_odometry

    res = frame_to_frame_odometry(frames, K)
    # ms_per_frame is the mean alignment time over frames 1..N-1.
    elapsed = res.ms_per_frame * max(1, len(frames) - 1) / 1000.0
    return np.asarray(res.timestamps), np.asarray(res.poses), elapsed, {"failures": len(res.failures)}


def run_surfels_fullres(frames, K):
    """The engine as it was before the CPU speed-ups: tracking down to full resolution (3 levels,
    10/5/4 iterations) against a full-resolution model render, and fusion at full resolution.
    Baseline for the speed-up ratio."""
    from surfels.config import FusionConfig, RenderConfig, SLAMConfig
    from surfels.tracking import TrackingConfig

    cfg = SLAMConfig(
        tracking=TrackingConfig(pyramid_levels=3, iterations=(10, 5, 4), finest_level=0, max_track_width=0),
        render=RenderConfig(track_at_finest_level=False),
        fusion=FusionConfig(max_fuse_width=0),
    )
    return run_surfels(frames, K, cfg)


def run_surfels_fullres_fusion(frames, K):
    """Today's tracker, but fusion (and so the map) at the frames' full resolution, as EF does."""
    from surfels.config import FusionConfig, SLAMConfig

    return run_surfels(frames, K, SLAMConfig(fusion=FusionConfig(max_fuse_width=0)))


def run_surfels_plain_tracking(frames, K):
    """Today's defaults with the tracker as before issue 11's accuracy work: no rotation
    pre-alignment, ICP residuals not weighted by the depth noise model (EF's tracker)."""
    from surfels.config import SLAMConfig
    from surfels.tracking import TrackingConfig

    return run_surfels(frames, K, SLAMConfig(tracking=TrackingConfig(rotation_prealign=False, icp_depth_noise_weighting=False)))


METHODS = {"surfels": run_surfels, "surfels_plain_tracking": run_surfels_plain_tracking, "surfels_fullres": run_surfels_fullres, "surfels_fullres_fusion": run_surfels_fullres_fusion, "open3d": run_open3d, "odometry": run_odometry}


def bench_render(threads: int, repeats: int = 15) -> None:
    """Milliseconds to render a ~300k-surfel map at 640x480 (best of ``repeats``, i.e. the least
    disturbed by other processes on a shared machine), per render mode."""
    import torch

    from surfels.config import SLAMConfig
    from surfels.render import render_index, render_map
    from surfels.slam import SurfelSLAM

    torch.set_num_threads(threads)
    frames, K, _ = analytic_loop(40, False)
    slam = SurfelSLAM(SLAMConfig(pose_source="ground_truth"), K)
    for f in frames[:4]:
        slam.step(f)
    T = frames[4].gt_pose
    act = slam.active_mask()

    def best(fn):
        ts = []
        for _ in range(repeats):
            t = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t)
        return min(ts) * 1e3, float(np.median(ts)) * 1e3

    print(f"render benchmark: {len(slam.map)} surfels, 640x480, torch threads {threads}")
    for name, fn in [
        ("index map only (fusion association)", lambda: render_index(slam.map, T, K, mask=act)),
        ("full render, points (splat_max=0)", lambda: render_map(slam.map, T, K, mask=act, splat_max=0)),
        ("full render, splat 3x3 (tracking)", lambda: slam.render_active(T)),
        ("full render, splat 5x5", lambda: render_map(slam.map, T, K, mask=act, splat_max=2)),
    ]:
        b, m = best(fn)
        print(f"  {name}: best {b:.1f} ms, median {m:.1f} ms")


def _child(method, dataset, args, queue):
    import torch

    torch.set_num_threads(args.threads)
    try:
        import open3d as o3d

        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    except ImportError:
        pass
    from surfels.evaluation import ate_rmse

    frames, K, (gt_t, gt_T), desc = load_dataset(dataset, args)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    ts, poses, elapsed, extra = METHODS[method](frames, K)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    ate = ate_rmse(ts, poses, gt_t, gt_T)
    # Diagnostic only (the figure above is the benchmark's, at zero offset): the ATE when the
    # estimate's timestamps are shifted by the best offset in [-80, +40] ms. On TUM fr1 every
    # method was best near -35 ms with colour-stamped frames, and is best at -10 to -20 ms with the
    # depth-stamped frames the reader gives by default (DatasetConfig.timestamp).
    offsets = np.round(np.arange(-0.080, 0.0401, 0.005), 3)
    by_offset = [ate_rmse(ts + o, poses, gt_t, gt_T)["ate_rmse_m"] for o in offsets]
    best = int(np.argmin(by_offset))
    extra["diag_best_offset_s"] = float(offsets[best])
    extra["diag_ate_at_best_offset_m"] = float(by_offset[best])
    queue.put(
        {
            "dataset": dataset,
            "data": desc,
            "method": method,
            "frames": len(frames),
            "ate_rmse_m": ate["ate_rmse_m"],
            "fps": len(frames) / elapsed if elapsed > 0 else float("nan"),
            "peak_rss_mb": rss / 1024.0,
            "rss_before_mb": rss0 / 1024.0,
            **extra,
        }
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=str(DEFAULT_TUM))
    ap.add_argument("--datasets", default="tum,loop,loop_noise")
    ap.add_argument("--methods", default="surfels,open3d,odometry")
    ap.add_argument("--frames", type=int, default=None, help="TUM frames (default: all)")
    ap.add_argument("--loop-frames", type=int, default=120)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", default=None)
    ap.add_argument("--render-only", action="store_true", help="only time the renderer")
    args = ap.parse_args()
    if args.render_only:
        bench_render(args.threads)
        return
    ctx = mp.get_context("spawn")
    rows = []
    print(f"machine: {platform.processor() or platform.machine()}, {mp.cpu_count()} CPU cores (shared), torch threads {args.threads}")
    for ds in args.datasets.split(","):
        for method in args.methods.split(","):
            q = ctx.Queue()
            p = ctx.Process(target=_child, args=(method, ds, args, q))
            p.start()
            try:
                row = q.get(timeout=3600)
            except Exception as e:  # child crashed
                row = {"dataset": ds, "method": method, "error": repr(e)}
            p.join()
            rows.append(row)
            print(json.dumps(row), flush=True)
    print("\n| dataset | method | frames | ATE RMSE (m) | frames/s | speed vs open3d | speed vs surfels_fullres | peak RSS (MB) | surfels | diag: ATE at best time offset |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for ds in args.datasets.split(","):
        ref = next((r for r in rows if r["dataset"] == ds and r["method"] == "open3d" and "fps" in r), None)
        base = next((r for r in rows if r["dataset"] == ds and r["method"] == "surfels_fullres" and "fps" in r), None)
        for r in (r for r in rows if r["dataset"] == ds):
            if "error" in r:
                print(f"| {ds} | {r['method']} | error: {r['error']} |")
                continue
            ratio = r["fps"] / ref["fps"] if ref else float("nan")
            ratio_base = r["fps"] / base["fps"] if base else float("nan")
            print(
                f"| {ds} ({r['data']}) | {r['method']} | {r['frames']} | {r['ate_rmse_m']:.5f} | {r['fps']:.2f} | {ratio:.2f}x "
                f"| {ratio_base:.2f}x | {r['peak_rss_mb']:.0f} | {r.get('surfels', '-')} "
                f"| {r['diag_ate_at_best_offset_m']:.5f} at {r['diag_best_offset_s'] * 1e3:+.0f} ms |"
            )
    for r in rows:
        if r.get("surfels_curve"):
            curve = ", ".join(f"{n}: {c}" for n, c in r["surfels_curve"])
            print(f"map size over frames, {r['dataset']} {r['method']}: {curve}")
        if r.get("ms_per_stage"):
            st = ", ".join(f"{k[3:]} {v:.1f}" for k, v in r["ms_per_stage"].items())
            print(f"ms per frame, {r['dataset']} {r['method']}: {st}")
        if r.get("ms_per_call"):
            st = ", ".join(f"{k[3:]} {v:.1f} ms on {r['fraction_of_frames'][k]:.0%} of frames" for k, v in r["ms_per_call"].items())
            print(f"ms per call, {r['dataset']} {r['method']}: {st}")
            print(f"tracking events, {r['dataset']} {r['method']}: failures {r['failures']}, keyframes {r['keyframes']}, "
                  f"lost {r['lost_intervals']}, relocalised at {r['relocalisations']}, rejected candidates {r['rejected_candidates']}")
            ev = ", ".join(f"{k} [{a:.4g}, {b:.4g}]" for k, (a, b) in r["evidence_range"].items())
            print(f"trust evidence range, {r['dataset']} {r['method']}: {ev}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
