"""Frame-to-model tracking on noisy synthetic frames at their own resolution (a known limitation).

Runs ``SurfelSLAM`` over the first frames of a synthetic preset rendered with the sensor noise
model at WIDTHxHEIGHT, and prints, per frame, the error of the estimated camera position relative
to frame 0 against the ground truth (mm), then its maximum and mean. Extra ``--set`` overrides go
to the run configuration, e.g. ``--set slam.tracking.icp_weight=1``. 640x480 frames are averaged
2x2 before tracking (``slam.tracking.max_track_width``); 320x240 frames are tracked as they are,
with the full depth noise of every pixel.

    PYTHONPATH=$PWD .venv/bin/python bench/bench_noisy_tracking.py [--preset single] [--frames 14]
        [--width 320 --height 240] [--seed 1] [--no-noise] [--set key=value ...]
"""

from __future__ import annotations

import argparse
import platform

import numpy as np

import surfels  # noqa: F401  (sets how OpenMP threads wait before torch loads)
import torch

from objectfusion.config import RunConfig
from objectfusion.config.yaml_io import load
from objectfusion.synthetic.sequence import SyntheticSequence
from surfels.slam import SurfelSLAM


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--preset", default="single")
    ap.add_argument("--frames", type=int, default=14)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--no-noise", action="store_true")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    seq = SyntheticSequence(preset=args.preset, frames=args.frames, seed=args.seed, noise=not args.no_noise,
                            width=args.width, height=args.height)
    slam = SurfelSLAM(load(RunConfig, [], args.set).slam, seq.intrinsics)
    T0_gt_inv = np.linalg.inv(seq.pose(0))
    errors, moved, failures = [], [], 0
    for i in range(args.frames):
        result = slam.step(seq[i])
        failures += not result.tracking_ok
        est = np.linalg.inv(slam.trajectory()[1][0]) @ result.pose  # relative to frame 0 (T_c0 c)
        gt = T0_gt_inv @ seq.pose(i)
        errors.append(1e3 * float(np.linalg.norm(est[:3, 3] - gt[:3, 3])))
        moved.append((1e3 * float(np.linalg.norm(est[:3, 3])), 1e3 * float(np.linalg.norm(gt[:3, 3]))))
    print(f"machine: {platform.machine()}, torch threads {args.threads}; {args.preset} seed {args.seed}, "
          f"{args.width}x{args.height}, noise {'off' if args.no_noise else 'on'}, overrides {args.set or 'none'}")
    for i, (e, (m_est, m_gt)) in enumerate(zip(errors, moved)):
        print(f"frame {i:3d}: estimate moved {m_est:6.1f} mm, camera moved {m_gt:6.1f} mm, error {e:5.1f} mm")
    print(f"position error vs frame 0: max {max(errors):.1f} mm, mean {np.mean(errors):.1f} mm; failures {failures}")


if __name__ == "__main__":
    main()
