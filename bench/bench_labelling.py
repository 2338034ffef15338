"""Benchmark: semantic labelling (Algorithm 3 + eq. 16-18) plus segmentation by reprojection per
processed frame, with 10 objects in view at 640x480 (issue 6 target: <= 15 ms on this CPU).

The scene is ray-cast analytically (10 boxes on a floor in front of a wall; one surfel per hit
pixel, ~300 k surfels), the boxes are perfect. For scale the same run times the GrabCut baseline
(2D segmentation of the same boxes, ``objectfusion.baselines.grabcut``) on a textured rendering.

    .venv/bin/python bench/bench_labelling.py [--frames 20] [--threads 1] [--geometry]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from objectfusion.baselines.grabcut import grabcut_segment
from objectfusion.labelling.analytic_scene import AnalyticBox, look_at, raycast_view
from objectfusion.labelling.config import LabellingConfig, SegmentationConfig
from objectfusion.labelling.label_fusion import LabelState, bytes_per_surfel
from objectfusion.labelling.labeller import LabelBox, SemanticLabeller
from objectfusion.labelling.segmentation import class_palette, segment_render
from surfels.camera import Intrinsics

K = Intrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)


def scene() -> list[AnalyticBox]:
    boxes = []
    classes = [41, 39, 73, 45, 47, 64, 65, 66, 75, 58]
    for i in range(10):
        row, col = divmod(i, 5)
        x = -0.8 + col * 0.4
        y = -0.2 + row * 0.45
        size = 0.12 + 0.03 * (i % 3)
        boxes.append(AnalyticBox((x, y, 0.0), (x + size, y + size, 0.1 + 0.04 * (i % 4)), classes[i], i + 1))
    return boxes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--threads", type=int, default=0, help="torch intra-op threads (0 = leave torch's default)")
    ap.add_argument("--geometry", action="store_true", help="also compute per-target geometry every frame")
    args = ap.parse_args()
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    objects = scene()
    # The same view every frame: surfel ids are per hit pixel, so they only stay attached to the
    # same surface while the camera stands still (the timing does not depend on it).
    view = raycast_view(K, look_at((-0.05, -1.6, 1.1), (0.0, 0.05, 0.05)), objects, wall_y=1.2)
    views = [view] * args.frames
    n_surfels = max(int(v.index.max()) + 1 for v in views)
    state = LabelState.empty(n_surfels)
    positions = torch.from_numpy(np.zeros((n_surfels, 3), np.float32))
    labeller = SemanticLabeller(LabellingConfig())
    seg_cfg = SegmentationConfig()
    t_label, t_seg, t_grab, ious, cpu_total, cpu_grab = [], [], [], [], [], []
    rng = np.random.default_rng(0)
    for f, v in enumerate(views):
        valid = v.index >= 0
        positions[torch.from_numpy(v.index[valid])] = torch.from_numpy(v.vertex[valid])
        boxes = [LabelBox(x0, y0, x1, y1, c, 0.9, t) for (x0, y0, x1, y1, c, t) in v.boxes]
        t0, c0 = time.perf_counter(), time.process_time()
        labeller.update(state, positions if args.geometry else None, v.index, v.vertex, boxes)
        t1 = time.perf_counter()
        cls, inst = segment_render(v.index, state, seg_cfg)
        t2, c2 = time.perf_counter(), time.process_time()
        t_label.append((t1 - t0) * 1e3)
        t_seg.append((t2 - t1) * 1e3)
        cpu_total.append((c2 - c0) * 1e3)
        ious.append(np.mean([((v.instance_mask == t) & (inst == t)).sum() / max(1, ((v.instance_mask == t) | (inst == t)).sum())
                             for t in range(1, 11)]))
        if f < 3:  # GrabCut baseline on a textured colour rendering of the same view
            rgb = np.clip(class_palette()[v.class_mask].astype(float) * 0.6 + 60
                          + rng.normal(0, 12, (*v.class_mask.shape, 3)), 0, 255).astype(np.uint8)
            t3, c3 = time.perf_counter(), time.process_time()
            grabcut_segment(rgb, boxes)
            t_grab.append((time.perf_counter() - t3) * 1e3)
            cpu_grab.append((time.process_time() - c3) * 1e3)
    n_box = len(views[0].boxes)
    med = statistics.median
    print(f"machine: 2-core CPU (shared), torch threads {torch.get_num_threads()}")
    print(f"frames {args.frames}, {K.width}x{K.height}, {n_box} objects in view, {n_surfels} surfels, "
          f"label state {bytes_per_surfel(state.top_k)} B/surfel")
    print(f"labelling     median {med(t_label):7.2f} ms/frame  (min {min(t_label):.2f})")
    print(f"segmentation  median {med(t_seg):7.2f} ms/frame  (min {min(t_seg):.2f})")
    total = [a + b for a, b in zip(t_label, t_seg)]
    print(f"total         median {med(total):7.2f} ms/frame  (min {min(total):.2f}); target <= 15 ms")
    print(f"CPU time (process_time, robust to other load) labelling+segmentation median {med(cpu_total):7.2f} ms/frame")
    print(f"GrabCut baseline median {med(t_grab):7.2f} ms/frame wall, {med(cpu_grab):.2f} ms CPU -> labelling+segmentation "
          f"is {med(t_grab) / med(total):.1f}x (wall) / {med(cpu_grab) / med(cpu_total):.1f}x (CPU) faster")
    print(f"mean instance IoU over the 10 objects after the last frame: {ious[-1]:.3f}")


if __name__ == "__main__":
    main()
