"""Detection metrics: micro precision, recall and F-measure at IoU >= 0.7 (paper §4.3, eq. 19-21),
and a track-persistence (flicker) measure for runs without ground-truth boxes.

Boxes may be any mix of records with attributes or dicts with keys ``x_left, y_top, width, height``
(pixels) and a class (``class_name``, or ``label`` for target-map boxes); GT dicts may carry a
``visibility`` in [0, 1]. Per-frame collections are ``{frame_index: [boxes]}`` or a sequence
indexed by processed-frame order.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

from objectfusion.targets.boxes import greedy_match, iou_matrix


def _get(box: Any, *names: str):
    for n in names:
        if isinstance(box, Mapping):
            if n in box:
                return box[n]
        elif hasattr(box, n):
            return getattr(box, n)
    raise KeyError(f"box {box!r} has none of the fields {names}")


def _xyxy(boxes: Sequence[Any]) -> np.ndarray:
    if len(boxes) == 0:
        return np.zeros((0, 4))
    a = np.array([[float(_get(b, "x_left")), float(_get(b, "y_top")), float(_get(b, "width")), float(_get(b, "height"))]
                  for b in boxes])
    a[:, 2:] += a[:, :2]
    return a


def _classes(boxes: Sequence[Any]) -> list[str]:
    return [str(_get(b, "class_name", "label")) for b in boxes]


def _frames(by_frame: Mapping[int, Sequence[Any]] | Sequence[Sequence[Any]]) -> dict[int, Sequence[Any]]:
    if isinstance(by_frame, Mapping):
        return {int(k): v for k, v in by_frame.items()}
    return dict(enumerate(by_frame))


def match_boxes(pred: Sequence[Any], gt: Sequence[Any], iou_threshold: float = 0.7, method: str = "hungarian") -> list[tuple[int, int]]:
    """One-to-one matches (pred index, gt index) of same-class pairs with IoU >= ``iou_threshold``.

    ``hungarian`` maximises the number of matches, then their total IoU
    (scipy.optimize.linear_sum_assignment); ``greedy`` takes pairs by descending IoU.
    """
    if len(pred) == 0 or len(gt) == 0:
        return []
    iou = iou_matrix(_xyxy(pred), _xyxy(gt))
    pc, gc = np.array(_classes(pred), dtype=object), np.array(_classes(gt), dtype=object)
    allowed = (iou >= iou_threshold) & (pc[:, None] == gc[None, :])
    if method == "greedy":
        return greedy_match(iou, allowed)
    if method != "hungarian":
        raise ValueError(f"match_boxes: method must be 'hungarian' or 'greedy', got {method!r}")
    if not allowed.any():
        return []
    # cardinality first (1000 per match), IoU second; disallowed pairs cost 0 and are filtered out
    cost = np.where(allowed, -(1000.0 + iou), 0.0)
    rows, cols = linear_sum_assignment(cost)
    return [(int(r), int(c)) for r, c in zip(rows, cols) if allowed[r, c]]


def prf(tp: int, fp: int, fn: int) -> dict:
    """Eq. 19-21; 0 where a denominator is 0."""
    precision = tp / (tp + fp) if tp + fp else 0.0
    recall = tp / (tp + fn) if tp + fn else 0.0
    f = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    return {"precision": precision, "recall": recall, "f": f, "tp": tp, "fp": fp, "fn": fn}


def detection_scores(
    pred_by_frame: Mapping[int, Sequence[Any]] | Sequence[Sequence[Any]],
    gt_by_frame: Mapping[int, Sequence[Any]] | Sequence[Sequence[Any]],
    iou: float = 0.7,
    skip_first: int = 10,
    method: str = "hungarian",
    min_gt_visibility: float = 0.0,
) -> dict:
    """Micro precision / recall / F-measure (eq. 19-21) over the frames of ``pred_by_frame``.

    Frames are taken in index order; the first ``skip_first`` of them are excluded (the paper skips
    the first 10). Per frame, predictions are matched one-to-one to GT boxes of the same class with
    IoU >= ``iou``; TP, FP (unmatched predictions) and FN (unmatched GT) are summed over frames.
    GT boxes with ``visibility`` < ``min_gt_visibility`` are left out (0 keeps all).
    Every evaluated frame must have an entry in ``gt_by_frame`` (possibly empty).
    Returns dict(precision, recall, f, tp, fp, fn, frames).
    """
    preds, gts = _frames(pred_by_frame), _frames(gt_by_frame)
    frames = sorted(preds)[max(0, int(skip_first)):]
    tp = fp = fn = 0
    for k in frames:
        if k not in gts:
            raise KeyError(f"detection_scores: no ground-truth entry for frame {k}")
        gt = [g for g in gts[k] if _visibility(g) >= min_gt_visibility]
        pred = list(preds[k])
        m = len(match_boxes(pred, gt, iou, method))
        tp += m
        fp += len(pred) - m
        fn += len(gt) - m
    out = prf(tp, fp, fn)
    out["frames"] = len(frames)
    return out


def _visibility(box: Any) -> float:
    """A GT box's visibility ratio; 1 when it has none."""
    v = box.get("visibility", 1.0) if isinstance(box, Mapping) else getattr(box, "visibility", 1.0)
    return float(v)


def chain_tracks(boxes_by_frame: Mapping[int, Sequence[Any]] | Sequence[Sequence[Any]], iou: float = 0.5) -> dict[int, list[int]]:
    """Track ids for raw (untracked) boxes: a box continues the track of the same-class box of the
    previous processed frame it overlaps with IoU >= ``iou`` (one-to-one, greedy by IoU), else it
    starts a new track. Returns {frame_index: [track id per box]}."""
    frames = _frames(boxes_by_frame)
    out: dict[int, list[int]] = {}
    prev: Sequence[Any] = []
    prev_ids: list[int] = []
    next_id = 0
    for k in sorted(frames):
        cur = list(frames[k])
        ids = [-1] * len(cur)
        for i, j in match_boxes(cur, prev, iou, "greedy"):
            ids[i] = prev_ids[j]
        for i in range(len(cur)):
            if ids[i] < 0:
                ids[i], next_id = next_id, next_id + 1
        out[k] = ids
        prev, prev_ids = cur, ids
    return out


def track_persistence(track_ids_by_frame: Mapping[int, Sequence[int]] | Sequence[Sequence[int]], min_length: int = 10) -> dict:
    """Fraction of tracks present in at least ``min_length`` consecutive processed frames.

    track_ids_by_frame: per processed frame (in index order) the track ids of the boxes reported
    (fused: target ids; raw: ids from ``chain_tracks``). Returns dict(fraction, n_tracks,
    n_persistent, mean_longest_run)."""
    frames = _frames(track_ids_by_frame)
    order = sorted(frames)
    run: dict[int, int] = {}
    longest: dict[int, int] = {}
    for k in order:
        present = set(int(i) for i in frames[k])
        for t in list(run):
            if t not in present:
                del run[t]
        for t in present:
            run[t] = run.get(t, 0) + 1
            longest[t] = max(longest.get(t, 0), run[t])
    n = len(longest)
    n_p = sum(1 for v in longest.values() if v >= min_length)
    return {"fraction": n_p / n if n else 0.0, "n_tracks": n, "n_persistent": n_p,
            "mean_longest_run": float(np.mean(list(longest.values()))) if n else 0.0}
