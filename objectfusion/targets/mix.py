"""Algorithm 2 of the paper: MIX two target maps with ``reward`` (eq. 8) and ``punish`` (eq. 9)."""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from objectfusion.targets.boxes import Box, boxes_xywh, greedy_match, iou_matrix, labels_equal, xywh_to_xyxy


def _merged_id(a: int, b: int) -> int:
    """The id a rewarded pair keeps: the older (smaller) existing id; -1 when neither has one."""
    ids = [i for i in (a, b) if i >= 0]
    return min(ids) if ids else -1


def _mutual_centres(a_xywh: np.ndarray, b_xywh: np.ndarray) -> np.ndarray:
    """(N, M) bool: the centre of A[i] lies inside B[j] and the centre of B[j] inside A[i]."""
    ca = a_xywh[:, :2] + 0.5 * a_xywh[:, 2:]
    cb = b_xywh[:, :2] + 0.5 * b_xywh[:, 2:]

    def inside(c, box):  # c (P, 2) points, box (Q, 4) -> (P, Q)
        return ((c[:, None, 0] >= box[None, :, 0]) & (c[:, None, 0] <= box[None, :, 0] + box[None, :, 2])
                & (c[:, None, 1] >= box[None, :, 1]) & (c[:, None, 1] <= box[None, :, 1] + box[None, :, 3]))

    return inside(ca, b_xywh) & inside(cb, a_xywh).T


def _contained_fraction(a_xywh: np.ndarray, b_xywh: np.ndarray) -> np.ndarray:
    """(N, M): area of A[i] ∩ B[j] over the smaller of the two areas (0 for empty boxes)."""
    a, b = xywh_to_xyxy(a_xywh), xywh_to_xyxy(b_xywh)
    iw = np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0])
    ih = np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1])
    inter = np.clip(iw, 0.0, None) * np.clip(ih, 0.0, None)
    smaller = np.minimum((a_xywh[:, 2] * a_xywh[:, 3])[:, None], (b_xywh[:, 2] * b_xywh[:, 3])[None, :])
    return np.where(smaller > 0, inter / np.maximum(smaller, 1e-12), 0.0)


def reward(box_a: Box, box_b: Box, theta_conf: float) -> Box:
    """reward(boxA, boxB), eq. 8: the pair's mean geometry with a raised score.

    Geometry: the mean of x_left, y_top, width and height of the two boxes (pixels).
    Score: eq. 8 is garbled in the paper ("frac(score_A + score_B) theta_conf"); it is read here as
    ``min(1, theta_conf * (score_A + score_B) / 2)`` -- the mean score raised by theta_conf
    (1.06 in the paper) and capped at 1 as the text says ("the maximum for the score of a box is 1").
    Label and class id are box A's (the target map relabels its boxes with each target's fused
    class afterwards); the CNN observation (obs_*) travels with the pair; the target id is the older
    (smaller) of the two existing ids, so a target keeps its identity when it is re-observed.
    """
    score = min(1.0, theta_conf * 0.5 * (box_a.score + box_b.score))
    # the CNN observation the pair carries (the higher-scored one if both are observed)
    obs = box_a if box_a.observed and (not box_b.observed or box_a.obs_score >= box_b.obs_score) else box_b
    return Box(
        x_left=0.5 * (box_a.x_left + box_b.x_left),
        y_top=0.5 * (box_a.y_top + box_b.y_top),
        width=0.5 * (box_a.width + box_b.width),
        height=0.5 * (box_a.height + box_b.height),
        score=score,
        label=box_a.label,
        class_id=box_a.class_id if box_a.class_id >= 0 else box_b.class_id,
        target_id=_merged_id(box_a.target_id, box_b.target_id),
        in_view=box_a.in_view or box_b.in_view,
        observed=box_a.observed or box_b.observed,
        obs_label=obs.obs_label,
        obs_class_id=obs.obs_class_id,
        obs_score=obs.obs_score,
    )


