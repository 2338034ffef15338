"""2D pictures for the viewer panel: a frame with its fused detections drawn, a segmentation preview."""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

import cv2
import numpy as np

from objectfusion.run_folder.read import FusedDetection
from objectfusion.viewer.colors import instance_colors


def read_rgb(path: Path) -> Optional[np.ndarray]:
    """An image file as HxWx3 uint8 RGB (None when unreadable)."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    return None if bgr is None else cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def fit_width(image: np.ndarray, width: int) -> np.ndarray:
    """Scale an image to ``width`` pixels wide (aspect kept); nearest for upscaling small masks."""
    h, w = image.shape[:2]
    if w == width or w == 0:
        return image
    interp = cv2.INTER_AREA if w > width else cv2.INTER_NEAREST
    return cv2.resize(image, (width, max(1, int(round(h * width / w)))), interpolation=interp)


def draw_detections(image: Optional[np.ndarray], boxes: Sequence[FusedDetection], full_size: tuple[int, int],
                    width: int) -> np.ndarray:
    """The frame (or a dark canvas of ``full_size`` (H, W) when there is no image) at ``width`` pixels,
    with each fused box (pixel coordinates of the full-size frame) in its target's colour and labelled
    ``class id score``."""
    H, W = full_size
    canvas = np.full((H, W, 3), 32, np.uint8) if image is None else image
    out = fit_width(canvas, width).copy()
    s = out.shape[1] / float(W)
    colors = instance_colors(np.array([b.target_id for b in boxes], dtype=np.int64)) if boxes else []
    for b, c in zip(boxes, colors):
        x0, y0, x1, y1 = (int(round(v * s)) for v in b.detection.xyxy)
        col = tuple(int(v) for v in c)
        cv2.rectangle(out, (x0, y0), (x1, y1), col, 2)
        text = f"{b.detection.class_name} #{b.target_id} {b.detection.score:.2f}"
        cv2.putText(out, text, (x0 + 2, max(10, y0 - 3)), cv2.FONT_HERSHEY_SIMPLEX, 0.4, col, 1, cv2.LINE_AA)
    return out
