"""Test-time tiling: run a detector on the whole frame and on overlapping tiles, merge by NMS.

A detector with a fixed small input (NanoDet 416x416, SSD 300x300) sees a 640x480 frame shrunk by
~1.5-2x, so small desk objects (mouse, cup, keyboard seen from afar) shrink below what it finds.
Each tile is a crop of the frame resized to the model's input: objects in it appear larger.
Boxes from the tiles are shifted back to frame pixels and merged with the full-frame boxes by
per-class NMS; a tile box cut by an inner tile edge is dropped when the full frame has one of its
class overlapping it (it is a piece of a larger object).
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from detection.base import box_iou, nms
from detection.types import Detection


def tile_windows(width: int, height: int, cols: int, rows: int, overlap: float) -> list[tuple[int, int, int, int]]:
    """(x0, y0, x1, y1) pixel windows of a cols x rows grid whose neighbours overlap by
    ``overlap`` (fraction of a tile's size)."""
    tw = width / (cols - (cols - 1) * overlap)
    th = height / (rows - (rows - 1) * overlap)
    out = []
    for r in range(rows):
        for c in range(cols):
            x0 = int(round(c * tw * (1 - overlap)))
            y0 = int(round(r * th * (1 - overlap)))
            out.append((x0, y0, min(width, int(round(x0 + tw))), min(height, int(round(y0 + th)))))
    return out


class TiledDetector:
    """``inner`` on the full frame plus a cols x rows grid of tiles (overlap: fraction of a tile).

    nms_iou: IoU of the per-class NMS that merges full-frame and tile boxes. every: the tiles run
    on every ``every``-th call only (the first, then every ``every``-th), the other calls run the
    full frame alone. Costs 1 + cols x rows / every detector calls per frame on average.
    ``calls`` counts the calls so far (a resumed run restores it, so the schedule continues).
    """

    def __init__(self, inner, cols: int = 2, rows: int = 1, overlap: float = 0.25, nms_iou: float = 0.5,
                 every: int = 1) -> None:
        if cols < 1 or rows < 1 or cols * rows < 2:
            raise ValueError(f"TiledDetector: need a grid of at least 2 tiles, got {cols}x{rows}")
        if not 0 <= overlap < 1:
            raise ValueError(f"TiledDetector: overlap must be in [0, 1), got {overlap}")
        if int(every) < 1:
            raise ValueError(f"TiledDetector: every must be >= 1, got {every}")
        self.inner = inner
        self.cols, self.rows, self.overlap, self.nms_iou = cols, rows, overlap, nms_iou
        self.every = int(every)
        self.calls = 0
        self.name = f"{getattr(inner, 'name', 'detector')}+tiles{cols}x{rows}"
        self.classes = getattr(inner, "classes", ())

    def detect(self, rgb: np.ndarray, frame_index: Optional[int] = None,
               timestamp: Optional[float] = None) -> list[Detection]:
        h, w = rgb.shape[:2]
        full = list(self.inner.detect(rgb))
        tiled = self.calls % self.every == 0
        self.calls += 1
        if not tiled:
            return full
        cand = [(d, True) for d in full]
        for x0, y0, x1, y1 in tile_windows(w, h, self.cols, self.rows, self.overlap):
            for d in self.inner.detect(np.ascontiguousarray(rgb[y0:y1, x0:x1])):
                # cut by an inner tile edge (not the frame border): possibly a piece of an object
                cut = ((d.x_left <= 1 and x0 > 0) or (d.y_top <= 1 and y0 > 0)
                       or (d.x_left + d.width >= x1 - x0 - 1 and x1 < w) or (d.y_top + d.height >= y1 - y0 - 1 and y1 < h))
                cand.append((Detection(d.x_left + x0, d.y_top + y0, d.width, d.height, d.class_name, d.class_id,
                                       d.score, d.frame_index, dict(d.extras)), not cut))
        if not cand:
            return []
        xyxy = np.array([[d.x_left, d.y_top, d.x_left + d.width, d.y_top + d.height] for d, _ in cand])
        cls = np.array([d.class_id for d, _ in cand])
        whole = np.array([ok for _, ok in cand])
        if (~whole).any() and full:
            # a cut tile box that overlaps a full-frame box of its class is dropped
            iou = box_iou(xyxy[~whole], xyxy[: len(full)])
            same = cls[~whole][:, None] == cls[: len(full)][None, :]
            drop = ((iou > 0.1) & same).any(axis=1)
            idx = np.flatnonzero(~whole)[drop]
            keep_mask = np.ones(len(cand), dtype=bool)
            keep_mask[idx] = False
        else:
            keep_mask = np.ones(len(cand), dtype=bool)
        sel = np.flatnonzero(keep_mask)
        scores = np.array([cand[i][0].score for i in sel])
        keep = sel[nms(xyxy[sel], scores, self.nms_iou, cls[sel])]
        return [cand[i][0] for i in keep]


def find_tiled(detector) -> Optional[TiledDetector]:
    """The TiledDetector in a chain of wrappers (each holding the next as ``inner``), or None."""
    seen = 0
    while detector is not None and seen < 16:
        if isinstance(detector, TiledDetector):
            return detector
        detector, seen = getattr(detector, "inner", None), seen + 1
    return None
