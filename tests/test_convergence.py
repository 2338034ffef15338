"""Convergence of per-object segmentation IoU (issue 6 §4): matching, IoU and frame counts by hand."""

import numpy as np
import pytest

from objectfusion.metrics.convergence import (
    InstanceOverlap, convergence, frames_to_converge, frames_to_first_pass, match_targets, object_ious,
    track_object_ious,
)


def test_frames_to_converge_counts_until_the_final_run_above_threshold():
    # passes at frame 3, dips at 5, above for good from frame 6
    x = [0.1, 0.5, 0.72, 0.8, 0.6, 0.71, 0.9, 0.95]
    assert frames_to_first_pass(x) == 3
    assert frames_to_converge(x) == 6
    assert frames_to_converge([0.9, 0.8, 0.75]) == 1
    assert frames_to_converge([0.7]) == 1  # "passes" = reaches the threshold
    assert frames_to_converge([0.9, 0.9, 0.5]) is None  # fell below at the end: never converged
    assert frames_to_first_pass([0.9, 0.9, 0.5]) == 1
    assert frames_to_converge([]) is None and frames_to_first_pass([]) is None
    assert frames_to_converge([0.2, float("nan"), 0.8]) == 3  # NaN counts as below
    assert frames_to_converge([0.2, 0.5, 0.6], threshold=0.5) == 2


def test_convergence_summary_median_mean_and_never():
    records = {
        1: [0.0, 0.3, 0.75, 0.8],          # converges at 3
        2: [0.8, 0.9],                     # 1
        3: [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.65, 0.68, 0.69, 0.71, 0.9],  # 10
        4: [0.2, 0.75, 0.4],               # never (first pass 2)
        5: [],                             # never visible: left out
    }
    s = convergence(records)
    assert sorted(s.objects) == [1, 2, 3, 4]
    assert [s.objects[o].frames_to_converge for o in (1, 2, 3, 4)] == [3, 1, 10, None]
    assert [s.objects[o].frames_to_first_pass for o in (1, 2, 3, 4)] == [3, 1, 10, 2]
    assert s.never == [4]
    assert s.median_frames_to_converge == 3.0
    assert s.mean_frames_to_converge == pytest.approx(14 / 3)
    assert s.median_frames_to_first_pass == 2.5
    assert s.objects[4].visible_frames == 3 and s.objects[4].best_iou == 0.75 and s.objects[4].final_iou == 0.4
    d = s.to_dict()
    assert d["objects"]["3"]["frames_to_converge"] == 10 and d["never"] == [4]
    with pytest.raises(ValueError, match="threshold"):
        convergence(records, threshold=0.0)


def _frame(h=10, w=10):
    return np.zeros((h, w), np.int32), np.zeros((h, w), np.uint16)


def test_matching_is_by_maximum_overlap_background_included():
    pred, gt = _frame()
    gt[0:4, 0:4] = 1         # object 1: 16 px
    gt[5:10, 5:10] = 2       # object 2: 25 px
    pred[0:4, 0:3] = 7       # target 7: 12 px on object 1
    pred[0:4, 3:5] = 8       # target 8: 4 px on object 1, 4 px on background -> tie, smaller id (0) wins
    pred[5:10, 5:10] = 9     # target 9: all of object 2 ...
    pred[5:10, 0:5] = 9      # ... and 25 px of background
    pred[5:6, 5:10] = 10     # target 10: 5 px of object 2 (overrides 9 there): 9 keeps 20 < 25 -> unmatched
    ov = InstanceOverlap()
    ov.add(pred, gt)
    assert ov.counts[(7, 1)] == 12 and ov.counts[(8, 1)] == 4 and ov.counts[(8, 0)] == 4
    assert ov.counts[(9, 2)] == 20 and ov.counts[(9, 0)] == 25 and ov.counts[(10, 2)] == 5
    assert match_targets(ov) == {7: 1, 10: 2}
    # accumulated over frames: a second frame where target 9 sits on object 2 flips it
    pred2, gt2 = _frame()
    gt2[0:10, 0:3] = 2
    pred2[0:10, 0:3] = 9
    ov.add(pred2, gt2)
    assert match_targets(ov) == {7: 1, 9: 2, 10: 2}


def test_object_iou_is_the_union_of_matched_targets_against_ground_truth():
    pred, gt = _frame()
    gt[0:4, 0:4] = 1          # 16 px
    gt[6:10, 6:10] = 2        # 16 px
    gt[9, 0] = 3              # 1 px: below min_pixels
    pred[0:4, 0:2] = 5        # 8 px on object 1
    pred[0:4, 2:6] = 6        # 8 px on object 1, 8 px beside it
    pred[6:8, 6:10] = 4       # 8 px on object 2, but target 4 is not matched
    ious = object_ious(pred, gt, {5: 1, 6: 1}, min_pixels=2)
    # object 1: P = 24 px, G = 16 px, P ∩ G = 16 -> 16 / 24; object 2 visible, nothing matched -> 0
    assert ious == pytest.approx({1: 16 / 24, 2: 0.0})
    assert 3 not in ious
    # restricting the objects scored, and an object id absent from the frame
    assert object_ious(pred, gt, {5: 1, 6: 1}, objects=[1, 9], min_pixels=2) == pytest.approx({1: 16 / 24})
    # pixels of a target matched to object 1 that lie on object 2 count against object 1 only
    pred[6:10, 6:8] = 5
    ious = object_ious(pred, gt, {5: 1, 6: 1, 4: 2}, min_pixels=2)
    assert ious[1] == pytest.approx(16 / 32)
    assert ious[2] == pytest.approx(4 / 16)  # target 4 keeps 4 px of object 2's 16
    with pytest.raises(ValueError, match="shape"):
        object_ious(pred[:5], gt, {})
    with pytest.raises(ValueError, match="integer"):
        object_ious(pred.astype(float), gt, {})


def test_track_object_ious_and_convergence_on_a_growing_mask():
    # One object of 20 px (two rows); the map's target covers one more column each frame, so
    # IoU = 2k / 20 in frame k: 0.1, 0.2, ... reaching 0.7 at frame 7. The object is hidden in
    # frame 4 (not counted), and a stray target 3 sits on background throughout.
    frames = []
    for k in range(1, 12):
        pred, gt = _frame()
        gt[0:2, 0:10] = 1
        pred[0:2, 0:k] = 2
        pred[8:10, 0:2] = 3
        if k == 4:
            gt[:] = 0
        frames.append((pred, gt))
    records, matching = track_object_ious(frames, min_pixels=5)
    assert matching == {2: 1}
    expected = [min(k, 10) * 2 / 20 for k in range(1, 12) if k != 4]
    assert records[1] == pytest.approx(expected)
    s = convergence(records)
    # visible frames: k = 1, 2, 3, 5, 6, 7, ... -> frame 7 is the 6th visible one
    assert s.objects[1].frames_to_converge == 6 and s.objects[1].frames_to_first_pass == 6
    assert s.objects[1].visible_frames == 10 and s.never == []
