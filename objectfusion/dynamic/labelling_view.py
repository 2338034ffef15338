"""What a detection frame may label: not the static surfels rendered behind a moving object.

The labeller (Algorithm 3) selects, per fused box, surfels of the map rendered at the detection
frame's pose. The map holds no moving object (it is masked out of fusion), so where the frame
showed a person the render shows the floor or the table behind them: surfels the detector never
saw, which a box of the table around the person would otherwise label as table (and a box of the
person is not used for labelling at all). Those pixels are hidden from the labeller.
"""

from __future__ import annotations

import numpy as np
import torch


def hide_dynamic_pixels(index, dynamic: np.ndarray | None):
    """``index`` (HxW surfel ids of a render, -1 = none; torch or numpy, the type is kept) with the
    pixels of ``dynamic`` (HxW bool, the frame's moving-object pixels at the same resolution;
    None = none) set to -1 (a copy)."""
    if dynamic is None or not dynamic.any():
        return index
    if tuple(dynamic.shape) != tuple(index.shape):
        raise ValueError(f"dynamic mask is {dynamic.shape[1]}x{dynamic.shape[0]}; the labelling render is "
                         f"{index.shape[1]}x{index.shape[0]} (both must be at the map's resolution)")
    if isinstance(index, np.ndarray):
        out = index.copy()
        out[dynamic] = -1
        return out
    out = index.clone()
    out[torch.from_numpy(np.ascontiguousarray(dynamic)).to(out.device)] = -1
    return out


def paint_dynamic_objects(class_mask: np.ndarray, instance_mask: np.ndarray, boxes, depth: np.ndarray,
                          config, ids: list[int]) -> None:
    """Draw the detection frame's moving objects into its segmentation (in place).

    The segmentation reprojects the static map, which holds no moving object, so a person's
    pixels would show whatever stands behind them. Each dynamic-class box's depth-refined pixels
    (:func:`objectfusion.dynamic.class_prior.class_prior_mask`) take its class (id + 1, the masks'
    convention) and instance id ``ids[k]``. class_mask / instance_mask / depth: HxW at the frame's
    resolution; boxes: the frame's fused boxes of dynamic classes (label, class_id, score, box).
    """
    from objectfusion.dynamic.class_prior import class_prior_mask

    for b, oid in zip(boxes, ids):
        m = class_prior_mask([b], depth, config)
        if m.shape != class_mask.shape or not m.any():
            continue
        class_mask[m] = int(b.class_id) + 1
        instance_mask[m] = int(oid)


def over_moving_pixels(box, dynamic: np.ndarray | None, scale: float, core_fraction: float, min_share: float) -> bool:
    """Whether a box (x_left, y_top, width, height in frame pixels) shows a moving object: at
    least ``min_share`` of its central part (``core_fraction`` of its width and height, where the
    object is) lies on ``dynamic`` (HxW bool at ``scale`` times the frame's resolution).

    Such a box must not label the map whatever its class (a chair being pushed): its object is
    masked out of fusion, so inside the box the map shows what stands behind the object.
    """
    if dynamic is None or min_share <= 0:
        return False
    h, w = dynamic.shape
    cx, cy = (box.x_left + box.width / 2) * scale, (box.y_top + box.height / 2) * scale
    hw, hh = box.width * scale * core_fraction / 2, box.height * scale * core_fraction / 2
    x0, x1 = int(np.clip(np.floor(cx - hw), 0, w)), int(np.clip(np.ceil(cx + hw), 0, w))
    y0, y1 = int(np.clip(np.floor(cy - hh), 0, h)), int(np.clip(np.ceil(cy + hh), 0, h))
    if x1 <= x0 or y1 <= y0:
        return False
    return float(dynamic[y0:y1, x0:x1].mean()) >= min_share
