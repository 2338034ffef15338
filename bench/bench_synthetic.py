"""Rendering speed of the synthetic generator (issue 2 §5: >= 20 frames/s at 640x480).

Prints frames/s of SyntheticSequence (colour, depth, masks, boxes with visibility) with noise on
and off, by random access (seq[i], one frame at a time) and by iteration (``for f in seq``, which
overlaps frames on ``config.render_workers`` threads), and, as the baseline, the bare open3d ray
cast of the same camera rays (the floor any ray-cast renderer pays). On a shared machine the load
changes within seconds, so the baseline is measured just before and just after every row and each
row is compared with the mean of those two (wall-clock and CPU time both).

    .venv/bin/python bench/bench_synthetic.py [--preset multi] [--frames 60] [--width 640 --height 480]
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import open3d.core as o3c

from objectfusion.synthetic import SyntheticSequence


def _seconds(fn, n: int) -> tuple[float, float]:
    """(wall-clock seconds, CPU seconds of this process, all threads) per call of fn(i), i < n."""
    fn(0)  # warm-up
    t0, c0 = time.perf_counter(), time.process_time()
    for i in range(n):
        fn(i)
    return (time.perf_counter() - t0) / n, (time.process_time() - c0) / n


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
    seqs = {noise: SyntheticSequence(a.preset, frames=a.frames, seed=a.seed, noise=noise, width=a.width, height=a.height)
            for noise in (True, False)}
    r = seqs[True].renderer
    rays = [o3c.Tensor.from_numpy(r.rays(seqs[True].poses[i])) for i in range(a.frames)]

    def bare_cast():
        return _seconds(lambda i: r._static_scene.cast_rays(rays[i]), a.frames)

    rows = []
    before = bare_cast()
    for noise, seq in seqs.items():
        it = {}

        def step(i, seq=seq, it=it):
            if i == 0 or "g" not in it:
                it["g"] = iter(seq)
            next(it["g"])

        for name, fn, n in ((f"seq[i] noise={'on' if noise else 'off'}", lambda i, seq=seq: seq[i], a.frames),
                            (f"iter   noise={'on' if noise else 'off'}", step, a.frames - 1)):
            cost = _seconds(fn, n)
            after = bare_cast()
            base = tuple((x + y) / 2 for x, y in zip(before, after))
            rows.append((name, cost, base))
            before = after
    for name, (wall, cpu), (bwall, bcpu) in rows:
        print(f"{name:18s} {1 / wall:6.1f} frames/s wall ({1000 * wall:6.1f} ms/frame, {wall / bwall:4.2f}x the bare ray cast "
              f"of {1000 * bwall:5.1f} ms); {1000 * cpu:6.1f} CPU-ms/frame ({cpu / bcpu:4.2f}x the cast's {1000 * bcpu:5.1f})")
    walls = [b[0] for _, _, b in rows]
    print(f"bare ray cast: {1 / max(walls):.1f} to {1 / min(walls):.1f} frames/s wall over the run")


if __name__ == "__main__":
    main()
