"""Fast-rotation benchmark (issue 11): SurfelSLAM's ATE on a synthetic path with a fast yaw sweep,
with and without the rotation pre-alignment (surfels.rotation_prealign).

The scene is a synthetic preset (objectfusion.synthetic, Kinect-like noise) whose camera path gets
a sinusoidal yaw sweep about the vertical axis peaking at --peak-rate deg/s
(objectfusion.synthetic.fast_rotation). Methods, on the same frames in one process:

- ``baseline``: SurfelSLAM defaults with the pre-alignment off (frame-to-model ICP + RGB from the
  constant-velocity guess);
- ``prealign``: the same with ``tracking.rotation_prealign`` on;
- ``baseline_identity`` (with --identity): the previous pose as the initial guess, no motion model.

Prints ATE RMSE (rigid alignment; frames that failed or were lost have no estimate and are left
out, so the tracked fraction is printed beside it), failures, lost intervals, tracking ms per
frame and the speed ratio to the baseline measured in the same run.

    PYTHONPATH=$PWD .venv/bin/python bench/bench_fast_rotation.py [--frames 150] [--peak-rate 90]
        [--amplitude 30] [--preset multi] [--seed 0] [--size 320x240] [--threads 1] [--json OUT] [--set key=value ...]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from dataclasses import replace

import numpy as np
import torch


def make_frames(preset: str, frames: int, seed: int, width: int, height: int, peak: float, amplitude: float):
    """(frames, intrinsics, gt stamps, gt poses, measured peak rate deg/s) of the fast-yaw sequence."""
    from objectfusion.synthetic import SyntheticSequence
    from objectfusion.synthetic.fast_rotation import yaw_sweep_poses
    from objectfusion.synthetic.trajectory import path_speeds

    seq = SyntheticSequence(preset, frames=frames, seed=seed, noise=True, width=width, height=height)
    seq.poses = yaw_sweep_poses(seq.poses, seq.fps, peak, amplitude)
    out = [seq[i] for i in range(len(seq))]
    for f in out:
        f.gt_pose = None  # the engine under test must not see the ground truth
    _, ang = path_speeds(seq.poses, seq.fps)
    return out, seq.intrinsics, seq.timestamps, seq.poses.copy(), float(np.degrees(ang.max()))


def run_slam(frames, K, cfg):
    from surfels.slam import SurfelSLAM

    slam = SurfelSLAM(cfg, K)
    ms_track, applied, tracked = 0.0, 0, 0
    t0 = time.perf_counter()
    for f in frames:
        r = slam.step(f)
        ms_track += r.stats.get("ms_track", 0.0)
        applied += bool(r.stats.get("track_prealign_applied", False))
        tracked += "ms_track" in r.stats
    wall = time.perf_counter() - t0
    ts, poses = slam.trajectory()
    ok = slam.tracking_ok
    ev = slam.events.to_dict()
    return ts[ok], poses[ok], {"ms_per_frame": wall / len(frames) * 1e3, "ms_track_per_frame": ms_track / len(frames),
                               "failures": int((~ok).sum()), "tracked_fraction": float(ok.mean()),
                               "lost_intervals": ev["lost_intervals"], "relocalisations": len(ev["relocalisations"]),
                               "prealign_applied_fraction": applied / max(tracked, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--peak-rate", type=float, default=90.0, help="peak yaw rate, deg/s")
    ap.add_argument("--amplitude", type=float, default=30.0, help="yaw sweep amplitude either side, deg")
    ap.add_argument("--preset", default="multi")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--size", default="320x240", help="WIDTHxHEIGHT of the rendered frames")
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads (shared 2-core machine: 1)")
    ap.add_argument("--identity", action="store_true", help="also run with the identity motion model")
    ap.add_argument("--json", default=None)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="run-config override applied to every method, e.g. slam.loop_closure.enabled=true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    w, h = (int(x) for x in args.size.lower().split("x"))

    from surfels.config import SLAMConfig
    from surfels.evaluation import evaluate_poses

    frames, K, gt_t, gt_p, peak = make_frames(args.preset, args.frames, args.seed, w, h, args.peak_rate, args.amplitude)
    print(f"# fast rotation: preset {args.preset} seed {args.seed}, {len(frames)} frames {w}x{h} @30 Hz, yaw sweep "
          f"+-{args.amplitude:g} deg, peak {peak:.0f} deg/s; machine: {platform.machine()} 2-core shared CPU (loaded), "
          f"torch threads {args.threads}")
    from objectfusion.config import RunConfig
    from objectfusion.config.yaml_io import load

    base = load(RunConfig, [], args.set).slam if args.set else SLAMConfig()
    methods = {
        "baseline": replace(base, tracking=replace(base.tracking, rotation_prealign=False)),
        "prealign": replace(base, tracking=replace(base.tracking, rotation_prealign=True)),
    }
    if args.identity:
        methods["baseline_identity"] = replace(base, tracking=replace(base.tracking, rotation_prealign=False, init="identity"))
    results = {}
    for name, cfg in methods.items():
        ts, poses, extra = run_slam(frames, K, cfg)
        ev = evaluate_poses(ts, poses, gt_t, gt_p) if len(ts) >= 3 else {"ate_rmse_m": float("nan")}
        results[name] = dict(ev, **extra)
        print(f"{name:18s} ATE {ev['ate_rmse_m'] * 1e3:8.2f} mm  tracked {extra['tracked_fraction']:.2f}  "
              f"failures {extra['failures']:3d}  lost {len(extra['lost_intervals'])}  "
              f"track {extra['ms_track_per_frame']:.1f} ms/frame  pre-alignment applied on "
              f"{extra['prealign_applied_fraction']:.2f} of tracked frames", flush=True)
    b, p = results["baseline"], results["prealign"]
    print(f"\nprealign / baseline: ATE x{p['ate_rmse_m'] / b['ate_rmse_m']:.2f} (goal <= 0.5), "
          f"tracking time x{p['ms_track_per_frame'] / max(b['ms_track_per_frame'], 1e-9):.2f}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"args": vars(args), "peak_rate_deg_s": peak, "results": results}, fh, indent=1, default=float)


if __name__ == "__main__":
    main()
