"""Accuracy and speed of the semantic stage's modes on the demo scene (issue 15).

Renders the demo's synthetic scene (``multi``, noise on, like ``objectfusion demo``) once, then runs
the pipeline with the simulated detector in each mode and scores each run with ``evaluate_run``
(fused detection precision / recall / F at IoU 0.7, global and active segmentation mean IoU; no
GrabCut baseline). Modes:

- ``sync_every_n``: inline, every 4th frame (the paper's schedule; the reference);
- ``sync_keyframe``: inline, keyframe selection;
- ``async_keyframe``: the default: keyframes, detection + target fusion on the worker thread.

Also the objects found (class names of objects with >= 50 surfels) and frames/s; ratios and
differences are against ``sync_every_n`` of the same run.

    .venv/bin/python bench/bench_semantic_modes.py [--frames 300] [--seed 0] [--scene DIR]
        [--modes sync_every_n,sync_keyframe,async_keyframe] [--detector simulated]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# This checkout's packages, not an installed copy's (the venv may hold another worktree's).
sys.path.insert(0, str(REPO))

MODES = {
    "sync_every_n": ["detection.asynchronous=false", "detection.selection=every_n"],
    "sync_keyframe": ["detection.asynchronous=false", "detection.selection=keyframe"],
    "async_keyframe": ["detection.asynchronous=true", "detection.selection=keyframe"],
    "async_every_n": ["detection.asynchronous=true", "detection.selection=every_n"],
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scene", default=None, help="an existing scene folder (default: render the demo scene)")
    ap.add_argument("--modes", default="sync_every_n,sync_keyframe,async_keyframe")
    ap.add_argument("--detector", default="simulated")
    args = ap.parse_args()

    from objectfusion.config import load_run_config
    from objectfusion.evaluation import evaluate_run
    from objectfusion.run import run
    from objectfusion.synthetic import SyntheticSequence, write_sequence

    print(f"machine: {os.cpu_count()} CPU cores (shared, loaded: load average {os.getloadavg()[0]:.1f})")
    with tempfile.TemporaryDirectory(prefix="bench_modes_") as tmp:
        scene = Path(args.scene) if args.scene else Path(tmp) / "scene"
        if not args.scene:
            write_sequence(SyntheticSequence(preset="multi", frames=args.frames, seed=args.seed, noise=True), scene,
                           progress=False)
        rows = {}
        for mode in args.modes.split(","):
            cfg = load_run_config([], [f"detection.detector={args.detector}", "output.progress=false", *MODES[mode]])
            out = Path(tmp) / mode
            result = run(str(scene), out, cfg)
            m = evaluate_run(out, str(scene), grabcut=False)
            objects = json.loads((out / "objects.json").read_text())["objects"]
            seg = m.get("segmentation", {})
            rows[mode] = {
                "fps": result.summary["fps"],
                "processed_frames": result.summary["processed_frames"],
                "fused_f": m["detection"]["fused"]["f"],
                "raw_f": m["detection"]["raw"]["f"],
                "global_miou": seg.get("global", {}).get("mean_iou", float("nan")),
                "active_miou": seg.get("active", {}).get("mean_iou", float("nan")),
                "ate_mm": m.get("ate_rmse_m", float("nan")) * 1e3,
                "objects": sorted({o["class_name"] for o in objects if o["n_surfels"] >= 50}),
            }
            print(json.dumps({"mode": mode, **rows[mode]}), flush=True)
    ref = rows.get("sync_every_n")
    if ref:
        for mode, r in rows.items():
            print(f"{mode}: fused F {r['fused_f']:.3f} ({r['fused_f'] - ref['fused_f']:+.3f}), global mIoU "
                  f"{r['global_miou']:.3f} ({r['global_miou'] - ref['global_miou']:+.3f}), active mIoU "
                  f"{r['active_miou']:.3f} ({r['active_miou'] - ref['active_miou']:+.3f}), frames/s x"
                  f"{r['fps'] / ref['fps']:.2f}, processed {r['processed_frames']}, same objects: "
                  f"{r['objects'] == ref['objects']}")


if __name__ == "__main__":
    main()
