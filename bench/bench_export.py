"""Export of a run folder at the default settings: time, and the up axis against the ground truth.

    .venv/bin/python bench/bench_export.py RUN_DIR [--format glb] [--repeat 1]

RUN_DIR is a run folder of a dataset with ground truth, e.g. the TUM sample:

    .venv/bin/python -m objectfusion run ../shared/data/tum_fr1_xyz_250 --out /tmp/tum_run --detector none

Time: ``python -m objectfusion export RUN_DIR --format F --out FILE`` as a user runs it (a fresh
process: imports, map load, up, Poisson, labels, writing), wall clock and CPU seconds (user + sys
of the child; on a shared, loaded machine wall time varies with the load, CPU time much less),
and the same command with the previous default Poisson depth cap (10) as the baseline in the same
run: the ratio is the figure to compare. Then the in-process time of each stage.

Up axis: the ground-truth world's up (TUM motion capture: +Z) carried into the map frame by the
rotation aligning the run's trajectory to the ground truth, against the up that each estimator
gives (plane: the dominant horizontal plane; camera: the first camera's -y).
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


BASELINE = """
import sys
from objectfusion.export import ExportConfig, MeshingConfig, export_run
export_run(sys.argv[1], sys.argv[2], sys.argv[3], ExportConfig(meshing=MeshingConfig(poisson_max_depth=10)))
"""


def timed_cli(args: list[str]) -> tuple[float, float]:
    """(wall s, CPU s of the child) of ``python -m objectfusion ARGS`` (``-c BASELINE ...`` for the baseline)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    cmd = [sys.executable, *args] if args[0] == "-c" else [sys.executable, "-m", "objectfusion", *args]
    subprocess.run(cmd, check=True, capture_output=True, cwd=Path(__file__).resolve().parents[1])
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def stage_times(run_dir: Path, fmt: str, out: Path) -> dict[str, float]:
    """CPU seconds of each export stage in this process."""
    from objectfusion.export import ExportConfig, build_parts
    from objectfusion.export.frame import transform_parts
    from objectfusion.export.gravity import ground_truth_up
    from objectfusion.export.writers import write_glb_scene
    from objectfusion.run_folder.read import RunFolder

    times = {}

    def clock(name, fn):
        t = time.process_time()
        value = fn()
        times[name] = time.process_time() - t
        return value

    run = RunFolder(run_dir)
    surfels = clock("load map", run.load_surfels)
    clock("ground-truth up", lambda: ground_truth_up(run))
    labelled, objects, parts = clock("mesh + labels", lambda: build_parts(surfels, run.objects(), ExportConfig()))
    parts = transform_parts(np.eye(4), parts, objects)
    if fmt == "glb":
        clock("write glb", lambda: write_glb_scene(out, parts))
    return times


def up_angles(run_dir: Path) -> dict[str, float]:
    from objectfusion.export.gravity import angle_deg, camera_up, estimate_up, ground_truth_up
    from objectfusion.run_folder.read import RunFolder

    run = RunFolder(run_dir)
    gt = ground_truth_up(run)
    if gt is None:
        raise SystemExit(f"{run_dir}: its summary.json names no dataset with ground truth and a known up axis here")
    surfels = run.load_surfels()
    first = run.trajectory()[1][0]
    t = time.process_time()
    plane = estimate_up(surfels.position, first, "plane")
    plane_s = time.process_time() - t
    return {"plane_deg": angle_deg(plane.up, gt), "plane_cpu_s": plane_s, "plane_fraction": plane.plane_fraction,
            "camera_deg": angle_deg(camera_up(first), gt)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--format", default="glb")
    ap.add_argument("--repeat", type=int, default=1)
    a = ap.parse_args()
    print(f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.1f} (shared)")
    with tempfile.TemporaryDirectory() as tmp:
        rows = []
        for k in range(a.repeat):
            new = timed_cli(["export", str(a.run_dir), "--format", a.format, "--out", f"{tmp}/new{k}.{a.format}"])
            base = timed_cli(["-c", BASELINE, str(a.run_dir), a.format, f"{tmp}/base{k}.{a.format}"])
            rows.append((new, base))
            print(f"run {k}: default  wall {new[0]:6.2f} s  cpu {new[1]:6.2f} s | "
                  f"baseline (depth cap 10)  wall {base[0]:6.2f} s  cpu {base[1]:6.2f} s | "
                  f"ratio wall {new[0] / base[0]:.2f}  cpu {new[1] / base[1]:.2f}")
        print(f"load average after: {os.getloadavg()[0]:.1f}")
        for name, s in stage_times(a.run_dir, a.format, Path(tmp) / f"stages.{a.format}").items():
            print(f"  stage {name:16s} cpu {s:6.2f} s")
    ang = up_angles(a.run_dir)
    print(f"up vs ground truth: plane {ang['plane_deg']:.2f} deg (plane holds {ang['plane_fraction']:.0%} of the "
          f"thinned map, {ang['plane_cpu_s']:.2f} s cpu), first camera -y {ang['camera_deg']:.2f} deg")


if __name__ == "__main__":
    main()
