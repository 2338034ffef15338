"""Micro precision / recall of detections against ground-truth boxes (ObjectFusion eq. 19-21).

A detection is a true positive when it has the ground-truth box's class and IoU >= iou_threshold
(0.7 in the paper, after Faster R-CNN); each ground-truth box is matched at most once, greedily in
order of decreasing detection score.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from detection.base import box_iou
from detection.types import Detection


@dataclass
class MatchCounts:
    """True positives, false positives and false negatives (missed ground-truth boxes)."""

    tp: int = 0
    fp: int = 0
    fn: int = 0

    def __iadd__(self, other: "MatchCounts") -> "MatchCounts":
        self.tp += other.tp
        self.fp += other.fp
        self.fn += other.fn
        return self

    @property
    def precision(self) -> float:
        """tp / (tp + fp); 0 when nothing was detected."""
        return self.tp / (self.tp + self.fp) if self.tp + self.fp else 0.0

    @property
    def recall(self) -> float:
        """tp / (tp + fn); 0 when there is no ground truth."""
        return self.tp / (self.tp + self.fn) if self.tp + self.fn else 0.0

    @property
    def f_measure(self) -> float:
        p, r = self.precision, self.recall
        return 2 * p * r / (p + r) if p + r else 0.0


def match_detections(detections: Sequence[Detection], ground_truth: Sequence[Detection],
                     iou_threshold: float = 0.7) -> MatchCounts:
    """Count tp / fp / fn of one frame's ``detections`` against its ``ground_truth`` boxes."""
    if not detections or not ground_truth:
        return MatchCounts(0, len(detections), len(ground_truth))
    iou = box_iou(np.array([d.xyxy for d in detections]), np.array([g.xyxy for g in ground_truth]))
    same_class = np.array([d.class_name for d in detections])[:, None] == \
        np.array([g.class_name for g in ground_truth])[None, :]
    iou = np.where(same_class, iou, 0.0)
    taken = np.zeros(len(ground_truth), dtype=bool)
    tp = 0
    for i in np.argsort([-d.score for d in detections], kind="stable"):
        candidates = np.where(taken, -1.0, iou[i])
        j = int(candidates.argmax())
        if candidates[j] >= iou_threshold:
            taken[j] = True
            tp += 1
    return MatchCounts(tp, len(detections) - tp, len(ground_truth) - tp)
