"""Semantic segmentation metrics, exactly the paper's eq. 22-27 (§4.4).

n_ij = number of pixels of true class i predicted as class j; t_i = sum_j n_ij (pixels of class i).

- pixel accuracy (22)  = sum_i n_ii / sum_i t_i
- mean accuracy (23)   = (1 / n_cl) sum_i n_ii / t_i. Printed, eq. 23 reads (1/n_cl) sum n_ii / sum t_i,
  i.e. pixel accuracy divided by n_cl, which is garbled; we use the standard mean of per-class
  accuracies (Long et al., FCN, whose metrics the paper copies).
- IoU (24), per class  = n_ii / (t_i + sum_j n_ji - n_ii); mean IoU (25) its mean over classes.
- precision (26), per class = n_ii / sum_j n_ji (pixels predicted as i); mean precision (27).

Classes in the means (n_cl): the classes present in the ground truth (t_i > 0). A class that is
predicted but absent from the ground truth adds no IoU term (its IoU would be 0 by definition) and
no accuracy term; for precision it is also left out, and precision of a GT class never predicted
counts as 0. Background (label 0) is a class like the others in the main keys; the same means
without background are reported under ``*_no_background`` keys.

Labels are non-negative integers (class masks store class_id + 1, 0 = background). Pixels whose
ground truth equals ``ignore_label`` (if given) are skipped.
"""

from __future__ import annotations

import numpy as np


class ConfusionMatrix:
    """Accumulates n_ij over frames; ``matrix[i, j]`` = pixels of true class i predicted as j."""

    def __init__(self, num_classes: int = 81, ignore_label: int | None = None):
        if num_classes < 1:
            raise ValueError(f"ConfusionMatrix: num_classes must be >= 1, got {num_classes}")
        self.num_classes = num_classes
        self.ignore_label = ignore_label
        self.matrix = np.zeros((num_classes, num_classes), dtype=np.int64)

    def add(self, gt: np.ndarray, pred: np.ndarray) -> None:
        """Add one frame: gt and pred are equal-shape integer label images (vectorised bincount)."""
        gt = np.asarray(gt)
        pred = np.asarray(pred)
        if gt.shape != pred.shape:
            raise ValueError(f"ConfusionMatrix.add: ground truth {gt.shape} and prediction {pred.shape} differ in shape")
        g = gt.reshape(-1).astype(np.int64)
        p = pred.reshape(-1).astype(np.int64)
        if self.ignore_label is not None:
            keep = g != self.ignore_label
            g, p = g[keep], p[keep]
        k = self.num_classes
        if g.size and (g.min() < 0 or g.max() >= k or p.min() < 0 or p.max() >= k):
            raise ValueError(f"ConfusionMatrix.add: labels must lie in 0..{k - 1}, got gt {g.min()}..{g.max()}, "
                             f"prediction {p.min()}..{p.max()}")
        self.matrix += np.bincount(g * k + p, minlength=k * k).reshape(k, k)

    def metrics(self, class_names: list[str] | None = None) -> dict:
        return segmentation_metrics(self.matrix, class_names)


def confusion_matrix(gt: np.ndarray, pred: np.ndarray, num_classes: int = 81) -> np.ndarray:
    """n_ij of one pair of label images, (num_classes, num_classes) int64."""
    cm = ConfusionMatrix(num_classes)
    cm.add(gt, pred)
    return cm.matrix


def _safe_div(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.divide(a, b, out=np.zeros(np.shape(a), dtype=np.float64), where=np.asarray(b) > 0)


def segmentation_metrics(matrix: np.ndarray, class_names: list[str] | None = None) -> dict:
    """Eq. 22-27 from a confusion matrix n (K x K, rows = truth, columns = prediction).

    Returns a dict: pixel_accuracy, mean_accuracy, mean_iou, mean_precision (means over the n_cl
    classes present in the ground truth, background included), the same three means with the
    suffix ``_no_background`` (label 0 excluded), n_cl, and the per-class dicts ``accuracy``,
    ``iou`` and ``precision`` keyed by label (or by ``class_names[label]``), GT classes only.
    """
    n = np.asarray(matrix, dtype=np.float64)
    if n.ndim != 2 or n.shape[0] != n.shape[1]:
        raise ValueError(f"segmentation_metrics: confusion matrix must be square, got {n.shape}")
    nii = np.diag(n)
    t = n.sum(axis=1)          # t_i: pixels of true class i
    pred = n.sum(axis=0)       # sum_j n_ji: pixels predicted as i
    present = t > 0
    acc = _safe_div(nii, t)
    iou = _safe_div(nii, t + pred - nii)
    prec = _safe_div(nii, pred)
    total = t.sum()

    def mean(v: np.ndarray, sel: np.ndarray) -> float:
        return float(v[sel].mean()) if sel.any() else 0.0

    no_bg = present.copy()
    no_bg[0] = False
    key = (lambda i: class_names[i]) if class_names is not None else (lambda i: int(i))
    cls = np.flatnonzero(present)
    return {
        "pixel_accuracy": float(nii.sum() / total) if total > 0 else 0.0,
        "mean_accuracy": mean(acc, present),
        "mean_iou": mean(iou, present),
        "mean_precision": mean(prec, present),
        "mean_accuracy_no_background": mean(acc, no_bg),
        "mean_iou_no_background": mean(iou, no_bg),
        "mean_precision_no_background": mean(prec, no_bg),
        "n_cl": int(present.sum()),
        "accuracy": {key(i): float(acc[i]) for i in cls},
        "iou": {key(i): float(iou[i]) for i in cls},
        "precision": {key(i): float(prec[i]) for i in cls},
    }


def pixel_accuracy(matrix: np.ndarray) -> float:
    """Eq. 22."""
    return segmentation_metrics(matrix)["pixel_accuracy"]


def mean_accuracy(matrix: np.ndarray) -> float:
    """Eq. 23, read as the mean of per-class accuracies n_ii / t_i (see module docstring)."""
    return segmentation_metrics(matrix)["mean_accuracy"]


def mean_iou(matrix: np.ndarray) -> float:
    """Eq. 25."""
    return segmentation_metrics(matrix)["mean_iou"]


def mean_precision(matrix: np.ndarray) -> float:
    """Eq. 27."""
    return segmentation_metrics(matrix)["mean_precision"]
