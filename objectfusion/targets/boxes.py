"""2D target boxes (paper eq. 2-6) and vectorised Intersection over Union (eq. 7).

A box is axis-aligned, in image pixels of one frame: (x_left, y_top) is its top-left corner
(column, row), width and height its size. The four corners are eq. 3-6:
(x_left, y_top), (x_left, y_top + height), (x_left + width, y_top), (x_left + width, y_top + height).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

from detection.types import Detection


@dataclass(slots=True)
class Box:
    """One element of a target map (the paper's ``boxl``, eq. 2) plus its identity.

    Treated as immutable: reward, punish and mix return new boxes and never modify their inputs
    (not frozen only because frozen dataclasses are ~5x slower to build, and the map builds
    hundreds per frame).

    x_left, y_top, width, height: pixels in the image of the frame the box belongs to.
    score: confidence in [0, 1]. label: class name (project vocabulary); class_id its id.
    target_id: id of the global target the box belongs to; -1 for a CNN box not yet assigned.
    in_view: False for a Map_tmp box (a target outside the current view or hidden, carried through
    MIX untouched) and for a predicted target that the depth shows absent; such a box is never
    reported unless a reward with an in-view box makes it in view.
    observed: the box is, or has been rewarded with, a CNN box of the current frame (provenance
    that the target map uses to count confirmations and to refresh 3D centres).
    obs_label / obs_class_id / obs_score: the class and score of that CNN box ("", -1, 0 when not
    observed): the class evidence the target map adds to the target's class distribution.
    """

    x_left: float
    y_top: float
    width: float
    height: float
    score: float
    label: str
    class_id: int = -1
    target_id: int = -1
    in_view: bool = True
    observed: bool = False
    obs_label: str = ""
    obs_class_id: int = -1
    obs_score: float = 0.0

    @property
    def x_right(self) -> float:
        return self.x_left + self.width

    @property
    def y_bottom(self) -> float:
        return self.y_top + self.height

    @property
    def xyxy(self) -> tuple[float, float, float, float]:
        """(x_left, y_top, x_right, y_bottom) in pixels."""
        return (self.x_left, self.y_top, self.x_left + self.width, self.y_top + self.height)

    @property
    def xywh(self) -> tuple[float, float, float, float]:
        return (self.x_left, self.y_top, self.width, self.height)

    @property
    def center(self) -> tuple[float, float]:
        """Box centre (u, v) in pixels."""
        return (self.x_left + 0.5 * self.width, self.y_top + 0.5 * self.height)

    def with_(self, **changes) -> "Box":
        """A copy with some fields changed."""
        b = Box(self.x_left, self.y_top, self.width, self.height, self.score, self.label, self.class_id,
                self.target_id, self.in_view, self.observed, self.obs_label, self.obs_class_id, self.obs_score)
        for name, value in changes.items():
            setattr(b, name, value)
        return b

    @classmethod
    def from_detection(cls, det: Detection, target_id: int = -1) -> "Box":
        return cls(float(det.x_left), float(det.y_top), float(det.width), float(det.height),
                   float(det.score), det.class_name, int(det.class_id), int(target_id), observed=True,
                   obs_label=det.class_name, obs_class_id=int(det.class_id), obs_score=float(det.score))

    def to_detection(self, frame_index: int = -1) -> Detection:
        """The box as a ``Detection``; the target id travels in ``extras['target_id']``."""
        return Detection(self.x_left, self.y_top, self.width, self.height, self.label, self.class_id,
                         self.score, frame_index, extras={"target_id": self.target_id})

    def to_dict(self) -> dict:
        return {"x_left": self.x_left, "y_top": self.y_top, "width": self.width, "height": self.height,
                "class_name": self.label, "class_id": self.class_id, "score": self.score,
                "target_id": self.target_id}


def boxes_xywh(boxes: Sequence[Box]) -> np.ndarray:
    """(N, 4) float64 array of (x_left, y_top, width, height) in pixels."""
    if len(boxes) == 0:
        return np.zeros((0, 4))
    return np.array([(b.x_left, b.y_top, b.width, b.height) for b in boxes], dtype=np.float64)


def xywh_to_xyxy(xywh: np.ndarray) -> np.ndarray:
    """(N, 4) (x_left, y_top, width, height) -> (N, 4) (x_left, y_top, x_right, y_bottom)."""
    xywh = np.asarray(xywh, dtype=np.float64).reshape(-1, 4)
    return np.concatenate([xywh[:, :2], xywh[:, :2] + xywh[:, 2:]], axis=1)


def iou_matrix(a_xyxy: np.ndarray, b_xyxy: np.ndarray) -> np.ndarray:
    """Intersection over Union (eq. 7) of every box in A with every box in B.

    a_xyxy: (N, 4), b_xyxy: (M, 4) as (x_left, y_top, x_right, y_bottom) in pixels.
    Returns (N, M) float64 in [0, 1]; a pair whose union has zero area gets IoU 0.
    """
    a = np.asarray(a_xyxy, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b_xyxy, dtype=np.float64).reshape(-1, 4)
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    iw = np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0])
    ih = np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1])
    inter = np.clip(iw, 0.0, None) * np.clip(ih, 0.0, None)
    area_a = np.clip(a[:, 2] - a[:, 0], 0.0, None) * np.clip(a[:, 3] - a[:, 1], 0.0, None)
    area_b = np.clip(b[:, 2] - b[:, 0], 0.0, None) * np.clip(b[:, 3] - b[:, 1], 0.0, None)
    union = area_a[:, None] + area_b[None, :] - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        iou = np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)
    return iou


def box_iou(a: Box, b: Box) -> float:
    """IoU (eq. 7) of two boxes."""
    return float(iou_matrix(np.array([a.xyxy]), np.array([b.xyxy]))[0, 0])


def greedy_match(score: np.ndarray, allowed: np.ndarray) -> list[tuple[int, int]]:
    """One-to-one matching of rows to columns, greedily by descending ``score``.

    score: (N, M) pair quality (e.g. IoU); allowed: (N, M) bool, pairs that may be matched.
    Ties are broken by row then column index, so the result is deterministic.
    Returns the (row, col) pairs in the order they were chosen.
    """
    rows, cols = np.nonzero(allowed)
    if len(rows) == 0:
        return []
    # lexsort: last key is primary -> sort by -score, then row, then col
    order = np.lexsort((cols, rows, -score[rows, cols]))
    used_r = np.zeros(score.shape[0], dtype=bool)
    used_c = np.zeros(score.shape[1], dtype=bool)
    pairs: list[tuple[int, int]] = []
    for k in order:  # loop over candidate pairs (a handful per frame), not pixels
        r, c = int(rows[k]), int(cols[k])
        if not used_r[r] and not used_c[c]:
            used_r[r] = used_c[c] = True
            pairs.append((r, c))
    return pairs


def labels_equal(a: Iterable[str], b: Iterable[str]) -> np.ndarray:
    """(N, M) bool: label of A[i] equals label of B[j]."""
    la, lb = list(a), list(b)
    if not la or not lb:
        return np.zeros((len(la), len(lb)), dtype=bool)
    codes: dict[str, int] = {}
    ca = np.array([codes.setdefault(x, len(codes)) for x in la])
    cb = np.array([codes.setdefault(x, len(codes)) for x in lb])
    return ca[:, None] == cb[None, :]
