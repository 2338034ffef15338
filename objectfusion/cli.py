"""The ``objectfusion`` command line.

Each subcommand is a small function that parses its own options and calls into the library;
nothing here computes anything itself.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from objectfusion.configuration import ConfigError
from objectfusion.datasets import DatasetConfig, DatasetError, open_dataset


def _cmd_synth(args: argparse.Namespace) -> int:
    from objectfusion.synthetic import PRESETS, SyntheticSequence, write_sequence

    if args.scene not in PRESETS:
        raise SystemExit(f"objectfusion synth: unknown scene {args.scene!r}; known: {', '.join(sorted(PRESETS))}")
    kwargs = {"preset": args.scene, "seed": args.seed, "noise": not args.no_noise}
    if args.frames is not None:
        kwargs["frames"] = args.frames
    seq = SyntheticSequence(**kwargs)
    write_sequence(seq, Path(args.out), progress=not args.quiet)
    print(f"wrote {len(seq)} frames of scene {args.scene!r} (seed {args.seed}) to {args.out}")
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    config = DatasetConfig(intrinsics=args.intrinsics)
    ds = open_dataset(args.dataset, config)
    info = ds.describe()
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    intr = info["intrinsics"]
    print(f"dataset      {info['path']}")
    print(f"layout       {info['layout']}")
    print(f"frames       {info['frames']}  ({info['duration_s']:.2f} s)")
    print(f"resolution   {info['resolution']}")
    print(f"intrinsics   fx={intr['fx']} fy={intr['fy']} cx={intr['cx']} cy={intr['cy']}  ({info['intrinsics_source']})")
    print(f"depth scale  {info['depth_scale']} per metre")
    gt = info["ground_truth_poses"]
    print(f"ground truth {'yes' if gt else 'no'} ({gt} of {info['frames']} frames have a pose)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="objectfusion",
        description="Dense RGB-D surfel SLAM with object detection and semantic segmentation (ObjectFusion).",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("synth", help="generate a synthetic RGB-D sequence with ground truth",
                       description="Render a procedural indoor scene with ground-truth poses, masks and boxes, "
                                   "written in the TUM layout plus label folders.")
    p.add_argument("out", help="output folder")
    p.add_argument("--scene", default="multi", help="preset: single, multi (default), occlusion, moving")
    p.add_argument("--frames", type=int, default=None, help="number of frames (default: the preset's)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--no-noise", action="store_true", help="write exact depth (no sensor noise model)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_synth)

    p = sub.add_parser("info", help="describe a dataset", description="Print a dataset's layout, frames, "
                                                                       "resolution, intrinsics and ground truth.")
    p.add_argument("dataset", help="dataset folder or synthetic:NAME")
    p.add_argument("--intrinsics", default=None, help="JSON intrinsics file overriding the dataset's")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_cmd_info)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(message)s")
    try:
        return int(args.func(args) or 0)
    except (DatasetError, ConfigError) as exc:
        print(f"objectfusion {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
