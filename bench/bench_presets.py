"""Benchmark: the four synthetic presets through the whole pipeline (issue 6 §4 figures).

Per preset (single, multi, occlusion, moving; ``objectfusion.synthetic.PRESETS``) this does what
``objectfusion demo`` does for ``multi``: render the scene to a folder (``write_sequence``), run it
through ``objectfusion.run.run`` with the simulated detector (the code path of ``objectfusion
run``), and score the run folder with ``objectfusion.evaluation.evaluate_run`` (the code path of
``objectfusion eval run``). It prints one table, preset x {global, active, grabcut}: mean IoU,
pixel accuracy, mean precision (eq. 22-27, means over the object classes in the ground truth, the
first 10 processed frames excluded), detection F raw / fused (eq. 19-21 at IoU 0.7) and ATE RMSE.

Then the convergence figure (``objectfusion.metrics.convergence``; definitions there): per object,
how many processed frames in which it is visible it needs before its instance IoU passes 0.7 for
good ("conv", and "first": the first frame it passes at all). It is computed here, off the
pipeline's hot path, from what the run folder already holds: the instance masks the pipeline
reprojected per processed frame (segmentation/<strategy>/instance/*.png) against the ground-truth
instance masks of the same frames (labels/instance/*.png), all processed frames counted.

    .venv/bin/python bench/bench_presets.py [--frames 300] [--presets single,multi,occlusion,moving]
        [--poses slam|ground_truth] [--json OUT] [--threads 1] [--keep DIR] [--set key=value ...]

``--poses ground_truth`` maps at the generator's poses (``slam.pose_source=ground_truth``): the
segmentation figures without tracking error, and faster. Timings are wall-clock seconds on
whatever machine runs it (printed in the header); they are shared-machine figures, not targets.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
import traceback
from pathlib import Path

import surfels  # noqa: F401  (sets how OpenMP threads wait before torch loads; see surfels/omp_wait.py)
import cv2
import numpy as np
import torch

from objectfusion.config import load_run_config
from objectfusion.evaluation import evaluate_run
from objectfusion.metrics.convergence import (
    DEFAULT_MIN_PIXELS, DEFAULT_THRESHOLD, InstanceOverlap, convergence, match_targets, object_ious,
)
from objectfusion.run_folder.read import read_jsonl
from objectfusion.run import run
from objectfusion.synthetic import PRESETS, GroundTruthLabels, SyntheticSequence, write_sequence

STRATEGIES = ("global", "active")
POSES = {"slam": "tracking", "ground_truth": "ground_truth"}


# ------------------------------------------------------------------------------------ convergence


def run_convergence(run_dir: Path, scene_dir: Path, strategy: str, threshold: float, min_pixels: int) -> dict:
    """Convergence of every labelled ground-truth object for one strategy of a run folder.

    Two passes over the processed frames (in processing order, from detections.jsonl): the first
    accumulates the target/object overlap and matches targets to objects, the second scores the
    per-frame IoUs, so only one frame's masks are in memory at a time.
    """
    gt = GroundTruthLabels(scene_dir)
    objects = {o.instance_id: o.class_name for o in gt.objects}
    records = sorted(read_jsonl(run_dir / "detections.jsonl"), key=lambda r: r["frame"])
    folder = run_dir / "segmentation" / strategy / "instance"

    def pairs():
        for r in records:
            path = folder / f"{r['frame']:06d}.png"
            pred = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if pred is None:
                raise FileNotFoundError(f"{path}: missing instance mask of processed frame {r['frame']}")
            yield pred, gt.instance_mask(r["source_index"])

    overlap = InstanceOverlap()
    for pred, truth in pairs():
        overlap.add(pred, truth)
    matching = match_targets(overlap)
    per_object: dict[int, list[float]] = {}
    for pred, truth in pairs():
        for o, iou in object_ious(pred, truth, matching, objects, min_pixels).items():
            per_object.setdefault(o, []).append(iou)
    summary = convergence(per_object, threshold).to_dict()
    summary["processed_frames"] = len(records)
    summary["min_pixels"] = min_pixels
    summary["class_names"] = {str(k): v for k, v in objects.items()}
    summary["matching"] = {str(t): o for t, o in sorted(matching.items())}
    summary["never_visible"] = sorted(set(objects) - set(per_object))
    summary["ious"] = {str(o): [round(v, 4) for v in x] for o, x in sorted(per_object.items())}
    return summary


# ------------------------------------------------------------------------------------ one preset


def run_preset(name: str, args: argparse.Namespace, work: Path) -> dict:
    scene, run_dir = work / name / "scene", work / name / "run"
    out: dict = {"preset": name, "seconds": {}}
    t0 = time.perf_counter()
    write_sequence(SyntheticSequence(preset=name, frames=args.frames, seed=args.seed, noise=True), scene)
    t1 = time.perf_counter()
    overrides = ["detection.detector=simulated", "output.progress=false", "output.save_map=false",
                 f"slam.pose_source={POSES[args.poses]}", *args.set]
    if args.poses == "ground_truth":
        overrides.insert(0, "slam.initial_pose=ground_truth")
    config = load_run_config(overrides=overrides)
    result = run(str(scene), run_dir, config, overwrite=True)
    t2 = time.perf_counter()
    metrics = evaluate_run(run_dir, str(scene), grabcut=not args.no_grabcut)
    t3 = time.perf_counter()
    out["metrics"] = metrics
    out["run"] = {k: result.summary[k] for k in ("frames", "processed_frames", "fps", "tracking_failures", "surfels",
                                                  "timings_ms")}
    out["convergence"] = {s: run_convergence(run_dir, scene, s, args.threshold, args.min_pixels) for s in STRATEGIES
                          if (run_dir / "segmentation" / s).is_dir()}
    t4 = time.perf_counter()
    out["seconds"] = {"synthesise": t1 - t0, "run": t2 - t1, "evaluate": t3 - t2, "convergence": t4 - t3,
                      "total": t4 - t0}
    return out


# ------------------------------------------------------------------------------------ printing


def _f(x, fmt=".3f") -> str:
    return "-" if x is None else format(x, fmt)


def print_table(results: list[dict]) -> None:
    head = (f"{'preset':<10} {'method':<8} {'mIoU':>6} {'pixAcc':>6} {'mPrec':>6} | {'detF raw':>8} {'fused':>6} "
            f"| {'ATE mm':>7} {'fps':>5} {'proc':>4}")
    print(head)
    print("-" * len(head))
    for r in results:
        if "error" in r:
            print(f"{r['preset']:<10} FAILED: {r['error'].splitlines()[-1]}")
            continue
        m = r["metrics"]
        seg = m.get("segmentation", {})
        det = m.get("detection", {})
        first = True
        for key, label in (("global", "global"), ("active", "active"), ("baseline_grabcut", "grabcut")):
            s = seg.get(key)
            row = f"{r['preset'] if first else '':<10} {label:<8} "
            row += (f"{s['mean_iou']:>6.3f} {s['pixel_accuracy']:>6.3f} {s['mean_precision']:>6.3f}" if s
                    else f"{'-':>6} {'-':>6} {'-':>6}")
            if first:
                ate = m.get("ate_rmse_m")
                row += (f" | {_f(det.get('raw', {}).get('f')):>8} {_f(det.get('fused', {}).get('f')):>6} "
                        f"| {_f(None if ate is None else ate * 1e3, '.1f'):>7} {r['run']['fps']:>5.1f} "
                        f"{r['run']['processed_frames']:>4}")
            print(row)
            first = False


def print_convergence(results: list[dict], threshold: float) -> None:
    print(f"\nconvergence: visible processed frames until the instance IoU passes {threshold} for good "
          "(conv; 'first' = first pass at all), median / mean over the objects that got there")
    for r in results:
        if "error" in r:
            continue
        for s, c in r.get("convergence", {}).items():
            names = c["class_names"]
            n = len(c["objects"])
            print(f"{r['preset']:<10} {s:<7} objects {n:>2}  conv median {_f(c['median_frames_to_converge'], '.1f')} "
                  f"mean {_f(c['mean_frames_to_converge'], '.1f')}  first median {_f(c['median_frames_to_first_pass'], '.1f')} "
                  f"mean {_f(c['mean_frames_to_first_pass'], '.1f')}  never {len(c['never'])}/{n}  "
                  f"(of {c['processed_frames']} processed frames)")
            parts = []
            for oid, o in c["objects"].items():
                conv = o["frames_to_converge"]
                parts.append(f"{names.get(oid, '?')}#{oid}: {conv if conv is not None else 'never'}"
                             f"/{o['visible_frames']} (final {o['final_iou']:.2f})")
            if parts:
                print("    " + ", ".join(parts))


# ------------------------------------------------------------------------------------ main


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300, help="frames per preset (the demo uses 300)")
    ap.add_argument("--presets", default=",".join(PRESETS), help=f"comma-separated, of {', '.join(PRESETS)}")
    ap.add_argument("--poses", choices=sorted(POSES), default="slam",
                    help="slam: the pipeline's tracking; ground_truth: map at the generator's poses")
    ap.add_argument("--json", type=Path, help="write all figures as one JSON file")
    ap.add_argument("--seed", type=int, default=0, help="scene / detector seed")
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads (shared 2-core machine: 1)")
    ap.add_argument("--threshold", type=float, default=DEFAULT_THRESHOLD, help="convergence IoU threshold")
    ap.add_argument("--min-pixels", type=int, default=DEFAULT_MIN_PIXELS,
                    help="ground-truth pixels for an object to count as visible in a frame")
    ap.add_argument("--no-grabcut", action="store_true", help="skip the GrabCut baseline (the slowest part of eval)")
    ap.add_argument("--keep", type=Path, help="keep the scenes and run folders under this folder (default: a temp dir)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="run-config override (repeatable)")
    args = ap.parse_args(argv)
    presets = [p.strip() for p in args.presets.split(",") if p.strip()]
    unknown = [p for p in presets if p not in PRESETS]
    if unknown or not presets:
        ap.error(f"--presets: unknown {unknown}; expected a comma-separated list of {', '.join(PRESETS)}")
    if args.frames < 1:
        ap.error("--frames must be >= 1")
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    load_run_config(overrides=args.set)  # fail on a bad --set before any rendering

    print(f"bench_presets: {len(presets)} preset(s) x {args.frames} frames, poses {args.poses}, seed {args.seed}, "
          f"simulated detector; {platform.machine()} {os.cpu_count()}-core CPU, torch threads {torch.get_num_threads()}")
    results = []
    with tempfile.TemporaryDirectory(prefix="bench_presets_") as tmp:
        work = args.keep if args.keep is not None else Path(tmp)
        for name in presets:
            try:
                r = run_preset(name, args, work)
                sec = r["seconds"]
                print(f"  {name}: {sec['total']:.0f} s (synthesise {sec['synthesise']:.0f}, run {sec['run']:.0f}, "
                      f"evaluate {sec['evaluate']:.0f}, convergence {sec['convergence']:.0f})", flush=True)
            except Exception:  # one broken preset must not lose the others' figures
                r = {"preset": name, "error": traceback.format_exc()}
                print(f"  {name}: FAILED\n{r['error']}", file=sys.stderr, flush=True)
            results.append(r)
    print()
    print_table(results)
    print_convergence(results, args.threshold)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        record = {"args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
                  "machine": f"{platform.machine()} {os.cpu_count()}-core CPU", "results": results}
        args.json.write_text(json.dumps(record, indent=2, default=_jsonable) + "\n")
        print(f"\nwrote {args.json}")
    return 1 if any("error" in r for r in results) else 0


def _jsonable(x):
    if isinstance(x, (np.integer, np.floating)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)


if __name__ == "__main__":
    sys.exit(main())
