"""What each confirmation / merge rule does on a recording: runs the whole pipeline once per rule
set and prints, per run, the target-map totals (created, removed by score / seen rate, merged,
reports), the objects of objects.json (class, distribution, seen rate, surfels) and the fate of
every target that was ever reported.

    python bench/bench_confirmation.py DATASET [--rules visibility score] [--frames N] [--set key=value ...]

Machine note: timings are not the point here (see bench_targets.py); each run takes ~1 min on the
shared 2-core CPU for the 250-frame TUM sample.
"""

from __future__ import annotations

import argparse
import tempfile

from objectfusion.config import load_run_config
from objectfusion.run import run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("--rules", nargs="+", default=["visibility", "score"], choices=["visibility", "score"])
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--set", action="append", default=[], help="extra config overrides key=value")
    ap.add_argument("--events", action="store_true", help="print every target event")
    args = ap.parse_args()
    for rule in args.rules:
        overrides = [f"targets.confirmation={rule}", "output.progress=false", "output.save_map=false", *args.set]
        if args.frames:
            overrides.append(f"dataset.max_frames={args.frames}")
        cfg = load_run_config([], overrides)
        with tempfile.TemporaryDirectory() as tmp:
            res = run(args.dataset, tmp, cfg)
        pipe = res.pipeline
        tot = pipe.targets.totals
        print(f"== confirmation={rule}: created {tot.created}, removed by score {tot.removed_score}, "
              f"by seen rate {tot.removed_seen_rate}, unanchored {tot.removed_unanchored}, merged {tot.merged}, "
              f"fused boxes reported {tot.reports} over {res.summary['processed_frames']} processed frames")
        for o in pipe.objects():
            dist = ", ".join(f"{k} {v:.2f}" for k, v in list(o["class_distribution"].items())[:3])
            print(f"  object {o['id']:3d} {o['class_name']:12s} [{dist}] seen {o['seen_rate']:.2f} of {o['n_views']} views, "
                  f"{o['n_confirmations']} confirmations, {o['n_surfels']} surfels")
        if args.events:
            for frame, tid, what in tot.events:
                print(f"    frame {frame:4d} target {tid:3d} {what}")


if __name__ == "__main__":
    main()
