"""Semantic figures on the project's own generator and on the evaluation-only one (issue 13 §6).

For each scene: render it to a folder (``write_sequence``), run the whole pipeline with the
simulated detector (noisy ground-truth boxes; the same detector model on both generators), and
score the run against the ground truth (``evaluate_run``): raw and fused detection precision /
recall / F (IoU >= 0.7), global segmentation mean IoU and IoU per class. The project generator is
what the parameters are tuned on; ``objectfusion.synthetic_eval`` scenes (seeds 9000-9999) are
only ever checked. Targets (issue 13): on the evaluation scenes fused P >= raw P + 0.10, fused F
>= raw F + 0.10, mean IoU >= 0.80, every class >= 0.6.

    PYTHONPATH=$PWD .venv/bin/python bench/bench_generalisation.py [--frames 300]
        [--scenes project:multi:0 eval:orbit:9000 eval:walkby:9001] [--set key=value ...] [--json OUT]

Runs inline (``detection.asynchronous=false``) so that the figures do not depend on the load.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

from objectfusion.config import load_run_config
from objectfusion.evaluation import evaluate_run
from objectfusion.run import run
from objectfusion.synthetic import SyntheticSequence, write_sequence
from objectfusion.synthetic_eval import EvalSequence

DEFAULT_SCENES = ["project:multi:0", "eval:orbit:9000", "eval:walkby:9001"]


def make_sequence(spec: str, frames: int):
    try:
        generator, name, seed = spec.split(":")
        seed = int(seed)
    except ValueError:
        raise SystemExit(f"--scenes: {spec!r} is not GENERATOR:NAME:SEED (e.g. project:multi:0, eval:orbit:9000)") from None
    if generator == "project":
        return SyntheticSequence(name, frames=frames, seed=seed, noise=True)
    if generator == "eval":
        return EvalSequence(name, frames=frames, seed=seed, noise=True)
    raise SystemExit(f"--scenes: generator of {spec!r} must be 'project' or 'eval'")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--scenes", nargs="+", default=DEFAULT_SCENES)
    ap.add_argument("--set", action="append", default=[], help="config override key=value (applied to every run)")
    ap.add_argument("--work", default=None, help="folder for scenes and runs (default: a temporary one)")
    ap.add_argument("--json", default=None, help="write every figure to this JSON file")
    a = ap.parse_args()
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPU cores (shared), load avg {os.getloadavg()[0]:.1f}")
    work = Path(a.work or tempfile.mkdtemp(prefix="bench_generalisation_"))
    overrides = ["detection.detector=simulated", "detection.asynchronous=false", "output.progress=false", *a.set]
    rows = {}
    for spec in a.scenes:
        tag = spec.replace(":", "_")
        t0 = time.perf_counter()
        seq = make_sequence(spec, a.frames)
        scene = write_sequence(seq, work / tag / "scene")
        run(str(scene), work / tag / "run", load_run_config(overrides=overrides), overwrite=True)
        m = evaluate_run(work / tag / "run", str(scene), grabcut=False)
        det, seg = m["detection"], m["segmentation"]["global"]
        present = {o.class_name for o in seq.objects}
        iou = {k: v for k, v in seg["iou"].items() if k in present}
        rows[spec] = {"raw": det["raw"], "fused": det["fused"], "mean_iou": seg["mean_iou"], "iou": iou,
                      "ate_rmse_m": m.get("ate_rmse_m"), "seconds": time.perf_counter() - t0}
        r = rows[spec]
        print(f"{spec:20s} raw P {r['raw']['precision']:.3f} F {r['raw']['f']:.3f} | fused P {r['fused']['precision']:.3f} "
              f"F {r['fused']['f']:.3f} | mIoU {r['mean_iou']:.3f} | ATE {1000 * (r['ate_rmse_m'] or float('nan')):.1f} mm | "
              + " ".join(f"{k} {v:.2f}" for k, v in sorted(iou.items())), flush=True)
    evals = [r for s, r in rows.items() if s.startswith("eval:")]
    if evals:
        checks = {
            "fused P >= raw P + 0.10": all(r["fused"]["precision"] >= r["raw"]["precision"] + 0.10 for r in evals),
            "fused F >= raw F + 0.10": all(r["fused"]["f"] >= r["raw"]["f"] + 0.10 for r in evals),
            "mean IoU >= 0.80": all(r["mean_iou"] >= 0.80 for r in evals),
            "every class >= 0.6": all(min(r["iou"].values()) >= 0.6 for r in evals),
        }
        for k, ok in checks.items():
            print(f"evaluation scenes: {k}: {'yes' if ok else 'NO'}")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
