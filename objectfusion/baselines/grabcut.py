"""Baseline: per-frame 2D segmentation from raw detection boxes without the map, by OpenCV's
GrabCut inside each box (the box-driven segmenter the paper discusses).

Each box is cut on a crop with a background margin around it (GC_INIT_WITH_RECT: outside the
rectangle is background, inside "probably foreground"), downscaled when large. Boxes are painted
in increasing score order, so where foregrounds overlap the higher-scoring box wins.
"""

from __future__ import annotations

from typing import Any, Sequence

import cv2
import numpy as np

from objectfusion.baselines.config import GrabCutConfig


def _box_fields(box: Any, order: int) -> tuple[float, float, float, float, int, float, int]:
    """(x0, y0, x1, y1, class_id, score, instance id) of a Detection / LabelBox-like record; the
    instance id is ``target_id`` when the record has one (attribute or extras), else order + 1."""
    if hasattr(box, "xyxy"):
        x0, y0, x1, y1 = box.xyxy
    else:
        raise TypeError(f"grabcut_segment: box {type(box).__name__} has no xyxy")
    tid = getattr(box, "target_id", None)
    if tid is None:
        tid = getattr(box, "extras", {}).get("target_id", order + 1)
    return float(x0), float(y0), float(x1), float(y1), int(box.class_id), float(box.score), int(tid)


def grabcut_mask(rgb: np.ndarray, box_xyxy, cfg: GrabCutConfig) -> tuple[np.ndarray, tuple[int, int, int, int]] | None:
    """Foreground of one box: (bool mask of the crop, crop (r0, r1, c0, c1) in the image), or None
    for a box too small or outside the image."""
    h, w = rgb.shape[:2]
    x0, y0, x1, y1 = box_xyxy
    bx0, by0 = max(0, int(np.floor(x0))), max(0, int(np.floor(y0)))
    bx1, by1 = min(w, int(np.ceil(x1))), min(h, int(np.ceil(y1)))
    if bx1 - bx0 < cfg.min_box_px or by1 - by0 < cfg.min_box_px:
        return None
    m = max(cfg.margin_min_px, int(round(cfg.margin_fraction * max(bx1 - bx0, by1 - by0))))
    c0, r0, c1, r1 = max(0, bx0 - m), max(0, by0 - m), min(w, bx1 + m), min(h, by1 + m)
    crop = np.ascontiguousarray(rgb[r0:r1, c0:c1, ::-1])  # OpenCV wants BGR
    scale = 1.0
    side = max(crop.shape[:2])
    if cfg.max_crop_side_px > 0 and side > cfg.max_crop_side_px:
        scale = cfg.max_crop_side_px / side
        crop = cv2.resize(crop, (max(1, round(crop.shape[1] * scale)), max(1, round(crop.shape[0] * scale))),
                          interpolation=cv2.INTER_AREA)
    ch, cw = crop.shape[:2]
    rx0, ry0 = int((bx0 - c0) * scale), int((by0 - r0) * scale)
    rx1, ry1 = int(np.ceil((bx1 - c0) * scale)), int(np.ceil((by1 - r0) * scale))
    # GrabCut needs some background outside the rectangle: keep a 1-pixel frame at least.
    rx0, ry0 = max(rx0, 1), max(ry0, 1)
    rx1, ry1 = min(rx1, cw - 1), min(ry1, ch - 1)
    if rx1 - rx0 < 2 or ry1 - ry0 < 2:
        return None
    mask = np.zeros((ch, cw), np.uint8)
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    cv2.grabCut(crop, mask, (rx0, ry0, rx1 - rx0, ry1 - ry0), bgd, fgd, cfg.iterations, cv2.GC_INIT_WITH_RECT)
    fg = ((mask == cv2.GC_FGD) | (mask == cv2.GC_PR_FGD)).astype(np.uint8)
    if scale != 1.0:
        fg = cv2.resize(fg, (c1 - c0, r1 - r0), interpolation=cv2.INTER_NEAREST)
    fg = fg.astype(bool)
    # Only pixels inside the original box can be the object.
    inside = np.zeros_like(fg)
    inside[by0 - r0:by1 - r0, bx0 - c0:bx1 - c0] = True
    return fg & inside, (r0, r1, c0, c1)


def grabcut_segment(rgb: np.ndarray, boxes: Sequence[Any], cfg: GrabCutConfig | None = None,
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Class mask (HxW uint8, class_id + 1, 0 background) and instance mask (HxW int32, target id
    or box order + 1, 0 none) of one RGB frame (HxWx3 uint8) from its boxes."""
    cfg = cfg or GrabCutConfig()
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"grabcut_segment: image must be HxWx3 uint8 RGB, got {rgb.shape} {rgb.dtype}")
    h, w = rgb.shape[:2]
    cls = np.zeros((h, w), np.uint8)
    inst = np.zeros((h, w), np.int32)
    fields = [_box_fields(b, i) for i, b in enumerate(boxes)]
    for x0, y0, x1, y1, cid, score, tid in sorted(fields, key=lambda f: f[5]):  # low score first
        res = grabcut_mask(rgb, (x0, y0, x1, y1), cfg)
        if res is None:
            continue
        fg, (r0, r1, c0, c1) = res
        cls[r0:r1, c0:c1][fg] = cid + 1
        inst[r0:r1, c0:c1][fg] = tid
    return cls, inst
