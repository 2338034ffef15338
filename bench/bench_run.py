"""Throughput of what the user runs (issue 15): ``objectfusion run`` against the engine's own loop.

Methods, each in its own child process (fresh thread pools and memory), on the same TUM frames,
repeated in interleaved rounds so that a load change on the shared machine hits every method:

- ``engine``: the engine benchmark's loop (``bench_slam.py`` ``surfels``): ``SurfelSLAM.step`` over
  frames decoded before timing, torch threads ``--threads``.
- ``open3d``: Open3D's dense SLAM (``bench_slam.py`` ``open3d``), the speed reference of issue 3.
- ``run_none``: ``objectfusion.run.run`` with ``--detector none`` (reading, SLAM, trajectory,
  map file): frames/s of its loop (``summary.json`` ``fps``) and of its wall time.
- ``cli_none``: ``python -m objectfusion run DATA --detector none`` as a subprocess: frames / wall
  time including interpreter start-up and imports.
- ``run_default`` / ``run_default_sync``: ``run`` with the default detector (NanoDet), with the
  configured default scheduling and with ``detection.asynchronous=false``.

A method may carry its own OpenMP environment, ``METHOD@KEY=VALUE[@KEY=VALUE...]`` (e.g.
``engine@GOMP_SPINCOUNT=1000``, ``run_none@OMP_WAIT_POLICY=ACTIVE``): its child process starts
without the ``GOMP_SPINCOUNT`` / ``OMP_WAIT_POLICY`` of this process and with the given variables
(``OMP_NUM_THREADS`` there also sets the torch threads of ``engine`` / ``open3d``, instead of ``--threads``)
(libgomp reads them when torch loads, so only a fresh process can compare wait policies in one
run; give at least one of the two, else the module's default applies). Ratios are computed
between the plain method names.

Prints per round the frames/s and the ratios of the issue's targets (run_none / engine,
run_default / run_none, engine / open3d, run_default / open3d), then the median and the min-max
spread of each ratio over the rounds, and for each run the per-stage milliseconds of its
``summary.json``. Extra ``--set`` overrides go to every run method.

    .venv/bin/python bench/bench_run.py [--data DIR] [--frames N] [--rounds 2]
        [--methods engine,run_none,cli_none,run_default,run_default_sync,open3d,engine@GOMP_SPINCOUNT=1000] [--threads 2]
        [--set key=value ...] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# This checkout's packages, not an installed copy's (the venv may hold another worktree's).
sys.path.insert(0, str(REPO))

# Every method under the same OpenMP waiting (children and the CLI subprocess inherit it): the one
# ``import surfels`` / ``import objectfusion`` sets for runs (surfels/omp_wait.py), so the ratios
# compare the run plumbing, not two wait policies. OMP_WAIT_POLICY / GOMP_SPINCOUNT in the
# environment override it for every method (how the default was chosen).
from surfels.omp_wait import bound_openmp_spinning  # noqa: E402

bound_openmp_spinning()
DEFAULT_TUM = REPO.parent / "shared" / "data" / "tum_fr1_xyz_250"

RATIOS = (  # (name, numerator, denominator, target)
    ("run_none / engine", "run_none", "engine", 0.95),
    ("cli_none (wall) / engine", "cli_none", "engine", None),
    ("run_default / run_none", "run_default", "run_none", 0.9),
    ("run_default_sync / run_none", "run_default_sync", "run_none", None),
    ("engine / open3d", "engine", "open3d", 2.0),
    ("run_default / open3d", "run_default", "open3d", 1.5),
)


def _frames(data: Path, n: int | None):
    from objectfusion.datasets import DatasetConfig, open_dataset

    ds = open_dataset(data, DatasetConfig(max_frames=n))
    t0 = time.perf_counter()
    frames = [f for f in ds]
    read_ms = (time.perf_counter() - t0) * 1e3 / max(1, len(frames))
    for f in frames:
        f.gt_pose = None  # the engine under test must not see the ground truth
    return frames, ds.intrinsics, read_ms


def _engine(args) -> dict:
    from surfels.config import SLAMConfig
    from surfels.slam import SurfelSLAM

    frames, K, read_ms = _frames(Path(args.data), args.frames)
    slam = SurfelSLAM(SLAMConfig(), K)
    t0 = time.perf_counter()
    for f in frames:
        slam.step(f)
    elapsed = time.perf_counter() - t0
    return {"frames": len(frames), "fps": len(frames) / elapsed, "read_ms_inline": read_ms}


def _open3d(args) -> dict:
    sys.path.insert(0, str(REPO / "bench"))
    from bench_slam import run_open3d
    import open3d as o3d

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    frames, K, _ = _frames(Path(args.data), args.frames)
    _, _, elapsed, extra = run_open3d(frames, K)
    return {"frames": len(frames), "fps": len(frames) / elapsed, "failures": extra["failures"]}


def _run(args, detector: str, extra_sets: list[str]) -> dict:
    from objectfusion.config import load_run_config
    from objectfusion.run import run

    sets = [f"detection.detector={detector}", "output.progress=false", *(args.set or []), *extra_sets]
    if args.frames:
        sets.append(f"dataset.max_frames={args.frames}")
    config = load_run_config([], sets)
    with tempfile.TemporaryDirectory(prefix="bench_run_") as out:
        t0 = time.perf_counter()
        result = run(args.data, Path(out) / "run", config)
        wall = time.perf_counter() - t0
    s = result.summary
    row = {"frames": s["frames"], "fps": s["fps"], "fps_wall": s["frames"] / wall,
           "timings_ms": s.get("timings_ms", {}), "processed_frames": s.get("processed_frames", 0)}
    for key in ("stages_ms", "wall_seconds", "threads"):
        if key in s:
            row[key] = s[key]
    if detector != "none":
        row["objects"] = sorted(f"{o['class_name']}#{o['id']}" for o in result.pipeline.objects())
    return row


def _cli(args) -> dict:
    with tempfile.TemporaryDirectory(prefix="bench_cli_") as out:
        cmd = [sys.executable, "-m", "objectfusion", "run", args.data, "--out", str(Path(out) / "run"),
               "--detector", "none", "-q"]
        if args.frames:
            cmd += ["--frames", str(args.frames)]
        for s in args.set or []:
            cmd += ["--set", s]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, cwd=REPO, stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
        summary = json.loads((Path(out) / "run" / "summary.json").read_text())
    return {"frames": summary["frames"], "fps": summary["frames"] / wall, "fps_loop": summary["fps"],
            "wall_s": wall}


_OMP_VARS = ("GOMP_SPINCOUNT", "OMP_WAIT_POLICY")


def _method_env(spec: str) -> tuple[str, dict[str, str] | None]:
    """(method, environment of its child or None = this process's) of ``METHOD[@KEY=VALUE...]``."""
    name, *pairs = spec.split("@")
    if not pairs:
        return name, None
    env = {k: v for k, v in os.environ.items() if k not in _OMP_VARS}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise SystemExit(f"bench_run: method {spec!r}: expected METHOD@KEY=VALUE")
        env[key] = value
    return name, env


def _child(method: str, args, queue, threads: int) -> None:
    try:
        import torch

        if method in ("engine", "open3d"):
            torch.set_num_threads(threads)  # as bench_slam.py; run methods set theirs from config
        if method == "engine":
            row = _engine(args)
        elif method == "open3d":
            row = _open3d(args)
        elif method == "run_none":
            row = _run(args, "none", [])
        elif method == "run_default":
            row = _run(args, "nanodet", [])
        elif method == "run_default_sync":
            row = _run(args, "nanodet", ["detection.asynchronous=false"])
        elif method == "cli_none":
            row = _cli(args)
        else:
            raise ValueError(f"unknown method {method!r}")
        queue.put({"method": method, "omp": {k: os.environ.get(k) for k in _OMP_VARS}, **row})
    except BaseException as e:  # reported as a row, so one broken method does not hide the others
        queue.put({"method": method, "error": f"{type(e).__name__}: {e}"})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=str(DEFAULT_TUM))
    ap.add_argument("--frames", type=int, default=None, help="frames per method (default: all)")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--methods", default="engine,run_none,cli_none,run_default,run_default_sync,open3d")
    ap.add_argument("--threads", type=int, default=2, help="torch threads of engine/open3d (as bench_slam.py)")
    ap.add_argument("--set", action="append", metavar="KEY=VALUE", help="config override of the run methods")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    methods = args.methods.split(",")
    ctx = mp.get_context("spawn")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPU cores (shared, loaded: "
          f"load average {os.getloadavg()[0]:.1f} at start); OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY')} "
          f"GOMP_SPINCOUNT={os.environ.get('GOMP_SPINCOUNT')}")
    rounds = []
    for r in range(args.rounds):
        rows = {}
        for method in methods:
            q = ctx.Queue()
            name, env = _method_env(method)
            # OMP_NUM_THREADS in a method's own environment sets the engine's / Open3D's torch threads
            threads = int(env["OMP_NUM_THREADS"]) if env and "OMP_NUM_THREADS" in env and method != name else args.threads
            p = ctx.Process(target=_child, args=(name, args, q, threads))
            # The spawned child inherits the environment at start and loads torch (so libgomp
            # reads it) while it imports this module, before _child runs.
            saved = dict(os.environ)
            if env is not None:
                os.environ.clear()
                os.environ.update(env)
            try:
                p.start()
            finally:
                os.environ.clear()
                os.environ.update(saved)
            row = q.get()
            p.join()
            row["method"] = method
            rows[method] = row
            print(f"round {r + 1} {json.dumps(row)}", flush=True)
        rounds.append(rows)
        for name, a, b, target in RATIOS:
            if a in rows and b in rows and "fps" in rows[a] and "fps" in rows[b]:
                print(f"round {r + 1} ratio {name}: {rows[a]['fps'] / rows[b]['fps']:.3f}"
                      + (f" (target >= {target})" if target else ""), flush=True)
    print(f"\nratios over {args.rounds} rounds (median, min-max), load average at end "
          f"{os.getloadavg()[0]:.1f}:")
    for name, a, b, target in RATIOS:
        vals = [rows[a]["fps"] / rows[b]["fps"] for rows in rounds
                if a in rows and b in rows and "fps" in rows[a] and "fps" in rows[b]]
        if vals:
            print(f"  {name}: {statistics.median(vals):.3f} ({min(vals):.3f}-{max(vals):.3f})"
                  + (f", target >= {target}" if target else ""))
    for m in methods:
        vals = [rows[m]["fps"] for rows in rounds if "fps" in rows.get(m, {})]
        if vals:
            print(f"  {m}: frames/s median {statistics.median(vals):.2f} ({min(vals):.2f}-{max(vals):.2f})")
    if args.json:
        Path(args.json).write_text(json.dumps(rounds, indent=1))


if __name__ == "__main__":
    main()
