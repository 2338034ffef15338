"""Failure detection and relocalisation benchmark (issue 11, target 3).

Runs SurfelSLAM on a synthetic sequence (objectfusion.synthetic, Kinect-like noise) twice: as
rendered, and with a disturbance over ``--length`` frames starting at ``--start``:

- ``blank``: the depth is blanked (a covered sensor, a dropped stream);
- ``board``: a person-sized obstacle 1 m in front of the camera (a fronto-parallel board of random
  colour covering the central 70 % of the image width and 90 % of its height), which the map
  does not explain;
- ``teleport``: the camera jumps back to where it was ``--jump-back`` frames earlier and goes on
  from there (a kidnapped camera; no frame is blanked).

Reports, for each run: ATE RMSE over the frames with an estimate (lost frames have none), the
failed frames, the lost intervals, where the system relocalised (frames after the view cleared),
rejected candidates, and ms per relocalisation attempt and per keyframe check, with the fraction of
frames that paid them.

    .venv/bin/python bench/bench_relocalisation.py [--preset multi] [--frames 90] [--start 40]
        [--length 10] [--disturbance blank|board|teleport] [--width 320 --height 240] [--threads 2]
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import numpy as np


def disturbed(frames, kind: str, start: int, length: int, jump_back: int, seed: int = 0):
    """The frames with the disturbance applied (copies; gt_pose follows the true camera)."""
    from surfels.camera import RGBDFrame

    rng = np.random.default_rng(seed)
    out = []
    for i, f in enumerate(frames):
        if kind == "teleport":
            j = i if i < start else i - jump_back
            g = frames[j]
            out.append(RGBDFrame(g.color, g.depth, f.timestamp, i, gt_pose=g.gt_pose))
            continue
        if not start <= i < start + length:
            out.append(f)
            continue
        depth, color = f.depth.copy(), f.color.copy()
        if kind == "blank":
            depth[:] = 0.0
        else:
            h, w = depth.shape
            y0, y1, x0, x1 = int(0.05 * h), int(0.95 * h), int(0.15 * w), int(0.85 * w)
            depth[y0:y1, x0:x1] = 1.0 + 0.002 * rng.standard_normal((y1 - y0, x1 - x0))
            color[y0:y1, x0:x1] = rng.integers(0, 256, size=(y1 - y0, x1 - x0, 3), dtype=np.uint8)
        out.append(RGBDFrame(color, depth, f.timestamp, i, gt_pose=f.gt_pose))
    return out


def run(frames, K, label: str) -> dict:
    from surfels.config import SLAMConfig
    from surfels.evaluation import ate_rmse
    from surfels.slam import SurfelSLAM

    gt_t = np.array([f.timestamp for f in frames])
    gt_T = np.stack([f.gt_pose for f in frames])
    frames = [replace(f, gt_pose=None) for f in frames]  # the engine must not see the ground truth
    slam = SurfelSLAM(SLAMConfig(), K)
    cost: dict[str, list[float]] = {}
    t0 = time.perf_counter()
    for f in frames:
        r = slam.step(f)
        for k in ("ms_relocalise", "ms_keyframe", "ms_total"):
            if k in r.stats:
                cost.setdefault(k, []).append(r.stats[k])
    elapsed = time.perf_counter() - t0
    ts, poses = slam.trajectory()
    ok = slam.tracking_ok
    ate = ate_rmse(ts[ok], poses[ok], gt_t, gt_T)["ate_rmse_m"] if ok.sum() >= 3 else float("nan")
    ev = slam.events.to_dict()
    return {
        "run": label, "frames": len(frames), "estimated": int(ok.sum()), "ate_rmse_m": ate,
        "failed_frames": [x["frame"] for x in ev["failures"]], "lost_intervals": ev["lost_intervals"],
        "relocalised_at": [x["frame"] for x in ev["relocalisations"]],
        "relocalisation_sources": [x["source"] for x in ev["relocalisations"]],
        "rejected_candidates": ev["rejected_candidates"], "keyframes": len(slam.keyframes or []),
        "cost": {k: {"ms_mean": float(np.mean(v)), "fraction_of_frames": len(v) / len(frames)} for k, v in cost.items()},
        "seconds": elapsed,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="multi")
    ap.add_argument("--frames", type=int, default=90)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--start", type=int, default=40)
    ap.add_argument("--length", type=int, default=10)
    ap.add_argument("--jump-back", type=int, default=30)
    ap.add_argument("--disturbance", choices=("blank", "board", "teleport"), default="blank")
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    import torch

    from objectfusion.synthetic import SyntheticSequence

    torch.set_num_threads(args.threads)
    seq = SyntheticSequence(preset=args.preset, frames=args.frames, seed=args.seed, noise=True, width=args.width, height=args.height)
    frames = list(seq)
    rows = [run(list(frames), seq.intrinsics, "undisturbed")]
    rows.append(run(disturbed(frames, args.disturbance, args.start, args.length, args.jump_back, args.seed), seq.intrinsics,
                    f"{args.disturbance} frames {args.start}-{args.start + args.length - 1}"))
    clear = args.start + (0 if args.disturbance == "teleport" else args.length)
    print(f"{args.preset} seed {args.seed}, {args.frames} frames {args.width}x{args.height}, noise on; torch threads {args.threads}; "
          f"machine: 2-core shared CPU, loaded")
    for r in rows:
        after = [f - clear for f in r["relocalised_at"] if f >= clear]
        print(f"{r['run']}: ATE {r['ate_rmse_m'] * 1e3:.2f} mm over {r['estimated']}/{r['frames']} frames; failed {r['failed_frames']}; "
              f"lost {r['lost_intervals']}; relocalised at {r['relocalised_at']} ({r['relocalisation_sources']}; "
              f"{after[0] if after else '-'} frames after the view cleared); rejected candidates {r['rejected_candidates']}; "
              f"keyframes {r['keyframes']}")
        print("   cost: " + ", ".join(f"{k[3:]} {v['ms_mean']:.1f} ms on {v['fraction_of_frames']:.0%} of frames" for k, v in r["cost"].items()))
    base, dist = rows[0]["ate_rmse_m"], rows[1]["ate_rmse_m"]
    print(f"ATE ratio disturbed / undisturbed: {dist / base:.2f}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
