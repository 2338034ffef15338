"""Detection benchmark: detector latency, and the SLAM loop's frames/s with detection every N frames.

1. ms per 640x480 frame of each bundled detector (NanoDet-m 416, SSD-MobileNetV2 300) on a real
   TUM frame: median over --runs calls after --warmup calls, onnxruntime on CPU.
2. The per-frame loop with detection every --every-n frames, run three ways on the same frames:
   no detection (baseline), synchronous, and asynchronous (DetectionScheduler worker thread,
   busy -> frame dropped). The per-frame work is a fixed --standin-ms of single-threaded numpy
   work (default 30 ms, a real-time SLAM frame), or with --work slam SurfelSLAM.step on the TUM
   frames (falls back to the stand-in, saying why, when surfels.slam or the data is unusable).
   Prints frames/s, ratios to the baseline, and how many detections were run / dropped.

    .venv/bin/python bench/bench_detection.py [--data DIR] [--frames 40] [--every-n 4]
                                              [--detector nanodet] [--work standin|slam] [--threads N]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import cv2
import numpy as np

import detection
from detection import DetectionScheduler

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO.parent / "shared" / "data" / "tum_fr1_xyz_250"
FALLBACK_RGB = REPO / "tests" / "data" / "tum" / "rgb"


def read_rgb(path: Path) -> np.ndarray:
    return np.ascontiguousarray(cv2.imread(str(path), cv2.IMREAD_COLOR)[:, :, ::-1])


def detector_latency(names: list[str], rgb: np.ndarray, runs: int, warmup: int,
                     threads: int | None) -> dict[str, float]:
    out = {}
    for name in names:
        det = detection.create(name, device="cpu", threads=threads)
        for _ in range(warmup):
            det.detect(rgb)
        times = []
        for _ in range(runs):
            t0 = time.perf_counter()
            det.detect(rgb)
            times.append((time.perf_counter() - t0) * 1e3)
        out[name] = statistics.median(times)
        print(f"  {name:8s} {out[name]:7.1f} ms/frame (median of {runs}, min {min(times):.1f}, max {max(times):.1f})")
    return out


def slam_workload(data: Path, n: int):
    """(frames, step function) running SurfelSLAM on the first n TUM frames; raises when unusable."""
    from surfels.camera import Intrinsics, RGBDFrame
    from surfels.config import SLAMConfig
    from surfels.slam import SurfelSLAM

    cam = json.loads((data / "camera.json").read_text())
    intr = Intrinsics(cam["width"], cam["height"], cam["fx"], cam["fy"], cam["cx"], cam["cy"])
    frames = []
    for i, line in enumerate((data / "associations.txt").read_text().split("\n")[:n]):
        t_rgb, rgb_file, _, depth_file = line.split()[:4]
        depth = cv2.imread(str(data / depth_file), cv2.IMREAD_UNCHANGED).astype(np.float32) / cam["depth_scale"]
        frames.append(RGBDFrame(read_rgb(data / rgb_file), depth, float(t_rgb), i))
    state = {}

    def reset():
        state["slam"] = SurfelSLAM(SLAMConfig(), intr)

    def step(frame):
        state["slam"].step(frame)

    return frames, step, reset, "SurfelSLAM.step (CPU torch)"


def standin_workload(rgbs: list[np.ndarray], n: int, ms: float):
    """A fixed ~ms of single-threaded numpy work per frame, for when SurfelSLAM is not usable.

    Element-wise passes over a 640x480 float image (no BLAS: its thread pool would add its own
    contention); the repeat count is calibrated once, so under load a frame takes longer."""
    img = np.random.default_rng(0).random((480, 640)).astype(np.float32)

    def unit():
        np.sqrt(img * 1.0001 + 0.5, out=img)

    t0 = time.perf_counter()
    for _ in range(20):
        unit()
    reps = max(1, int(round(ms / 1e3 / ((time.perf_counter() - t0) / 20))))

    class Frame:
        def __init__(self, i):
            self.color, self.timestamp, self.index = rgbs[i % len(rgbs)], i / 30.0, i

    def step(frame):
        for _ in range(reps):
            unit()

    return [Frame(i) for i in range(n)], step, lambda: None, f"numpy stand-in (~{ms:.0f} ms/frame calibrated)"


def run_loop(frames, step, reset, scheduler: DetectionScheduler | None) -> tuple[float, int, int]:
    """frames/s of the loop; (fps, detections run, dropped busy). Results are polled every frame."""
    reset()
    batches = 0
    t0 = time.perf_counter()
    for f in frames:
        if scheduler is not None:
            scheduler.submit(f.index, f.timestamp, f.color)
            batches += len(scheduler.poll())
        step(f)
    if scheduler is not None:
        batches += len(scheduler.drain())
        scheduler.close()
    fps = len(frames) / (time.perf_counter() - t0)
    return fps, (scheduler.run if scheduler else 0), (scheduler.dropped_busy if scheduler else 0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA, help="TUM RGB-D folder")
    ap.add_argument("--frames", type=int, default=40, help="frames in each loop run")
    ap.add_argument("--every-n", type=int, default=4)
    ap.add_argument("--detector", default="nanodet", help="detector of the loop runs")
    ap.add_argument("--runs", type=int, default=30)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--threads", type=int, default=None, help="onnxruntime intra-op threads (default: ort's)")
    ap.add_argument("--work", choices=("standin", "slam"), default="standin",
                    help="per-frame work of the loop: numpy stand-in, or SurfelSLAM.step on the TUM frames")
    ap.add_argument("--standin-ms", type=float, default=30.0)
    args = ap.parse_args()

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()}-core CPU (shared), "
          f"onnxruntime CPUExecutionProvider")
    rgb_dir = args.data / "rgb" if (args.data / "rgb").is_dir() else FALLBACK_RGB
    rgb_files = sorted(rgb_dir.glob("*.png"))
    rgb = read_rgb(rgb_files[0])
    print(f"1) detector latency on a {rgb.shape[1]}x{rgb.shape[0]} TUM frame")
    lat = detector_latency(["nanodet", "ssd"], rgb, args.runs, args.warmup, args.threads)
    print(f"  ratio ssd / nanodet time: {lat['ssd'] / lat['nanodet']:.2f}")

    workload = None
    if args.work == "slam":
        try:
            workload = slam_workload(args.data, args.frames)
        except Exception as err:  # the SLAM part may be unfinished: fall back, saying why
            print(f"  (SurfelSLAM not usable: {type(err).__name__}: {err}; using the numpy stand-in)")
    if workload is None:
        workload = standin_workload([read_rgb(f) for f in rgb_files[:10]], args.frames, args.standin_ms)
    frames, step, reset, what = workload
    print(f"2) loop of {len(frames)} frames, per-frame work: {what}; "
          f"detector {args.detector} every {args.every_n}th frame")
    det = detection.create(args.detector, device="cpu", threads=args.threads)
    det.detect(frames[0].color)  # warm-up
    step_warm = frames[: min(3, len(frames))]
    run_loop(step_warm, step, reset, None)  # warm torch kernels
    base, _, _ = run_loop(frames, step, reset, None)
    sync, n_sync, _ = run_loop(frames, step, reset, DetectionScheduler(det, args.every_n, asynchronous=False))
    asyn, n_async, dropped = run_loop(frames, step, reset, DetectionScheduler(det, args.every_n, asynchronous=True))
    print(f"  no detection   {base:6.2f} frames/s (baseline)")
    print(f"  synchronous    {sync:6.2f} frames/s  ratio to baseline {sync / base:.2f}  detections run {n_sync}")
    print(f"  asynchronous   {asyn:6.2f} frames/s  ratio to baseline {asyn / base:.2f}  detections run {n_async}, "
          f"dropped (worker busy) {dropped}")
    print(f"  async / sync frames/s: {asyn / sync:.2f}")


if __name__ == "__main__":
    main()
