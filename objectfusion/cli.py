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

from objectfusion.config.yaml_io import ConfigError
from objectfusion.datasets import DatasetConfig, DatasetError, open_dataset
from objectfusion.run_folder.read import RunFolderError


def _cmd_synth(args: argparse.Namespace) -> int:
    from objectfusion.synthetic import PRESETS, SyntheticSequence, write_sequence
    from objectfusion.synthetic_eval import EVAL_SCENES, EVAL_SEEDS, EvalSequence

    evaluation = {f"eval-{k}": k for k in EVAL_SCENES}  # the evaluation-only generator's scenes
    if args.scene not in PRESETS and args.scene not in evaluation:
        raise SystemExit(f"objectfusion synth: unknown scene {args.scene!r}; known: {', '.join(sorted(PRESETS) + sorted(evaluation))}")
    seed = args.seed if args.seed is not None else (EVAL_SEEDS.start if args.scene in evaluation else 0)
    kwargs = {"seed": seed, "noise": not args.no_noise}
    if args.frames is not None:
        kwargs["frames"] = args.frames
    try:
        seq = EvalSequence(evaluation[args.scene], **kwargs) if args.scene in evaluation else SyntheticSequence(args.scene, **kwargs)
    except ValueError as e:
        raise SystemExit(f"objectfusion synth: {e}") from None
    write_sequence(seq, Path(args.out), progress=not args.quiet)
    print(f"wrote {len(seq)} frames of scene {args.scene!r} (seed {seed}) to {args.out}")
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
    for name, topic in info.get("topics", {}).items():
        print(f"topic        {name}: {topic or '-'}")
    return 0


def _load_config(args: argparse.Namespace):
    from objectfusion.config import load_run_config

    overrides = list(args.set or [])
    if getattr(args, "detector", None):
        overrides.append(f"detection.detector={args.detector}")
    if getattr(args, "frames", None) is not None:
        overrides.append(f"dataset.max_frames={args.frames}")
    if getattr(args, "intrinsics", None):
        overrides.append(f"dataset.intrinsics={args.intrinsics}")
    if getattr(args, "quiet", False):
        overrides.append("output.progress=false")
    return load_run_config(args.config or [], overrides)


def _cmd_run(args: argparse.Namespace) -> int:
    from objectfusion.run import run

    config = _load_config(args)
    on_frame = None
    if args.view:
        from objectfusion.viewer import LiveView

        live = LiveView(host=args.host, port=args.port)
        on_frame = live.on_frame
    result = run(args.dataset, args.out, config, on_frame=on_frame, resume=args.resume, overwrite=args.overwrite)
    s = result.summary
    if result.pipeline is None:
        print(f"{args.out}: the run is already complete ({s.get('frames', '?')} frames); nothing to resume")
        return 0
    print(f"{s['frames']} frames in {s['seconds']:.1f} s ({s['fps']:.1f} frames/s), "
          f"{s['tracking_failures']} tracking failures, {s['surfels']} surfels -> {args.out}")
    if s.get("status") == "interrupted":
        from objectfusion.run.stop_signals import exit_code_for

        print(f"interrupted ({s['reason']}) after frame {s['last_frame']}; everything done so far is saved. "
              f"Continue with: objectfusion run {args.dataset} --out {args.out} --resume", file=sys.stderr)
        return exit_code_for(s["reason"])
    return 0


def _cmd_batch(args: argparse.Namespace) -> int:
    from objectfusion.batch.driver import run_batch
    from objectfusion.batch.report import REPORT_CSV, REPORT_HTML

    if args.workers < 1:
        raise SystemExit(f"objectfusion batch: --workers must be >= 1, got {args.workers}")
    pool = None
    if not args.ray:
        from objectfusion.batch.local_pool import WorkerPool

        # Start the workers first: their imports overlap loading the config here.
        pool = WorkerPool(args.workers)
    try:
        config = _load_config(args)
        result = run_batch(args.specs, args.out, config, workers=args.workers, ray=args.ray,
                           progress=not args.quiet, pool=pool)
    finally:
        if pool is not None:
            pool.close()
    done = len(result.rows) - len(result.failed)
    print(f"{done} of {len(result.rows)} recordings complete ({len(result.skipped)} already were), "
          f"report: {Path(args.out) / REPORT_HTML} and {REPORT_CSV}")
    for row in result.failed:
        print(f"failed: {row['name']} ({row['spec']}): {row['error']}", file=sys.stderr)
    return 1 if result.failed else 0


def _cmd_eval_ate(args: argparse.Namespace) -> int:
    from surfels.evaluation import evaluate_trajectories

    try:
        metrics = evaluate_trajectories(args.est, args.gt)
    except (OSError, ValueError) as exc:
        raise DatasetError(str(exc)) from None
    if args.json:
        print(json.dumps(metrics, indent=2))
    else:
        print(f"ATE RMSE {metrics['ate_rmse_m']:.4f} m  RPE {metrics['rpe_trans_rmse_m']:.4f} m / "
              f"{metrics['rpe_rot_rmse_deg']:.3f} deg  ({metrics['pairs']} pose pairs)")
    return 0


