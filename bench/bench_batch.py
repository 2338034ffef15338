"""Batch benchmark: the three targets of issue #16, on generated recordings.

1. Speed: 4 short synthetic recordings (the presets single, multi, occlusion, moving, written by
   ``objectfusion synth``, run with the simulated detector) one after another as 4
   ``objectfusion run`` commands (what a user does without batch), and as ``objectfusion batch
   --workers 2``. Also the 4 runs one after another inside one process (no per-run start-up) for
   reference. Prints wall seconds and the ratios batch / sequential.
2. Ray: the same batch through ``--ray auto`` (a local Ray instance); per recording, the ATE and
   the objects (class and surfel count) against the local batch.
3. Isolation: a batch of three where one recording has a depth image deleted; which complete,
   and what the report says about the broken one.

    .venv/bin/python bench/bench_batch.py [--frames 30] [--work DIR] [--skip-ray] [--only-speed]

Timings are wall-clock on whatever machine runs it (say which, and how loaded); only the ratios
measured in the same run mean anything.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PRESETS = ("single", "multi", "occlusion", "moving")


def objectfusion(*args: str) -> float:
    """Run ``python -m objectfusion ARGS`` from the repository; returns wall seconds."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "objectfusion", *args], cwd=REPO, capture_output=True, text=True)
    if proc.returncode not in (0, 1):
        raise SystemExit(f"objectfusion {' '.join(args)} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return time.perf_counter() - t0


def rows(out: Path) -> dict[str, dict]:
    return {r["name"]: r for r in csv.DictReader((out / "report.csv").open())}


def objects(run_dir: Path) -> list[tuple]:
    path = run_dir / "objects.json"
    if not path.is_file():
        return []
    return sorted((o["class_name"], o["n_surfels"]) for o in json.loads(path.read_text())["objects"])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=30, help="frames per recording (default 30)")
    ap.add_argument("--work", default=None, help="working folder (default: a temporary one, removed)")
    ap.add_argument("--skip-ray", action="store_true", help="skip the Ray comparison")
    ap.add_argument("--only-speed", action="store_true", help="only part 1 (the timings)")
    args = ap.parse_args()
    work = Path(args.work or tempfile.mkdtemp(prefix="bench_batch_"))
    work.mkdir(parents=True, exist_ok=True)
    print(f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} cores, load average "
          f"{os.getloadavg()[0]:.1f}; python {platform.python_version()}")
    data = work / "data"
    specs = []
    for i, preset in enumerate(PRESETS):
        folder = data / preset
        if not (folder / "associations.txt").is_file():
            objectfusion("synth", str(folder), "--scene", preset, "--frames", str(args.frames), "--seed", str(i), "-q")
        specs.append(str(folder))
    common = ["--detector", "simulated", "-q"]

    # 1. Speed.
    seq_cli = 0.0
    for s in specs:
        out = work / "seq" / Path(s).name
        shutil.rmtree(out, ignore_errors=True)
        seq_cli += objectfusion("run", s, "--out", str(out), *common)
    shutil.rmtree(work / "seq_inproc", ignore_errors=True)
    code = ("import sys, time; from objectfusion.config import load_run_config; from objectfusion.run import run; "
            "c = load_run_config([], ['detection.detector=simulated', 'output.progress=false']); t = time.perf_counter(); "
            f"[run(s, '{work}/seq_inproc/' + s.rsplit('/', 1)[-1], c) for s in {specs!r}]; "
            "print(time.perf_counter() - t)")
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True)
    seq_inproc = float(proc.stdout.strip().splitlines()[-1])
    shutil.rmtree(work / "local", ignore_errors=True)
    par = objectfusion("batch", *specs, "--out", str(work / "local"), "--workers", "2", *common)
    local = rows(work / "local")
    assert all(r["status"] == "complete" for r in local.values()), local
    print(f"\n1. 4 recordings x {args.frames} frames (simulated detector)")
    print(f"   one after another, 4 x objectfusion run:        {seq_cli:7.1f} s")
    print(f"   one after another, in one process (no start-up): {seq_inproc:7.1f} s")
    print(f"   objectfusion batch --workers 2:                  {par:7.1f} s")
    print(f"   ratio batch / sequential runs: {par / seq_cli:.2f}  (target <= 0.65);  "
          f"batch / in-process sequence: {par / seq_inproc:.2f}")

    if args.only_speed:
        return 0
    # 2. Ray against the local batch.
    if not args.skip_ray:
        shutil.rmtree(work / "ray", ignore_errors=True)
        t_ray = objectfusion("batch", *specs, "--out", str(work / "ray"), "--ray", "auto",
                             "--set", "batch.ray_num_cpus=2", "--set", "batch.cpus_per_recording=1", *common)
        ray_rows = rows(work / "ray")
        print(f"\n2. the same batch with --ray auto (2 CPUs, 1 per recording): {t_ray:.1f} s")
        worst = 0.0
        same_objects = True
        for name, r in local.items():
            rr = ray_rows[name]
            # Full precision from each run's batch.json (the report rounds to 0.01 mm).
            ate_l, ate_r = (json.loads((work / k / name / "batch.json").read_text())["ate_rmse_m"] * 1000
                            for k in ("local", "ray"))
            d_ate = abs(ate_l - ate_r)
            worst = max(worst, d_ate)
            same = objects(work / "local" / name) == objects(work / "ray" / name)
            same_objects &= same
            print(f"   {name:10s} ATE local {r['ate_rmse_mm']:>7s} mm, ray {rr['ate_rmse_mm']:>7s} mm (|d| {d_ate:.2e} mm); "
                  f"objects {r['objects_by_class'] or '-'} / {rr['objects_by_class'] or '-'}: {'same' if same else 'DIFFERENT'}")
        print(f"   largest ATE difference {worst:.2e} mm (target <= 0.1 mm); objects all the same: {same_objects}")

    # 3. One broken recording among three.
    broken = data / "broken"
    shutil.rmtree(broken, ignore_errors=True)
    shutil.copytree(specs[1], broken)
    depth_files = sorted((broken / "depth").iterdir())
    depth_files[len(depth_files) // 2].unlink()
    shutil.rmtree(work / "three", ignore_errors=True)
    objectfusion("batch", specs[0], str(broken), specs[2], "--out", str(work / "three"), "--workers", "2", *common)
    three = rows(work / "three")
    print("\n3. batch of three with one depth image deleted in 'broken'")
    for name, r in three.items():
        print(f"   {name:10s} {r['status']:9s} frames {r['frames'] or '-':>3s}  {r['error']}")
    print(f"   complete: {sum(r['status'] == 'complete' for r in three.values())} of 3")
    if not args.work:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
