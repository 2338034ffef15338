"""Rendering speed of the synthetic generator (issue 2 §5: >= 20 frames/s at 640x480).

Prints frames/s of SyntheticSequence (colour, depth, masks, boxes with visibility) with noise on
and off, by random access (seq[i], one frame at a time) and by iteration (``for f in seq``, which
overlaps frames on ``config.render_workers`` threads), and, as a baseline measured in the same run, the frames/s of the bare
open3d ray cast of the same camera rays (the floor any ray-cast renderer pays).

    .venv/bin/python bench/bench_synthetic.py [--preset multi] [--frames 60] [--width 640 --height 480]
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import open3d.core as o3c

from objectfusion.synthetic import SyntheticSequence


def _fps(fn, n: int) -> tuple[float, float]:
    """(frames per wall-clock second, frames per CPU second of this process).

    On a shared machine the wall-clock figure depends on other load; the CPU-time figure is the
    rate one otherwise idle core would reach (the parallel parts only make it faster)."""
    fn(0)  # warm-up
    t0, c0 = time.perf_counter(), time.process_time()
    for i in range(n):
        fn(i)
    return n / (time.perf_counter() - t0), n / (time.process_time() - c0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="multi")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPU cores, load avg {os.getloadavg()[0]:.1f}")
    print(f"preset={a.preset} {a.width}x{a.height}, {a.frames} frames each")
    rows = []
    for noise in (True, False):
        seq = SyntheticSequence(a.preset, frames=a.frames, seed=a.seed, noise=noise, width=a.width, height=a.height)
        rows.append((f"seq[i] noise={'on' if noise else 'off'}", _fps(lambda i: seq[i], a.frames)))
        it = {}

        def step(i, seq=seq, it=it):
            if i == 0 or "g" not in it:
                it["g"] = iter(seq)
            next(it["g"])

        rows.append((f"iter   noise={'on' if noise else 'off'}", _fps(step, a.frames - 1)))
    r = seq.renderer
    rays = [r.rays(seq.poses[i]) for i in range(a.frames)]
    base = _fps(lambda i: r._static_scene.cast_rays(o3c.Tensor.from_numpy(rays[i])), a.frames)
    for name, (fps, cpu_fps) in rows:
        print(f"{name:18s} {fps:7.1f} frames/s wall ({1000 / fps:6.1f} ms/frame, {base[0] / fps:4.1f}x the bare ray cast); "
              f"{cpu_fps:6.1f} frames per CPU-second ({1000 / cpu_fps:6.1f} CPU-ms/frame)")
    print(f"{'bare ray cast':18s} {base[0]:7.1f} frames/s wall ({1000 / base[0]:6.1f} ms/frame, baseline); "
          f"{base[1]:6.1f} frames per CPU-second")


if __name__ == "__main__":
    main()
