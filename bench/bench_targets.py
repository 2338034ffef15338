"""Raw vs fused detection accuracy (paper Table 1 protocol) and target-map update cost.

On each synthetic preset (single, multi, occlusion, moving) with ground-truth poses, the simulated
detector at its default noise runs on every 4th frame; the raw detections and the fused output of
``GlobalTargetMap`` (Algorithm 1) are scored with micro precision / recall / F at IoU >= 0.7,
skipping the first 10 processed frames (paper §4.3). Also: a sweep of ``iou_threshold`` and the map
update time per processed frame with 50 targets in view.

    .venv/bin/python bench/bench_targets.py [--frames 300] [--every 4] [--seed 0] [--cache DIR]
                                            [--sweep] [--presets single,multi,occlusion,moving]

Rendered frames (depth, pose, GT boxes of the processed frames) are cached in --cache so reruns
only pay for fusion.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

import detection
from objectfusion.metrics.detection import chain_tracks, detection_scores, track_persistence
from objectfusion.targets import GlobalTargetMap, TargetMapConfig
from surfels.camera import Intrinsics

PRESETS = ("single", "multi", "occlusion", "moving")


def load_processed_frames(preset: str, frames: int, every: int, seed: int, cache: Path) -> dict:
    """Depth, pose and GT boxes of frames 0, every, 2 every, ... of a synthetic preset (cached)."""
    path = cache / f"{preset}_f{frames}_e{every}_s{seed}.npz"
    meta_path = path.with_suffix(".json")
    if path.is_file() and meta_path.is_file():
        z = np.load(path)
        meta = json.loads(meta_path.read_text())
        return {"depth": z["depth"], "poses": z["poses"], "index": z["index"], "boxes": meta["boxes"],
                "intrinsics": Intrinsics(**meta["intrinsics"])}
    from objectfusion.synthetic import SyntheticSequence

    seq = SyntheticSequence(preset, frames=frames, seed=seed, noise=True)
    index = np.arange(0, frames, every)
    depth, poses, boxes = [], [], []
    for i in index:
        f = seq[int(i)]
        depth.append(f.depth.astype(np.float16))  # halves the cache; < 1 mm at 2 m
        poses.append(f.gt_pose)
        boxes.append([{k: b[k] for k in ("x_left", "y_top", "width", "height", "class_name", "class_id",
                                         "instance_id", "visibility")} for b in f.extras["boxes"]])
    cache.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, depth=np.stack(depth), poses=np.stack(poses), index=index)
    meta_path.write_text(json.dumps({"boxes": boxes, "intrinsics": seq.intrinsics.to_dict()}))
    return load_processed_frames(preset, frames, every, seed, cache)


def simulated_detections(data: dict, seed: int) -> list:
    """Raw detections of the processed frames from the simulated detector at its default noise,
    reading GT boxes from DIR/gt/boxes.jsonl as ``objectfusion run --detector simulated`` does."""
    with tempfile.TemporaryDirectory() as d:
        (Path(d) / "gt").mkdir()
        with open(Path(d) / "gt" / "boxes.jsonl", "w") as f:
            for i, b in zip(data["index"], data["boxes"]):
                f.write(json.dumps({"index": int(i), "timestamp": float(i) / 30.0, "boxes": b}) + "\n")
        det = detection.create("simulated", path=d, seed=seed)
        intr = data["intrinsics"]
        return [det.detect(frame_index=int(i), image_size=(intr.width, intr.height)) for i in data["index"]]


def run_fusion(data: dict, raw: list, cfg: TargetMapConfig) -> tuple[list, float]:
    """Fused boxes per processed frame and the mean update time (ms)."""
    m = GlobalTargetMap(cfg)
    out, times = [], []
    for k, i in enumerate(data["index"]):
        depth = data["depth"][k].astype(np.float32)
        t0 = time.perf_counter()
        out.append(m.update(raw[k], depth, data["poses"][k], data["intrinsics"], int(i)))
        times.append(time.perf_counter() - t0)
    return out, 1000.0 * float(np.mean(times))


def score(data: dict, per_frame: list, skip: int) -> dict:
    pred = {int(i): p for i, p in zip(data["index"], per_frame)}
    gt = {int(i): b for i, b in zip(data["index"], data["boxes"])}
    return detection_scores(pred, gt, iou=0.7, skip_first=skip)


def bench_update_cost(n_targets: int = 50, frames: int = 200, seed: int = 0) -> dict:
    """ms per update with ``n_targets`` targets in view: a wall 3 m away seen by a slowly moving
    camera, each target detected every frame with 2 px jitter (plus the raw IoU-matrix baseline)."""
    intr = Intrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)
    rng = np.random.default_rng(seed)
    xy = rng.uniform([40, 40], [560, 400], (n_targets, 2))
    wh = rng.uniform(20, 60, (n_targets, 2))
    names = [("cup", 41), ("chair", 56), ("tv", 62), ("book", 73), ("bottle", 39)]
    depth = np.full((intr.height, intr.width), 3.0, np.float32)
    m = GlobalTargetMap(TargetMapConfig())
    times, cpu = [], []
    for k in range(frames):
        T = np.eye(4)
        T[0, 3] = 0.001 * k  # 1 mm per frame: boxes shift ~0.2 px
        shift = -intr.fx * T[0, 3] / 3.0
        dets = [detection.Detection(float(x + shift + rng.normal(0, 2)), float(y + rng.normal(0, 2)), float(w), float(h),
                                    names[j % 5][0], names[j % 5][1], 0.9)
                for j, ((x, y), (w, h)) in enumerate(zip(xy, wh))]
        t0, c0 = time.perf_counter(), time.process_time()
        m.update(dets, depth, T, intr, k)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    t = np.array(times[20:]) * 1000.0
    return {"targets": len(m), "mean_ms": float(t.mean()), "median_ms": float(np.median(t)),
            "p95_ms": float(np.percentile(t, 95)), "cpu_mean_ms": 1000.0 * float(np.mean(cpu[20:]))}


def tum_flicker(path: Path, every: int, configs: dict[str, TargetMapConfig], detector: str = "nanodet") -> dict:
    """Frame-to-frame flicker on a real TUM sequence (no GT boxes): the fraction of tracks that
    persist over >= 10 consecutive processed frames, raw (chained by same-class IoU >= 0.5) vs
    fused (target ids), with ground-truth poses and a real detector. The detector runs on all
    processed frames first, so its threads do not disturb the update timing."""
    from objectfusion.datasets import open_dataset

    ds = open_dataset(path)
    det = detection.create(detector)
    frames, raw = {}, {}
    for i in range(0, len(ds), every):
        f = ds[i]
        if f.gt_pose is not None:
            frames[i] = (f.depth, f.gt_pose)
            raw[i] = det.detect(f.color)
    out = {"frames": len(raw), "raw": track_persistence(chain_tracks(raw)), "raw_boxes": sum(len(v) for v in raw.values())}
    for name, cfg in configs.items():
        m = GlobalTargetMap(cfg)
        fused, cpu = {}, []
        for i, (depth, pose) in frames.items():
            c0 = time.process_time()
            fused[i] = m.update(raw[i], depth, pose, ds.intrinsics, i)
            cpu.append(1000.0 * (time.process_time() - c0))
        out[name] = {**track_persistence({i: [b.target_id for b in bs] for i, bs in fused.items()}),
                     "boxes": sum(len(v) for v in fused.values()), "cpu_ms": float(np.mean(cpu))}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--every", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--skip", type=int, default=10, help="processed frames excluded at the start")
    ap.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "objectfusion_bench_targets")
    ap.add_argument("--presets", default=",".join(PRESETS))
    ap.add_argument("--sweep", action="store_true", help="sweep iou_threshold")
    ap.add_argument("--ablation", action="store_true", help="paper-only output rule vs this project's additions")
    ap.add_argument("--tum", type=Path, default=None, help="TUM sequence folder: also measure flicker with NanoDet")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="override a TargetMapConfig field")
    args = ap.parse_args()
    cfg = TargetMapConfig()
    for s in args.set:
        key, value = s.split("=", 1)
        cfg = replace(cfg, **{key: type(getattr(cfg, key))(value)})
    print("machine: 2-core shared CPU; config:", asdict(cfg))
    presets = args.presets.split(",")
    datasets = {p: load_processed_frames(p, args.frames, args.every, args.seed, args.cache) for p in presets}
    raws = {p: simulated_detections(datasets[p], args.seed) for p in presets}

    print(f"\n{'preset':10s} {'':5s} {'P':>6s} {'R':>6s} {'F':>6s} {'tp':>5s} {'fp':>5s} {'fn':>5s}   dP     dF     dR   ms/upd  persist raw/fused")
    totals = {"raw": [0, 0, 0], "fused": [0, 0, 0]}
    for p in presets:
        data, raw = datasets[p], raws[p]
        fused, ms = run_fusion(data, raw, cfg)
        r, f = score(data, raw, args.skip), score(data, fused, args.skip)
        pr = track_persistence(chain_tracks({int(i): b for i, b in zip(data["index"], raw)}))["fraction"]
        pf = track_persistence({int(i): [b.target_id for b in bs] for i, bs in zip(data["index"], fused)})["fraction"]
        for name, s in (("raw", r), ("fused", f)):
            totals[name] = [a + b for a, b in zip(totals[name], (s["tp"], s["fp"], s["fn"]))]
        print(f"{p:10s} raw   {r['precision']:6.3f} {r['recall']:6.3f} {r['f']:6.3f} {r['tp']:5d} {r['fp']:5d} {r['fn']:5d}")
        print(f"{'':10s} fused {f['precision']:6.3f} {f['recall']:6.3f} {f['f']:6.3f} {f['tp']:5d} {f['fp']:5d} {f['fn']:5d}"
              f"  {f['precision'] - r['precision']:+.3f} {f['f'] - r['f']:+.3f} {f['recall'] - r['recall']:+.3f}  {ms:6.2f}   {pr:.2f}/{pf:.2f}")

    if args.sweep:
        print("\niou_threshold sweep (micro over all presets):")
        print(f"{'iou_thr':>8s} {'P':>6s} {'R':>6s} {'F':>6s}  min dP  min dF  max R drop (raw - fused)")
        for thr in (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8):
            c = replace(cfg, iou_threshold=thr)
            tp = fp = fn = 0
            dps, dfs, drs = [], [], []
            for p in presets:
                data, raw = datasets[p], raws[p]
                fused, _ = run_fusion(data, raw, c)
                r, f = score(data, raw, args.skip), score(data, fused, args.skip)
                tp, fp, fn = tp + f["tp"], fp + f["fp"], fn + f["fn"]
                dps.append(f["precision"] - r["precision"])
                dfs.append(f["f"] - r["f"])
                drs.append(r["recall"] - f["recall"])
            P, R = tp / max(tp + fp, 1), tp / max(tp + fn, 1)
            print(f"{thr:8.2f} {P:6.3f} {R:6.3f} {2 * P * R / max(P + R, 1e-9):6.3f}  {min(dps):+.3f}  {min(dfs):+.3f}  {max(drs):+.3f}")

    if args.ablation:
        print("\nablation (fused minus raw per preset; iou_threshold as configured):")
        variants = [
            ("paper: report by score only", dict(min_confirmations=0, max_unconfirmed_frames=-1, free_space_margin_m=0.0)),
            ("+ min_confirmations=1", dict(max_unconfirmed_frames=-1, free_space_margin_m=0.0)),
            ("+ max_unconfirmed_frames=2", dict(free_space_margin_m=0.0)),
            ("+ free-space check (default)", {}),
            ("default, occlusion check off", dict(occlusion_margin_m=0.0)),
        ]
        for name, changes in variants:
            c = replace(cfg, **changes)
            cells = []
            for p in presets:
                fused, _ = run_fusion(datasets[p], raws[p], c)
                r, f = score(datasets[p], raws[p], args.skip), score(datasets[p], fused, args.skip)
                cells.append(f"{p[:5]} dP {f['precision'] - r['precision']:+.3f} dF {f['f'] - r['f']:+.3f} "
                             f"dR {f['recall'] - r['recall']:+.3f}")
            print(f"  {name:31s} " + " | ".join(cells))

    if args.tum is not None:
        configs = {"fused": cfg, "fused@0.35": replace(cfg, output_score_threshold=0.35)}
        t = tum_flicker(args.tum, args.every, configs)
        print(f"\nTUM {args.tum.name}, NanoDet every {args.every}th frame, GT poses, {t['frames']} processed frames "
              f"(fused@0.35: output_score_threshold = NanoDet's score threshold 0.35):")
        p = t["raw"]
        print(f"  {'raw':10s} tracks {p['n_tracks']:4d}  persistent (>= 10 consecutive) {p['n_persistent']:3d}  "
              f"fraction {p['fraction']:.3f}  mean longest run {p['mean_longest_run']:4.1f}  boxes {t['raw_boxes']}")
        for name in configs:
            p = t[name]
            print(f"  {name:10s} tracks {p['n_tracks']:4d}  persistent (>= 10 consecutive) {p['n_persistent']:3d}  "
                  f"fraction {p['fraction']:.3f}  mean longest run {p['mean_longest_run']:4.1f}  boxes {p['boxes']}  "
                  f"update {p['cpu_ms']:.2f} ms CPU")

    cost = bench_update_cost()
    print(f"\nmap update, 50 targets in view (2-core CPU): mean {cost['mean_ms']:.2f} ms, median {cost['median_ms']:.2f} ms, "
          f"p95 {cost['p95_ms']:.2f} ms wall, {cost['cpu_mean_ms']:.2f} ms CPU per processed frame "
          f"({cost['targets']} targets at the end); median / 2 ms budget = {cost['median_ms'] / 2.0:.2f}")


if __name__ == "__main__":
    main()
