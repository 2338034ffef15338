"""Soak benchmark (#14 target): a long run with detection on stays bounded.

    python bench/bench_soak.py --frames 5000 --every 500

Writes one closed lap of a synthetic ``multi`` scene (``--lap`` frames; its last pose is its first)
and a looped copy of N frames that plays the lap over and over (the image folders linked, the
lists, ground-truth poses and boxes repeated with continuing timestamps and frame numbers): a long
recording that keeps revisiting one room, so the map has a size to saturate at. The whole pipeline
runs on it through ``objectfusion.run.run`` (simulated detector, ground-truth poses so that drift
does not blur the memory figures, checkpoints included), and it reports per
block of ``--every`` frames: resident memory (current and peak, MiB), surfel count and the mean
per-frame time. Targets: after the map saturates, RSS grows < 5 % per 1,000 frames and the
per-frame time does not grow with the run length (compare the last block to the first after
saturation). Timings are ratios on the same machine within one run.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from objectfusion.config import load_run_config  # noqa: E402
from objectfusion.run import run  # noqa: E402
from objectfusion.synthetic import SyntheticSequence, write_sequence  # noqa: E402


def rss_mib() -> float:
    with open("/proc/self/statm") as fh:
        pages = int(fh.read().split()[1])
    return pages * resource.getpagesize() / 2**20


def _lines(path: Path) -> list[str]:
    return [ln for ln in path.read_text().splitlines() if ln.strip() and not ln.startswith("#")]


def write_looped(lap: Path, out: Path, frames: int) -> None:
    """A dataset folder of ``frames`` frames playing the closed lap at ``lap`` again and again
    (frames 0..L-2 of it: frame L-1 repeats frame 0's pose), at the lap's frame rate."""
    tmp = out.with_name(out.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    (tmp / "gt").mkdir(parents=True)
    for d in ("rgb", "depth"):
        os.symlink((lap / d).resolve(), tmp / d)
    shutil.copy(lap / "camera.json", tmp / "camera.json")
    assoc = [ln.split() for ln in _lines(lap / "associations.txt")][:-1]
    gt = [ln.split() for ln in _lines(lap / "groundtruth.txt")][:-1]
    boxes = [json.loads(ln) for ln in (lap / "gt" / "boxes.jsonl").read_text().splitlines() if ln.strip()][:-1]
    n = len(assoc)
    dt = float(assoc[1][0]) - float(assoc[0][0])
    rows_a, rows_rgb, rows_d, rows_gt, rows_b = [], [], [], [], []
    for i in range(frames):
        k, stamp = i % n, f"{i * dt:.6f}"
        rows_a.append(f"{stamp} {assoc[k][1]} {stamp} {assoc[k][3]}")
        rows_rgb.append(f"{stamp} {assoc[k][1]}")
        rows_d.append(f"{stamp} {assoc[k][3]}")
        rows_gt.append(" ".join([stamp, *gt[k][1:]]))
        rows_b.append(json.dumps({**boxes[k], "index": i, "timestamp": round(i * dt, 6)}))
    (tmp / "associations.txt").write_text("\n".join(rows_a) + "\n")
    (tmp / "rgb.txt").write_text("# timestamp filename\n" + "\n".join(rows_rgb) + "\n")
    (tmp / "depth.txt").write_text("# timestamp filename\n" + "\n".join(rows_d) + "\n")
    (tmp / "groundtruth.txt").write_text("# timestamp tx ty tz qx qy qz qw (T_wc, metres)\n" + "\n".join(rows_gt) + "\n")
    (tmp / "gt" / "boxes.jsonl").write_text("\n".join(rows_b) + "\n")
    os.rename(tmp, out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=5000)
    ap.add_argument("--every", type=int, default=500, help="frames per reported block")
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--lap", type=int, default=600, help="frames of one lap of the looped path")
    ap.add_argument("--work", default=None)
    ap.add_argument("--set", action="append", default=[], help="config override KEY=VALUE (repeatable)")
    args = ap.parse_args()
    work = Path(args.work or tempfile.mkdtemp(prefix="bench_soak_"))
    lap = work / f"lap{args.lap}_{args.width}x{args.height}"
    if not lap.exists():
        write_sequence(SyntheticSequence(preset="multi", frames=args.lap, seed=0, width=args.width,
                                         height=args.height), lap, progress=False)
    scene = work / f"looped{args.frames}_{lap.name}"
    if not scene.exists():
        write_looped(lap, scene, args.frames)
    config = load_run_config(overrides=["detection.detector=simulated", "output.progress=false",
                                        "slam.pose_source=ground_truth", *args.set])
    blocks: list[dict] = []
    state = {"t": time.perf_counter(), "times": []}

    def on_frame(pipe, frame, result, processed):
        now = time.perf_counter()
        state["times"].append(now - state["t"])
        state["t"] = now
        if (frame.index + 1) % args.every == 0:
            b = {"frames": frame.index + 1, "rss_mib": round(rss_mib(), 1),
                 "peak_rss_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
                 "surfels": len(pipe.slam.map), "ms_per_frame": round(1e3 * float(np.mean(state["times"])), 1)}
            state["times"] = []
            blocks.append(b)
            print(json.dumps(b), flush=True)

    run(str(scene), work / "run", config, on_frame=on_frame, overwrite=True)
    half = len(blocks) // 2
    if len(blocks) >= 4:
        # "after saturation": the second half of the run
        a, b = blocks[half], blocks[-1]
        per_1000 = (b["rss_mib"] / a["rss_mib"] - 1) * 1000 / max(1, b["frames"] - a["frames"])
        print(json.dumps({"rss_growth_pct_per_1000_frames_second_half": round(100 * per_1000, 2),
                          "ms_per_frame_last_over_middle": round(b["ms_per_frame"] / a["ms_per_frame"], 3),
                          "frames": args.frames, "lap": args.lap, "overrides": args.set,
                          "machine": "2-core shared CPU, loaded"}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
