"""Per-stage milliseconds of ``SurfelSLAM.step`` on a TUM folder, default configuration and with
each given override, one variant after the other in one process (same frames, decoded before
timing), so that what each per-frame stage costs can be read as a difference in the same run.

    PYTHONPATH=$PWD .venv/bin/python bench/bench_slam_stages.py [--data DIR] [--start S] [--frames N] [--threads 2]
        [--variant "slam.tracking.rotation_prealign=false" ...] [--cpu] [--checkout DIR]

A variant is one or more ``key=value`` overrides separated by spaces. Prints per variant the
frames/s, ms per frame, the mean ms of each stage over all frames, and the ATE (mm).

``--cpu`` measures work instead of wall time: torch runs one thread and OpenCV none of its own, so
that all of a step runs on the calling thread, and the stages are timed by that thread's CPU
clock (``time.thread_time``). On a shared, loaded machine the wall time of a stage mostly says how
long the process waited for a core; its CPU time changes much less with the load (it still grows
somewhat, since busy neighbours share caches), so two versions compare best by CPU time measured
one after the other.

``--checkout DIR`` imports ``surfels`` (and ``objectfusion``, ``bench``) from another checkout of
the project, e.g. an older commit added with ``git worktree add /tmp/old <commit>``: the same
measurement of another version (only the default variant when that checkout has no
``objectfusion.config``).
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
import types
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "tum_fr1_xyz_250")
    ap.add_argument("--start", type=int, default=0, help="first frame (0-based), e.g. 100 to check on frames not tuned on")
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--variant", action="append", default=[])
    ap.add_argument("--cpu", action="store_true", help="one thread; stages timed by thread CPU time, not wall time")
    ap.add_argument("--checkout", type=Path, default=None, help="import the engine from this checkout instead")
    args = ap.parse_args()
    root = (args.checkout or REPO).resolve()
    sys.path.insert(0, str(root))

    import surfels  # noqa: F401  (sets how OpenMP threads wait before torch loads)
    import cv2
    import torch

    import surfels.slam
    from bench.bench_slam import read_tum, run_surfels
    from surfels.config import SLAMConfig
    from surfels.evaluation import ate_rmse

    threads = 1 if args.cpu else args.threads
    torch.set_num_threads(threads)
    if args.cpu:
        cv2.setNumThreads(0)
        # SurfelSLAM.step times its stages with time.perf_counter (its module's ``time``); the
        # thread CPU clock in its place times the same stages in CPU seconds of this thread.
        surfels.slam.time = types.SimpleNamespace(perf_counter=time.thread_time)
    # An older checkout's reader may not take a start frame: pass it only when asked for.
    frames, K, (gt_t, gt_T) = read_tum(args.data, args.frames, args.start) if args.start else read_tum(args.data, args.frames)
    print(f"machine: {platform.machine()}, torch threads {threads}{', CPU time' if args.cpu else ''}; "
          f"{len(frames)} frames of {args.data} from frame {args.start}; engine {Path(surfels.__file__).parent}")
    for variant in [""] + args.variant:
        if variant:
            from objectfusion.config import RunConfig
            from objectfusion.config.yaml_io import load

            cfg = load(RunConfig, [], variant.split()).slam
        else:
            cfg = SLAMConfig()
        t0, c0 = time.perf_counter(), time.thread_time()
        ts, poses, elapsed, extra = run_surfels(frames, K, cfg)
        cpu = time.thread_time() - c0
        ate = 1e3 * ate_rmse(ts, poses, gt_t, gt_T)["ate_rmse_m"]
        stages = ", ".join(f"{k[3:]} {v:.1f}" for k, v in extra["ms_per_stage"].items())
        head = (f"{1e3 * cpu / len(frames):.1f} CPU ms/frame ({1e3 * elapsed / len(frames):.1f} ms wall)" if args.cpu else
                f"{len(frames) / elapsed:.2f} frames/s, {1e3 * elapsed / len(frames):.1f} ms/frame")
        print(f"{variant or 'default'}: {head} ({stages}); ATE {ate:.2f} mm; wall {time.perf_counter() - t0:.0f} s",
              flush=True)


if __name__ == "__main__":
    main()
