"""Soak benchmark (#14 target): a long run with detection on stays bounded.

    python bench/bench_soak.py --frames 5000 --every 500

Writes a synthetic ``multi`` scene of N frames (simulated detector, ground-truth boxes), runs the
whole pipeline on it through ``objectfusion.run.run`` (checkpoints included), and reports per
block of ``--every`` frames: resident memory (current and peak, MiB), surfel count and the mean
per-frame time. Targets: after the map saturates, RSS grows < 5 % per 1,000 frames and the
per-frame time does not grow with the run length (compare the last block to the first after
saturation). Timings are ratios on the same machine within one run.
"""

from __future__ import annotations

import argparse
import json
import resource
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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=5000)
    ap.add_argument("--every", type=int, default=500, help="frames per reported block")
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--work", default=None)
    args = ap.parse_args()
    work = Path(args.work or tempfile.mkdtemp(prefix="bench_soak_"))
    scene = work / "scene"
    if not scene.exists():
        write_sequence(SyntheticSequence(preset="multi", frames=args.frames, seed=0, width=args.width,
                                         height=args.height), scene, progress=False)
    config = load_run_config(overrides=["detection.detector=simulated", "output.progress=false",
                                        "slam.pose_source=ground_truth"])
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
                          "frames": args.frames, "machine": "2-core shared CPU, loaded"}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
