"""Which bundled detector finds the desk objects of a real recording best, and at what cost.

For every detector set-up below, runs on every --every-n th frame of the dataset (the pipeline's
default schedule) and prints the number of detections per desk class over those frames, the
frames with at least one detection of each class, and the median ms per frame (onnxruntime, CPU).

Set-ups: NanoDet-m 416 (score 0.35, the default; and 0.3), NanoDet with 2x1 tiles
(``detection.tiles``), SSD-MobileNetV2 OIDv4 (0.5, its default; and 0.3). Torchvision Faster
R-CNN is measured when torchvision and its weights are installed (optional extra).

    python bench/bench_detectors.py [DATASET] [--every-n 4] [--frames 250]

Machine: the shared 2-core CPU (loaded); compare the ms only within one run.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections import Counter
from pathlib import Path

import detection
from detection.tiling import TiledDetector
from objectfusion.datasets import open_dataset

DESK = ("tv", "laptop", "keyboard", "mouse", "cup", "book", "chair", "person")
DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "tum_fr1_xyz_250"


def setups():
    yield "nanodet 0.35 (default)", lambda: detection.create("nanodet", score_threshold=0.35, device="cpu")
    yield "nanodet 0.30", lambda: detection.create("nanodet", score_threshold=0.30, device="cpu")
    yield "nanodet 0.35 + 2x1 tiles", lambda: TiledDetector(detection.create("nanodet", score_threshold=0.35, device="cpu"), 2, 1)
    yield "ssd 0.50 (default)", lambda: detection.create("ssd", score_threshold=0.5, device="cpu")
    yield "ssd 0.30", lambda: detection.create("ssd", score_threshold=0.3, device="cpu")
    try:
        import torchvision  # noqa: F401
        yield "torchvision frcnn", lambda: detection.create("torchvision")
    except ImportError:
        print("(torchvision not installed: Faster R-CNN not measured)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset", nargs="?", default=str(DEFAULT_DATA))
    ap.add_argument("--every-n", type=int, default=4)
    ap.add_argument("--frames", type=int, default=250)
    args = ap.parse_args()
    ds = open_dataset(args.dataset)
    idx = list(range(0, min(len(ds), args.frames), args.every_n))
    frames = [ds[i].color for i in idx]
    print(f"{args.dataset}: {len(frames)} processed frames (every {args.every_n})")
    print(f"{'set-up':28s} " + " ".join(f"{c[:8]:>8s}" for c in DESK) + "   ms/frame  (detections; frames with one)")
    for name, make in setups():
        try:
            det = make()
        except Exception as e:  # a missing optional model is reported, not fatal
            print(f"{name:28s} unavailable: {e}")
            continue
        det.detect(frames[0])  # warm-up
        counts, frames_with, ms = Counter(), Counter(), []
        for rgb in frames:
            t0 = time.perf_counter()
            out = det.detect(rgb)
            ms.append((time.perf_counter() - t0) * 1e3)
            counts.update(d.class_name for d in out)
            frames_with.update({d.class_name for d in out})
        print(f"{name:28s} " + " ".join(f"{counts[c]:3d}/{frames_with[c]:<4d}" for c in DESK)
              + f"   {statistics.median(ms):7.1f}")


if __name__ == "__main__":
    main()
