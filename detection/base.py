"""The detector interface and the array helpers every detector shares (NMS, clipping, checks).

Every detector is called as ``detect(rgb, frame_index=None, timestamp=None)``:

- ``rgb``: HxWx3 uint8 image, RGB order.
- ``frame_index`` / ``timestamp`` (optional, keyword): identity of the frame. Detectors that
  look detections up (replay, simulated) need one of them; real CNN detectors ignore them.

and returns a list of :class:`detection.types.Detection` in pixel coordinates of ``rgb``, with
``class_name`` in the project's COCO-80 vocabulary and ``score`` in [0, 1].
"""

from __future__ import annotations

from typing import Optional, Protocol, Sequence, runtime_checkable

import numpy as np

from detection.types import Detection
from detection.vocabulary import COCO80


@runtime_checkable
class Detector(Protocol):
    """Anything that turns an RGB image into 2D boxes in the COCO-80 vocabulary."""

    #: short name of the detector (e.g. "nanodet")
    name: str
    #: the class names (COCO-80 vocabulary) this detector can output
    classes: tuple[str, ...]

    def detect(self, rgb: np.ndarray, frame_index: Optional[int] = None,
               timestamp: Optional[float] = None) -> list[Detection]:
        ...


def check_rgb(rgb: np.ndarray) -> np.ndarray:
    """Raise a clear error unless ``rgb`` is an HxWx3 uint8 image; return it unchanged."""
    if not isinstance(rgb, np.ndarray) or rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        desc = f"{type(rgb).__name__} {getattr(rgb, 'shape', '')} {getattr(rgb, 'dtype', '')}"
        raise ValueError(f"detector input must be an HxWx3 uint8 RGB image, got {desc}")
    return rgb


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise IoU of boxes ``a`` (N,4) and ``b`` (M,4), both xyxy pixels -> (N, M)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    x0 = np.maximum(a[:, None, 0], b[None, :, 0])
    y0 = np.maximum(a[:, None, 1], b[None, :, 1])
    x1 = np.minimum(a[:, None, 2], b[None, :, 2])
    y1 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    area_a = np.clip(a[:, 2] - a[:, 0], 0, None) * np.clip(a[:, 3] - a[:, 1], 0, None)
    area_b = np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def nms(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float,
        class_ids: Optional[np.ndarray] = None) -> np.ndarray:
    """Greedy non-maximum suppression; returns kept indices, highest score first.

    boxes: (N, 4) xyxy pixels; scores: (N,). With ``class_ids`` the suppression is per class
    (boxes of different classes never suppress each other: they are shifted apart by an offset
    larger than the image, the usual batched-NMS trick). The loop runs over kept boxes, each
    step vectorised over the remaining candidates.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    if len(boxes) == 0:
        return np.zeros(0, dtype=np.int64)
    if class_ids is not None:
        offset = (boxes.max() - boxes.min() + 1.0) * np.asarray(class_ids, dtype=np.float64)
        boxes = boxes + offset[:, None]
    order = np.argsort(-scores, kind="stable")
    keep = []
    while order.size:
        i = order[0]
        keep.append(i)
        if order.size == 1:
            break
        iou = box_iou(boxes[i:i + 1], boxes[order[1:]])[0]
        order = order[1:][iou <= iou_threshold]
    return np.asarray(keep, dtype=np.int64)


def clip_boxes(boxes: np.ndarray, width: int, height: int) -> np.ndarray:
    """Clip (N, 4) xyxy boxes to the image rectangle [0, width] x [0, height] (pixels)."""
    out = np.asarray(boxes, dtype=np.float64).copy()
    out[:, [0, 2]] = np.clip(out[:, [0, 2]], 0.0, float(width))
    out[:, [1, 3]] = np.clip(out[:, [1, 3]], 0.0, float(height))
    return out


def to_detections(boxes: np.ndarray, scores: np.ndarray, class_ids: np.ndarray,
                  names: Sequence[str] = COCO80, min_size: float = 1.0) -> list[Detection]:
    """Build Detection records from xyxy boxes, scores and COCO-80 ids (drops boxes < min_size px)."""
    out = []
    for (x0, y0, x1, y1), s, c in zip(np.asarray(boxes).tolist(), np.asarray(scores).tolist(),
                                      np.asarray(class_ids).tolist()):
        if x1 - x0 < min_size or y1 - y0 < min_size:
            continue
        out.append(Detection.from_xyxy(x0, y0, x1, y1, names[int(c)], int(c), min(max(s, 0.0), 1.0)))
    return out