def punish(box: Box, theta_pun: float) -> Box:
    """punish / decay, eq. 9: same geometry, score multiplied by theta_pun (0.94 in the paper)."""
    return Box(box.x_left, box.y_top, box.width, box.height, box.score * theta_pun, box.label, box.class_id,
               box.target_id, box.in_view, box.observed, box.obs_label, box.obs_class_id, box.obs_score)


def mix(
    map_a: Sequence[Box],
    map_b: Sequence[Box],
    iou_threshold: float,
    theta_conf: float,
    theta_pun_a: float,
    theta_pun_b: float,
    removal_threshold: float,
    compatible: Callable[[Sequence[str], Sequence[str]], np.ndarray] = labels_equal,
    centre_min_iou: float = 1.0,
    centre_max_px: float = float("inf"),
    contain_min: float = 2.0,
    contain_min_iou: float = 0.0,
) -> list[Box]:
    """Map_C = MIX(Map_A, Map_B), Algorithm 2.

    Pairs (boxA, boxB) with compatible labels (``compatible(labels_a, labels_b)`` -> (N, M) bool;
    the paper's rule, the default, is the same label) and IoU(boxA, boxB) > ``iou_threshold`` are rewarded
    (eq. 8). Algorithm 2 does not say what happens when a box overlaps several others; here the
    matching is one-to-one, greedy by descending IoU (ties by index), so it is deterministic.
    Every unmatched box of A is punished with ``theta_pun_a`` and every unmatched box of B with
    ``theta_pun_b`` (eq. 9; pass 1.0 to keep a map unchanged, as the paper does when mixing Map_tmp
    with Map_local). Boxes whose score falls below ``removal_threshold`` are dropped.

    A pair whose IoU is at most ``iou_threshold`` is still rewarded when each box's centre lies
    inside the other box and their IoU exceeds ``centre_min_iou`` (this project's: the box of a
    small object -- a mouse, 30 px -- loses half its IoU to a few pixels of prediction error;
    the default 1.0 disables it, the paper's rule); only pairs of boxes both smaller than
    ``centre_max_px`` (square root of the area, pixels): a large box's shifted duplicate has its
    centre inside it too.

    A pair is also rewarded when at least ``contain_min`` of the smaller box's area lies inside
    the larger one and their IoU exceeds ``contain_min_iou`` (> 1 disables, the default): a large
    object whose labelled surfels cover only part of it (a desk behind chairs) projects a box
    well inside its detection, and a missed association starts a second target for it.

    Output order: for each box of A in order, its rewarded or punished box; then B's unmatched boxes
    in order.
    """
    if iou_threshold < 0 or iou_threshold >= 1:
        raise ValueError(f"mix: iou_threshold must be in [0, 1), got {iou_threshold}")
    a, b = list(map_a), list(map_b)
    partner = [-1] * len(a)
    matched_b = np.zeros(len(b), dtype=bool)
    if a and b:
        iou = iou_matrix(xywh_to_xyxy(boxes_xywh(a)), xywh_to_xyxy(boxes_xywh(b)))
        overlap = iou > iou_threshold
        if centre_min_iou < iou_threshold:
            xa, xb = boxes_xywh(a), boxes_xywh(b)
            small = (np.sqrt(xa[:, 2] * xa[:, 3])[:, None] < centre_max_px) & (np.sqrt(xb[:, 2] * xb[:, 3])[None, :] < centre_max_px)
            overlap |= (iou > centre_min_iou) & small & _mutual_centres(xa, xb)
        if contain_min <= 1.0:
            overlap |= (iou > contain_min_iou) & (_contained_fraction(boxes_xywh(a), boxes_xywh(b)) >= contain_min)
        allowed = overlap & compatible([x.label for x in a], [x.label for x in b])
        for i, j in greedy_match(iou, allowed):
            partner[i] = j
            matched_b[j] = True
    out: list[Box] = []
    for i, box_a in enumerate(a):
        j = partner[i]
        out.append(reward(box_a, b[j], theta_conf) if j >= 0 else punish(box_a, theta_pun_a))
    out.extend(punish(box_b, theta_pun_b) for j, box_b in enumerate(b) if not matched_b[j])
    return [x for x in out if x.score >= removal_threshold]
