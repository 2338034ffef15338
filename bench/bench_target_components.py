"""Cost of the connected-piece rule for target geometry (targets.geometry_component_voxel).

Loads a run's map (map.surfels with label channels) and times ``map_target_geometries`` with and
without the rule in one process, so that only the ratio is meaningful on a loaded machine, and
prints each target's box extent both ways.

    PYTHONPATH=$PWD .venv/bin/python bench/bench_target_components.py RUN_DIR [--repeat 20]
"""

from __future__ import annotations

import argparse
import platform
import os
import time

import numpy as np

from objectfusion.labelling.labeller import map_target_geometries
from objectfusion.labelling.map_channels import label_state, surfel_positions
from surfels.map_io import load_map


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run_dir")
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--voxel", type=float, default=0.05)
    args = ap.parse_args()
    m = load_map(os.path.join(args.run_dir, "map.surfels"))
    state, pos = label_state(m), surfel_positions(m)
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPU cores (shared), load avg {os.getloadavg()[0]:.1f}")
    times = {}
    for name, voxel in (("union", None), ("main piece", args.voxel)):
        ts = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            geo = map_target_geometries(state, pos, 0.5, component_voxel=voxel)
            ts.append(time.perf_counter() - t0)
        times[name] = (float(np.median(ts)), geo)
    base = times["union"][0]
    for name, (t, _) in times.items():
        print(f"{name:10s}: median {t * 1e3:.1f} ms ({t / base:.2f}x union)")
    main = {g.target_id: g for g in times["main piece"][1]}
    for g in times["union"][1]:
        h = main.get(g.target_id)
        ext = np.round(g.aabb_max - g.aabb_min, 2)
        ext2 = None if h is None else np.round(h.aabb_max - h.aabb_min, 2)
        print(f"target {g.target_id}: {g.n_surfels} surfels, box {ext} m -> "
              f"{'-' if h is None else h.n_surfels} surfels, box {ext2} m")


if __name__ == "__main__":
    main()
