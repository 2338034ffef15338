"""Benchmark: semantic labelling (Algorithm 3 + eq. 16-18) plus segmentation by reprojection per
processed frame, with 10 objects in view at 640x480 (issue 6 target: <= 15 ms on this CPU).

The scene is ray-cast analytically (10 boxes on a floor in front of a wall; one surfel per hit
pixel, ~300 k surfels), the boxes are perfect. Baselines timed in the same run: the per-box
reference of Algorithm 3 (``labeller.select_frame_surfels_per_box``: the same decisions, one box
at a time, as the labeller did before its batching; fed to the same fusion, and checked to give
identical masks), and the GrabCut baseline (2D segmentation of the same boxes,
``objectfusion.baselines.grabcut``) on a textured rendering.

``--width 320`` renders the same view at 320x240: the resolution the pipeline labels at for
640x480 frames with the default ``slam.fusion.max_fuse_width=320`` (its renders for labelling and
segmentation are at the map's own, fusion, resolution; the masks are upsampled afterwards).

    .venv/bin/python bench/bench_labelling.py [--frames 20] [--threads 1] [--geometry] [--width 640|320]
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
from objectfusion.labelling.labeller import (
    LabelBox, LabelObservations, SemanticLabeller, keep_background_in_scope, map_target_geometries, resolve_observations,
    select_frame_surfels_per_box,
)
from objectfusion.labelling.label_fusion import fuse_observations
from objectfusion.labelling.segmentation import class_palette, segment_render
from surfels.camera import Intrinsics

K640 = Intrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)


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
    ap.add_argument("--geometry", action="store_true",
                    help="also compute per-target geometry every frame (this view's and the whole map's)")
    ap.add_argument("--width", type=int, default=640, choices=(640, 320),
                    help="render width: 640 (640x480) or 320 (320x240, what the pipeline labels at by default)")
    args = ap.parse_args()
    K = K640 if args.width == 640 else K640.scaled(0.5)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    objects = scene()
    # The same view every frame: surfel ids are per hit pixel, so they only stay attached to the
    # same surface while the camera stands still (the timing does not depend on it).
    view = raycast_view(K, look_at((-0.05, -1.6, 1.1), (0.0, 0.05, 0.05)), objects, wall_y=1.2)
    views = [view] * args.frames
    n_surfels = max(int(v.index.max()) + 1 for v in views)
    state = LabelState.empty(n_surfels)
    ref_state = LabelState.empty(n_surfels)
    positions = torch.from_numpy(np.zeros((n_surfels, 3), np.float32))
    cfg = LabellingConfig()
    labeller = SemanticLabeller(cfg)
    ref_rng = np.random.default_rng(cfg.seed)
    seg_cfg = SegmentationConfig()
    t_label, t_seg, t_grab, ious, cpu_total, cpu_grab = [], [], [], [], [], []
    t_ref, cpu_ref, thr_total, thr_ref = [], [], [], []
    rng = np.random.default_rng(0)
    for f, v in enumerate(views):
        valid = v.index >= 0
        positions[torch.from_numpy(v.index[valid])] = torch.from_numpy(v.vertex[valid])
        boxes = [LabelBox(x0, y0, x1, y1, c, 0.9, t) for (x0, y0, x1, y1, c, t) in v.boxes]
        t0, c0, h0 = time.perf_counter(), time.process_time(), time.thread_time()
        labeller.update(state, positions if args.geometry else None, v.index, v.vertex, boxes)
        if args.geometry:  # whole-map target extents, as the pipeline refreshes them every processed frame
            map_target_geometries(state, positions)
        t1 = time.perf_counter()
        cls, inst = segment_render(v.index, state, seg_cfg)
        t2, c2, h2 = time.perf_counter(), time.process_time(), time.thread_time()
        # Per-box reference on its own state (same seed: the same decisions frame after frame).
        t4, c4, h4 = time.perf_counter(), time.process_time(), time.thread_time()
        sel = select_frame_surfels_per_box(v.index, v.vertex, [b.xyxy for b in boxes], cfg, ref_rng)
        ref_obs = LabelObservations(*resolve_observations(sel, boxes, cfg))
        if cfg.background_scope == "own_class":
            ref_obs = ref_obs.select(keep_background_in_scope(ref_state, ref_obs))
        fuse_observations(ref_state, ref_obs.rows, ref_obs.labels, ref_obs.strengths, cfg, ref_obs.target_ids)
        ref_cls, ref_inst = segment_render(v.index, ref_state, seg_cfg)
        t_ref.append((time.perf_counter() - t4) * 1e3)
        cpu_ref.append((time.process_time() - c4) * 1e3)
        thr_ref.append((time.thread_time() - h4) * 1e3)
        if not (np.array_equal(ref_cls, cls) and np.array_equal(ref_inst, inst)):
            raise RuntimeError(f"frame {f}: batched labelling and the per-box reference disagree")
        t_label.append((t1 - t0) * 1e3)
        t_seg.append((t2 - t1) * 1e3)
        cpu_total.append((c2 - c0) * 1e3)
        thr_total.append((h2 - h0) * 1e3)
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
    # thread_time leaves out idle-spinning OpenMP / OpenBLAS helper threads woken by other code
    print(f"CPU time of the calling thread (thread_time) labelling+segmentation median {med(thr_total):7.2f} ms/frame "
          f"(min {min(thr_total):.2f}); per-box reference {med(thr_ref):.2f}")
    print(f"per-box reference (Algorithm 3 one box at a time) median {med(t_ref):7.2f} ms/frame wall, "
          f"{med(cpu_ref):.2f} ms CPU -> batched is {med(t_ref) / med(total):.1f}x (wall) / "
          f"{med(cpu_ref) / med(cpu_total):.1f}x (CPU) faster, identical masks every frame")
    print(f"GrabCut baseline median {med(t_grab):7.2f} ms/frame wall, {med(cpu_grab):.2f} ms CPU -> labelling+segmentation "
          f"is {med(t_grab) / med(total):.1f}x (wall) / {med(cpu_grab) / med(cpu_total):.1f}x (CPU) faster")
    print(f"mean instance IoU over the 10 objects after the last frame: {ious[-1]:.3f}")


if __name__ == "__main__":
    main()
