"""Per-stage milliseconds of ``SurfelSLAM.step`` on a TUM folder, default configuration and with
each given override, one variant after the other in one process (same frames, decoded before
timing), so that what each per-frame stage costs can be read as a difference in the same run.

    PYTHONPATH=$PWD .venv/bin/python bench/bench_slam_stages.py [--data DIR] [--start S] [--frames N] [--threads 2]
        [--variant "slam.tracking.rotation_prealign=false" ...]

A variant is one or more ``key=value`` overrides separated by spaces. Prints per variant the
frames/s, ms per frame, the mean ms of each stage over all frames, and the ATE (mm).
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import surfels  # noqa: F401  (sets how OpenMP threads wait before torch loads)
import torch

from bench.bench_slam import DEFAULT_TUM, read_tum, run_surfels
from objectfusion.config import RunConfig
from objectfusion.config.yaml_io import load
from surfels.evaluation import ate_rmse


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_TUM)
    ap.add_argument("--start", type=int, default=0, help="first frame (0-based), e.g. 100 to check on frames not tuned on")
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--variant", action="append", default=[])
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    frames, K, (gt_t, gt_T) = read_tum(args.data, args.frames, args.start)
    print(f"machine: {platform.machine()}, torch threads {args.threads}; {len(frames)} frames of {args.data} from frame {args.start}")
    for variant in [""] + args.variant:
        cfg = load(RunConfig, [], variant.split()).slam
        t0 = time.perf_counter()
        ts, poses, elapsed, extra = run_surfels(frames, K, cfg)
        ate = 1e3 * ate_rmse(ts, poses, gt_t, gt_T)["ate_rmse_m"]
        stages = ", ".join(f"{k[3:]} {v:.1f}" for k, v in extra["ms_per_stage"].items())
        print(f"{variant or 'default'}: {len(frames) / elapsed:.2f} frames/s, {1e3 * elapsed / len(frames):.1f} ms/frame "
              f"({stages}); ATE {ate:.2f} mm; wall {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
