"""Association through the map's labelled surfels: a detection that matched no target's projected
box joins the target whose surfels the render shows inside it.

MIX associates boxes by 2D overlap with each target's projected 3D box. That box comes from the
target's labelled surfels, which are often only part of the object (a potted plant half hidden by
a table labels its leaves, and its 3D box projects as half the detection: IoU 0.5, no match). The
unmatched detection then starts a new target, which finds the object's surfels already carrying
the old id, gets few surfels and a box that matches nothing either: the object is re-created every
few frames and never confirmed (project ``multi`` scene, frames 100-300: six plant targets, 37
frames without a fused plant box). The render of the labelled map at the frame's pose says which
target the detection looks at: when most of the pixels inside the box that show targets of a class
compatible with it show one target that no other detection of the frame confirmed, the detection
confirms it. Targets of other classes in the box (the table in front of the plant) do not count:
a box contains its object's occluders.

Per frame: one crop and ``np.unique`` of the rendered instance image per unmatched detection (a
handful), vectorised; no loop over pixels.
"""

from __future__ import annotations

from typing import Callable, Mapping, Sequence

import numpy as np

from objectfusion.targets.boxes import Box, boxes_xywh, iou_matrix, xywh_to_xyxy


def surfel_matches(detections: Sequence[Box], targets: Sequence[Box], instances: np.ndarray, scale_x: float,
                   scale_y: float, compatible: Callable[[Sequence[str], Sequence[str]], np.ndarray],
                   min_share: float, min_fill: float, min_iou: float = 0.0,
                   labels: Mapping[int, str] | None = None) -> list[tuple[int, int]]:
    """One-to-one pairs (index in ``detections``, index in ``targets``).

    detections: unmatched CNN boxes (pixels of the input frame); targets: the boxes of targets no
    detection confirmed this frame (their ``target_id``); instances: HxW int target id of the
    front-most labelled surfel of each pixel of the map's render at the frame's pose (0 = none), at
    the map's resolution, ``scale_x`` / ``scale_y`` = render size / input size; labels: {target id:
    class name} of every target (those of ``targets`` are known without it). A detection pairs
    with target t when t's pixels are at least ``min_share`` of the pixels in the box that show
    targets of classes compatible with the detection's, and
    at least ``min_fill`` of all its pixels, their boxes have an IoU of at least ``min_iou`` (the
    detection is at the target's place, not a neighbour seen partly over its surfels), and their
    labels are ``compatible``; pairs are taken
    by decreasing fill (the detection that covers most of the target first)."""
    if not detections or not targets:
        return []
    inst = np.asarray(instances)
    h, w = inst.shape
    row = {int(b.target_id): j for j, b in enumerate(targets)}
    names = {**(labels or {}), **{int(b.target_id): b.label for b in targets}}
    ok = compatible([d.label for d in detections], [t.label for t in targets])
    ok &= iou_matrix(xywh_to_xyxy(boxes_xywh(detections)), xywh_to_xyxy(boxes_xywh(targets))) >= min_iou
    cand: list[tuple[float, int, int]] = []
    for i, d in enumerate(detections):
        x0 = int(np.clip(np.floor(d.x_left * scale_x), 0, w))
        x1 = int(np.clip(np.ceil((d.x_left + d.width) * scale_x), 0, w))
        y0 = int(np.clip(np.floor(d.y_top * scale_y), 0, h))
        y1 = int(np.clip(np.ceil((d.y_top + d.height) * scale_y), 0, h))
        crop = inst[y0:y1, x0:x1]
        if crop.size == 0:
            continue
        ids, counts = np.unique(crop[crop > 0], return_counts=True)
        if len(ids) == 0:
            continue
        known = np.array([int(t) in names for t in ids])
        ids, counts = ids[known], counts[known]
        if len(ids) == 0:
            continue
        same = compatible([d.label], [names[int(t)] for t in ids])[0]
        labelled = counts[same].sum()
        for tid, c in zip(ids, counts):
            j = row.get(int(tid))
            if j is None or not ok[i, j]:
                continue
            fill = c / crop.size
            if c >= min_share * labelled and fill >= min_fill:
                cand.append((float(fill), i, j))
    cand.sort(key=lambda x: (-x[0], x[1], x[2]))
    used_d: set[int] = set()
    used_t: set[int] = set()
    out = []
    for _, i, j in cand:
        if i in used_d or j in used_t:
            continue
        used_d.add(i)
        used_t.add(j)
        out.append((i, j))
    return out