def _cmd_eval_run(args: argparse.Namespace) -> int:
    from objectfusion.evaluation import dumps, evaluate_run, format_report

    metrics = evaluate_run(args.dir, args.gt, grabcut=not args.no_grabcut)
    print(dumps(metrics) if args.json else format_report(metrics))
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from objectfusion.demo import run_demo

    metrics = run_demo(Path(args.out), frames=args.frames, seed=args.seed, quiet=args.json)
    if args.json:
        from objectfusion.evaluation import dumps

        print(dumps(metrics))
    return 0


def _cmd_view(args: argparse.Namespace) -> int:
    from objectfusion.viewer import serve

    try:
        serve(args.dir, host=args.host, port=args.port)
    except KeyboardInterrupt:
        pass
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from objectfusion.export import ExportError, export_run

    try:
        files = export_run(args.dir, args.format, args.out, up_from=args.up_from, up_axis=args.up,
                           boxes=args.boxes, with_points=args.with_points, with_objects=args.with_objects,
                           force=args.force)
    except ExportError as exc:
        print(f"objectfusion export: error: {exc}", file=sys.stderr)
        return 2
    for path in files:
        print(path)
    return 0


def _add_run_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", action="append", metavar="FILE", help="YAML config file (repeatable; later wins)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override one config key with a dotted path, e.g. slam.tracking.icp_weight=10 (repeatable)")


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
    p.add_argument("--scene", default="multi", help="preset: single, multi (default), occlusion, moving, walking; or a scene "
                                                   "of the evaluation-only generator: eval-orbit, eval-walkby")
    p.add_argument("--frames", type=int, default=None, help="number of frames (default: the preset's)")
    p.add_argument("--seed", type=int, default=None, help="random seed (default 0; eval-* scenes take seeds 9000-9999, default 9000)")
    p.add_argument("--no-noise", action="store_true", help="write exact depth (no sensor noise model)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_synth)

    p = sub.add_parser("info", help="describe a dataset", description="Print a dataset's layout, frames, "
                                                                       "resolution, intrinsics and ground truth "
                                                                       "(and a bag's topics).")
    p.add_argument("dataset", help="dataset folder, ROS bag or synthetic:NAME")
    p.add_argument("--intrinsics", default=None, help="JSON intrinsics file overriding the dataset's")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_cmd_info)

    p = sub.add_parser("run", help="run SLAM, detection, target fusion and labelling on a dataset",
                       description="Track and map a dataset, detect and fuse objects, label the map, and write "
                                   "trajectory.txt, map.surfels, summary.json, config.yaml, detections.jsonl, "
                                   "objects.json and segmentation/ to the output folder. Ctrl-C (SIGINT) or "
                                   "SIGTERM stops after the frame in flight and saves everything done (exit "
                                   "130 / 143; a second Ctrl-C exits at once); --resume continues. Exit 2: "
                                   "bad input (dataset, config, output folder).")
    p.add_argument("dataset", help="dataset folder, ROS bag or synthetic:NAME")
    p.add_argument("--out", required=True, help="output folder")
    _add_run_options(p)
    p.add_argument("--detector", default=None,
                   help="nanodet (default), ssd, torchvision, replay:FILE, simulated (folders written by synth), none")
    p.add_argument("--frames", type=int, default=None, help="process at most N frames")
    p.add_argument("--intrinsics", default=None, help="JSON intrinsics file overriding the dataset's")
    p.add_argument("--view", action="store_true", help="show the map growing in the web viewer")
    p.add_argument("--host", default="127.0.0.1", help="viewer address with --view (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8080, help="viewer port with --view (default 8080)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its latest checkpoint (same dataset and config); "
                        "a folder without a run starts fresh")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the run in --out (removes only the files a run writes)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("batch", help="run many recordings in parallel (local workers or Ray) with one report",
                       description="Run every recording (dataset folders, ROS bags, synthetic:NAME, or text files "
                                   "listing them one per line) into its own run folder under --out, on local worker "
                                   "processes or Ray, and write report.csv and report.html. Recordings already "
                                   "complete are skipped; a failing recording is reported and the others go on. "
                                   "Exit status 1 when any recording failed.")
    p.add_argument("specs", nargs="+", metavar="SPEC", help="dataset folder, ROS bag, synthetic:NAME, or a .txt/.list file of them")
    p.add_argument("--out", required=True, help="output folder (one run folder per recording, plus the report)")
    p.add_argument("--workers", type=int, default=1, help="local worker processes at once (default 1)")
    p.add_argument("--ray", default=None, metavar="auto|ADDRESS",
                   help="run on Ray: 'auto' starts a local Ray instance, ADDRESS joins a cluster (pip install 'objectfusion[ray]')")
    _add_run_options(p)
    p.add_argument("--detector", default=None, help="detector for every recording (as for run)")
    p.add_argument("--frames", type=int, default=None, help="process at most N frames of each recording")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_batch)

    p = sub.add_parser("eval", help="evaluate trajectories and runs against ground truth")
    esub = p.add_subparsers(dest="eval_command", required=True, metavar="WHAT")
    q = esub.add_parser("ate", help="ATE and RPE of a TUM trajectory against another",
                        description="ATE RMSE after SE(3) Umeyama alignment on time-associated poses (20 ms), "
                                    "and RPE over consecutive poses, as the TUM benchmark defines them.")
    q.add_argument("est", help="estimated trajectory (TUM format)")
    q.add_argument("gt", help="ground-truth trajectory (TUM format)")
    q.add_argument("--json", action="store_true", help="print JSON (ate_rmse_m, rpe_trans_rmse_m, rpe_rot_rmse_deg, pairs)")
    q.set_defaults(func=_cmd_eval_ate)
    q = esub.add_parser("run", help="tracking, detection and segmentation metrics of a run folder",
                        description="ATE, detection precision/recall/F at IoU 0.7 (raw and fused) and segmentation "
                                    "metrics (global, active, GrabCut baseline) of a run against the ground truth.")
    q.add_argument("dir", help="run folder written by objectfusion run")
    q.add_argument("--gt", required=True, help="dataset with ground truth (a folder written by synth, or synthetic:NAME)")
    q.add_argument("--json", action="store_true", help="print JSON")
    q.add_argument("--no-grabcut", action="store_true", help="skip the GrabCut baseline (slow)")
    q.set_defaults(func=_cmd_eval_run)

    p = sub.add_parser("view", help="browse a run folder in the web viewer (viser)",
                       description="Serve the run's surfel map, objects, trajectory and per-frame detections and "
                                   "segmentation in a browser. Binds to 127.0.0.1 unless --host says otherwise.")
    p.add_argument("dir", help="run folder written by objectfusion run")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8080, help="port (default 8080)")
    p.set_defaults(func=_cmd_view)

    p = sub.add_parser("export", help="export the labelled map as meshes and a labelled point cloud",
                       description="Mesh the surfels (Poisson with the surfel normals, density- and distance-trimmed) "
                                   "and write a scene with per-vertex colour, class and instance ids and one node per "
                                   "object. --out FILE.FORMAT writes that file only (side files with --with-points / "
                                   "--with-objects); --out FOLDER writes scene.FORMAT, objects.json, surfels.ply and, "
                                   "for ply/obj, objects/<class>_<id>.FORMAT. Existing files are never replaced "
                                   "without --force.")
    p.add_argument("dir", help="run folder written by objectfusion run")
    p.add_argument("--format", required=True, choices=["ply", "glb", "obj", "usd", "usda", "usdz"],
                   help="file format: ply, glb (glTF binary), obj, or USD (usd crate, usda text, usdz package; "
                        "needs the optional extra objectfusion[usd])")
    p.add_argument("--out", required=True, help="output folder, or a file path ending in .FORMAT")
    p.add_argument("--with-points", nargs="?", const=True, default=None, metavar="FILE",
                   help="also write the labelled surfel point cloud (PLY); default file <stem>_surfels.ply beside --out")
    p.add_argument("--with-objects", nargs="?", const=True, default=None, metavar="FILE",
                   help="also write objects.json (object records in the export frame); default <stem>_objects.json")
    p.add_argument("--up", choices=["y", "z"], default=None,
                   help="up axis of ply / obj / usd files (default z); glb is always +Y up (glTF)")
    p.add_argument("--up-from", choices=["auto", "ground_truth", "plane", "camera", "none"], default="auto",
                   help="where up comes from: auto (the dataset's ground-truth world when it has a known up axis, "
                        "else the map's dominant horizontal plane, else the first camera), ground_truth, plane, "
                        "camera (first camera's -y), none (keep the map frame)")
    p.add_argument("--boxes", action="store_true", help="add each object's oriented 3D box as a wireframe node (glb, usd*)")
    p.add_argument("--force", action="store_true", help="replace files that already exist")
    p.set_defaults(func=_cmd_export)

    p = sub.add_parser("demo", help="the whole pipeline on the embedded synthetic scene, with metrics",
                       description="Generate the default synthetic scene (multi-object preset), run the pipeline with "
                                   "the simulated detector, and print tracking, detection and segmentation metrics.")
    p.add_argument("--out", default="objectfusion_demo", help="output folder (default ./objectfusion_demo)")
    p.add_argument("--frames", type=int, default=300, help="frames to generate (default 300)")
    p.add_argument("--seed", type=int, default=0, help="scene seed (default 0)")
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    p.set_defaults(func=_cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(message)s")
    try:
        return int(args.func(args) or 0)
    except (DatasetError, ConfigError, RunFolderError) as exc:
        print(f"objectfusion {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        # Ctrl-C outside a run's frame loop (e.g. while a model loads): nothing to save yet.
        print(f"objectfusion {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
