"""Micro precision / recall / F-measure at IoU >= 0.7 (eq. 19-21) and track persistence, by hand."""

from __future__ import annotations

import pytest

from objectfusion.metrics.detection import chain_tracks, detection_scores, match_boxes, prf, track_persistence
from objectfusion.targets.boxes import Box


def g(x, y, w, h, c="chair", **kw):
    return {"x_left": x, "y_top": y, "width": w, "height": h, "class_name": c, **kw}


def test_prf_equations():
    r = prf(6, 2, 4)
    assert r["precision"] == pytest.approx(0.75) and r["recall"] == pytest.approx(0.6)
    assert r["f"] == pytest.approx(2 * 0.75 * 0.6 / 1.35)
    assert prf(0, 0, 0)["f"] == 0.0


def test_hand_computed_frame():
    gt = [g(0, 0, 100, 100, "person"), g(200, 0, 100, 100, "chair")]
    pred = [
        Box(10, 0, 100, 100, 0.9, "person"),  # IoU 90/110 = 0.82: TP
        g(250, 0, 100, 100, "chair"),  # IoU 50/150 = 0.33: FP, and the chair is a FN
        g(0, 0, 100, 100, "cup"),  # right place, wrong class: FP
    ]
    r = detection_scores({0: pred}, {0: gt}, iou=0.7, skip_first=0)
    assert (r["tp"], r["fp"], r["fn"]) == (1, 2, 1)
    assert r["precision"] == pytest.approx(1 / 3) and r["recall"] == pytest.approx(0.5)


def test_iou_threshold_is_inclusive_and_matching_one_to_one():
    gt = [g(0, 0, 100, 10)]
    pred = [g(0, 0, 70, 10)]  # IoU = 700 / 1000 = 0.7 exactly
    assert detection_scores([pred], [gt], iou=0.7, skip_first=0)["tp"] == 1
    dup = [g(0, 0, 100, 10), g(1, 0, 100, 10)]  # two predictions on one GT: one TP, one FP
    r = detection_scores([dup], [gt], skip_first=0)
    assert (r["tp"], r["fp"], r["fn"]) == (1, 1, 0)


def test_hungarian_beats_greedy_where_greedy_is_suboptimal():
    gt = [g(0, 0, 100, 100), g(15, 0, 100, 100)]
    pred = [g(5, 0, 100, 100), g(-15, 0, 100, 100)]
    # IoU(p0, g0) = 0.905, IoU(p0, g1) = 0.818, IoU(p1, g0) = 0.739, IoU(p1, g1) = 0.538
    assert len(match_boxes(pred, gt, 0.7, "greedy")) == 1
    assert sorted(match_boxes(pred, gt, 0.7, "hungarian")) == [(0, 1), (1, 0)]
    assert detection_scores([pred], [gt], skip_first=0)["tp"] == 2
    assert detection_scores([pred], [gt], skip_first=0, method="greedy")["tp"] == 1


def test_skip_first_frames_and_accumulation():
    gt = {k: [g(0, 0, 10, 10)] for k in range(0, 40, 4)}
    pred = {k: ([g(0, 0, 10, 10)] if k >= 12 else [g(50, 50, 10, 10)]) for k in range(0, 40, 4)}
    r = detection_scores(pred, gt, skip_first=3)  # frames 0, 4, 8 are skipped
    assert (r["tp"], r["fp"], r["fn"], r["frames"]) == (7, 0, 0, 7)
    r = detection_scores(pred, gt, skip_first=0)
    assert (r["tp"], r["fp"], r["fn"]) == (7, 3, 3)
    with pytest.raises(KeyError, match="frame 40"):
        detection_scores({40: []}, gt, skip_first=0)


def test_gt_visibility_filter():
    gt = [g(0, 0, 10, 10, visibility=0.9), g(50, 0, 10, 10, visibility=0.05)]
    r = detection_scores([[g(0, 0, 10, 10)]], [gt], skip_first=0, min_gt_visibility=0.1)
    assert (r["tp"], r["fp"], r["fn"]) == (1, 0, 0)


def test_chain_tracks_and_persistence():
    frames = {k: [g(2 * k, 0, 50, 50), g(300, 300, 20, 20, "cup")] if k % 6 else [g(2 * k, 0, 50, 50)] for k in range(12)}
    ids = chain_tracks(frames, iou=0.5)
    assert {i[0] for i in ids.values()} == {0}  # the slowly moving chair is one track
    cups = [i[1] for k, i in sorted(ids.items()) if len(i) > 1]
    assert len(set(cups)) == 2  # the cup vanishes at frame 6: two tracks, frames 1-5 and 7-11
    p = track_persistence(ids, min_length=10)
    assert (p["n_tracks"], p["n_persistent"]) == (3, 1) and p["fraction"] == pytest.approx(1 / 3)
    fused = [[0, 1]] * 12
    assert track_persistence(fused, min_length=10)["fraction"] == 1.0
    gaps = [[0]] * 5 + [[]] + [[0]] * 5
    assert track_persistence(gaps, min_length=10)["fraction"] == 0.0  # runs of 5 are not 10 consecutive
