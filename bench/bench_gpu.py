"""GPU throughput (issue 15): SLAM-only and full-pipeline frames/s at 640x480 with full-resolution
fusion and tracking on CUDA, against the CPU defaults, in one run; ATE of each on the TUM sample.

Refuses to run (exit status 2, saying why) when torch sees no CUDA device: CI and the tests stay
CPU-only, and a CPU-only figure under this name would be misleading. ``--device cpu`` is a dry run
of the same code path on the CPU (the "gpu" rows with ``device=cpu``, no synchronisation), to
check the script and its settings on a machine without a GPU; its figures are not GPU figures and
say so.

Rows (each a fresh engine / run, same frames):
- ``slam_cpu_default``: ``SurfelSLAM`` with the CPU defaults (tracking and fusion at 320x240);
- ``slam_gpu_fullres``: ``slam.device=cuda``, fusion and map at 640x480
  (``fusion.max_fuse_width=0``), tracking down to 640x480 (3 levels, 10/5/4 iterations,
  ``tracking.max_track_width=0``) against a full-resolution model render;
- ``run_gpu_fullres``: ``objectfusion.run.run`` with the same SLAM settings and the default
  detector (NanoDet, onnxruntime ``detection.device=cuda`` when onnxruntime-gpu is installed, else
  its CPU provider), default keyframe selection, asynchronous;
- ``run_cpu_default``: ``run`` with every default (CPU), the reference of the pipeline ratio.
SLAM loops time ``torch.cuda.synchronize()``-d steps over frames decoded before timing; run rows
report their ``summary.json`` frames/s (reading included).

    .venv/bin/python bench/bench_gpu.py [--data DIR] [--frames N] [--rows ...] [--device cuda|cpu] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# This checkout's packages, not an installed copy's (the venv may hold another worktree's).
sys.path.insert(0, str(REPO))
DEFAULT_TUM = REPO.parent / "shared" / "data" / "tum_fr1_xyz_250"

FULLRES_GPU = ["slam.device=cuda", "slam.fusion.max_fuse_width=0",
               # one override: levels and iterations are checked against each other
               "slam.tracking={pyramid_levels: 3, iterations: [10, 5, 4], finest_level: 0, max_track_width: 0}",
               "slam.render.track_at_finest_level=false"]


def _slam(frames, K, overrides, cuda: bool):
    import torch

    from objectfusion.config import load_run_config
    from surfels.slam import SurfelSLAM

    slam = SurfelSLAM(load_run_config([], overrides).slam, K)
    for f in frames[:3]:  # warm-up: CUDA context, kernels, allocator
        slam.step(f)
    slam = SurfelSLAM(load_run_config([], overrides).slam, K)
    if cuda:
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    for f in frames:
        slam.step(f)
    if cuda:
        torch.cuda.synchronize()
    elapsed = time.perf_counter() - t0
    return slam.trajectory(), len(frames) / elapsed


def _run(data, frames_n, overrides):
    from objectfusion.config import load_run_config
    from objectfusion.run import run

    sets = ["output.progress=false", *overrides] + ([f"dataset.max_frames={frames_n}"] if frames_n else [])
    with tempfile.TemporaryDirectory(prefix="bench_gpu_") as out:
        result = run(data, Path(out) / "run", load_run_config([], sets))
    s = result.summary
    return result.pipeline.slam.trajectory(), s["fps"], s


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=str(DEFAULT_TUM))
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--rows", default="slam_cpu_default,slam_gpu_fullres,run_gpu_fullres,run_cpu_default")
    ap.add_argument("--device", choices=("cuda", "cpu"), default="cuda",
                    help="cpu: dry run of the GPU rows on the CPU (checks the code path; not GPU figures)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    import torch

    dry = args.device == "cpu"
    fullres = [o.replace("=cuda", "=cpu") for o in FULLRES_GPU] if dry else FULLRES_GPU
    if not dry and not torch.cuda.is_available():
        print("bench_gpu.py: torch sees no CUDA device (torch.cuda.is_available() is False); this benchmark "
              "measures the GPU path only. Run it on a machine with an NVIDIA GPU and a CUDA build of torch.",
              file=sys.stderr)
        return 2
    import onnxruntime as ort

    from objectfusion.datasets import DatasetConfig, open_dataset
    from surfels.evaluation import ate_rmse
    from surfels.trajectory import read_tum_trajectory

    det_device = "cuda" if not dry and "CUDAExecutionProvider" in ort.get_available_providers() else "cpu"
    if dry:
        print(f"DRY RUN on the CPU (--device cpu): the GPU rows' settings with device=cpu; these are not GPU "
              f"figures. torch {torch.__version__}")
    else:
        print(f"GPU: {torch.cuda.get_device_name(0)}; torch {torch.__version__}; onnxruntime detector on {det_device}")
    ds = open_dataset(args.data, DatasetConfig(max_frames=args.frames))
    frames = [f for f in ds]
    for f in frames:
        f.gt_pose = None
    gt_t, gt_T = read_tum_trajectory(Path(args.data) / "groundtruth.txt")
    rows = {}
    for name in args.rows.split(","):
        if name == "slam_cpu_default":
            (ts, poses), fps = _slam(frames, ds.intrinsics, [], cuda=False)
            extra = {}
        elif name == "slam_gpu_fullres":
            (ts, poses), fps = _slam(frames, ds.intrinsics, fullres, cuda=not dry)
            extra = {}
        elif name == "run_gpu_fullres":
            (ts, poses), fps, s = _run(args.data, args.frames, fullres + [f"detection.device={det_device}"])
            extra = {"stages_ms": s.get("stages_ms"), "processed_frames": s["processed_frames"]}
        elif name == "run_cpu_default":
            (ts, poses), fps, s = _run(args.data, args.frames, [])
            extra = {"stages_ms": s.get("stages_ms"), "processed_frames": s["processed_frames"]}
        else:
            raise SystemExit(f"unknown row {name!r}")
        rows[name] = {"fps": fps, "ate_rmse_m": ate_rmse(ts, poses, gt_t, gt_T)["ate_rmse_m"], **extra}
        print(json.dumps({"row": name, **rows[name]}), flush=True)
    ref = rows.get("slam_cpu_default")
    for name, r in rows.items():
        ratio = f", x{r['fps'] / ref['fps']:.2f} SLAM CPU default" if ref else ""
        print(f"{name}: {r['fps']:.1f} frames/s, ATE {r['ate_rmse_m'] * 1e3:.1f} mm{ratio}")
    print("targets: slam_gpu_fullres >= 60 frames/s, run_gpu_fullres >= 30 frames/s, ATE no worse than CPU"
          + (" (DRY RUN on the CPU: not comparable with them)" if dry else ""))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
