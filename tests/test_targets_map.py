"""Algorithm 1 (global target map update) on analytic scenes with known poses."""

from __future__ import annotations

import numpy as np
import pytest

from detection.types import Detection
from objectfusion.targets import GlobalTargetMap, TargetMapConfig
from objectfusion.targets.prediction import clip_boxes, project_3d_boxes
from test_targets_prediction import INTR, card_box, card_scene, translation, yaw


def det(xywh, score=0.9, name="tv", cid=62) -> Detection:
    x, y, w, h = (float(a) for a in xywh)
    return Detection(x, y, w, h, name, cid, score)


def test_scores_follow_reward_and_punish_by_hand():
    """Static camera, the same box detected in frames 0-2, missed in frame 3."""
    cfg = TargetMapConfig(iou_threshold=0.3, removal_threshold=0.3, output_score_threshold=0.5, min_confirmations=1)
    m = GlobalTargetMap(cfg)
    T = np.eye(4)
    depth = card_scene(INTR, T)
    box = card_box(INTR, T)
    out0 = m.update([det(box, 0.8)], depth, T, INTR, 0)
    assert out0 == [] and len(m) == 1 and m.targets[0].score == pytest.approx(0.8)  # Map_global = boxes
    out1 = m.update([det(box, 0.8)], depth, T, INTR, 4)
    assert [b.target_id for b in out1] == [1]
    assert out1[0].score == pytest.approx(1.06 * 0.8)  # reward with Map_slam: 1.06 (0.8 + 0.8) / 2
    out2 = m.update([det(box, 0.8)], depth, T, INTR, 8)
    assert out2[0].score == pytest.approx(1.06 * (0.848 + 0.8) / 2)
    np.testing.assert_allclose(out2[0].xywh, box, atol=1e-6)  # the prediction of a static view is exact
    out3 = m.update([], depth, T, INTR, 12)
    assert out3[0].score == pytest.approx(1.06 * (0.848 + 0.8) / 2 * 0.94)  # SLAM-only: punished
    t = m.target(1)
    assert t.n_confirmations == 2 and t.last_seen == 12
    np.testing.assert_allclose(t.center_w, [0.0, 0.0, 1.5], atol=0.01)


def test_single_frame_false_positive_decays_and_is_never_reported():
    cfg = TargetMapConfig(removal_threshold=0.3, output_score_threshold=0.5, min_confirmations=1)
    m = GlobalTargetMap(cfg)
    T = np.eye(4)
    depth = card_scene(INTR, T)
    m.update([], depth, T, INTR, 0)
    out = m.update([det((50, 60, 40, 40), 0.6, "cup", 41)], depth, T, INTR, 1)
    assert out == [] and m.targets[0].score == pytest.approx(0.6 * 0.94)  # new target: punished once
    scores = []
    for k in range(2, 14):
        assert m.update([], depth, T, INTR, k) == []
        scores.append(m.targets[0].score if len(m) else 0.0)
    assert scores[0] == pytest.approx(0.6 * 0.94 ** 2)
    assert len(m) == 0  # 0.6 * 0.94^n < 0.3 after 12 frames: removed


def test_label_mismatch_makes_a_new_target():
    """The paper's association (exact labels): tv and laptop at one place are two targets."""
    m = GlobalTargetMap(TargetMapConfig(min_confirmations=0, association="exact"))
    T = np.eye(4)
    depth = card_scene(INTR, T)
    box = card_box(INTR, T)
    m.update([det(box, 0.9, "tv", 62)], depth, T, INTR, 0)
    out = m.update([det(box, 0.9, "laptop", 63)], depth, T, INTR, 1)
    assert sorted(b.label for b in out) == ["laptop", "tv"] and len(m) == 2


def test_target_leaving_and_reentering_the_view_keeps_its_id():
    """Camera pans 0 -> 50 -> 0 degrees (card leaves the ~62 degree view and comes back); the card is
    detected whenever it is fully in view. Its target keeps id 1 and re-enters at the right place."""
    m = GlobalTargetMap(TargetMapConfig(min_confirmations=1))
    angles = list(range(0, 55, 5)) + list(range(50, -5, -5))
    seen_out, ids_back, boxes_back = False, [], []
    for k, a in enumerate(angles):
        T = yaw(a) @ translation((0.0, 0.0, 0.0))
        depth = card_scene(INTR, T)
        box = card_box(INTR, T)
        _, frac = clip_boxes(box[None], INTR)
        dets = [det(box)] if frac[0] > 0.99 else []
        out = m.update(dets, depth, T, INTR, k)
        if frac[0] == 0.0:
            seen_out = True
            assert out == []  # out of view: kept in Map_tmp, not reported
            assert len(m) == 1 and m.targets[0].score > 0.5  # theta = 1: not decayed
        elif seen_out and dets:
            ids_back += [b.target_id for b in out]
            boxes_back.append((out[0].xywh, box))
    assert seen_out and ids_back and set(ids_back) == {1} and len(m) == 1
    np.testing.assert_allclose(boxes_back[-1][0], boxes_back[-1][1], atol=2.0)


def test_set_geometry_projects_the_3d_box():
    m = GlobalTargetMap(TargetMapConfig(min_confirmations=0, output_score_threshold=0.1))
    T0 = np.eye(4)
    m.update([det(card_box(INTR, T0))], card_scene(INTR, T0), T0, INTR, 0)
    T1 = yaw(90.0)  # look away: the target goes to Map_tmp
    assert m.update([], card_scene(INTR, T1), T1, INTR, 1) == []
    m.set_geometry(1, center_w=[0.0, 0.0, 1.5], extent=[0.4, 0.3, 0.0], n_surfels=1234)
    T2 = translation((0.1, 0.05, 0.0))
    out = m.update([], card_scene(INTR, T2), T2, INTR, 2)  # back in view through the 3D box (step 1)
    expect, _, ok = project_3d_boxes(np.array([[0, 0, 1.5]]), np.array([[0.4, 0.3, 0.0]]), T2, INTR, 0.1)
    assert ok[0] and len(out) == 1 and out[0].target_id == 1
    np.testing.assert_allclose(out[0].xywh, expect[0], atol=1e-6)
    np.testing.assert_allclose(out[0].xywh, card_box(INTR, T2), atol=1.0)
    assert m.target(1).n_surfels == 1234
    with pytest.raises(KeyError, match="no target with id 7"):
        m.set_geometry(7, [0, 0, 1], None, 0)
    with pytest.raises(ValueError, match="center_w"):
        m.set_geometry(1, [0, 0], None, 0)


def test_box_over_a_depth_hole_is_handled():
    cfg = TargetMapConfig(min_confirmations=0)
    T = np.eye(4)
    depth = card_scene(INTR, T)
    box = card_box(INTR, T)
    hole = depth.copy()
    x, y, w, h = box.astype(int)
    hole[y - 20 : y + h + 20, x - 20 : x + w + 20] = 0.0  # no depth anywhere near the card
    m = GlobalTargetMap(cfg)
    m.update([det(box)], hole, T, INTR, 0)
    assert m.targets[0].center_w is None  # cannot be anchored
    out = m.update([det(box)], hole, T, INTR, 1)  # no prediction, no projection: a clean new start
    assert len(out) == 1 and np.isfinite(out[0].xywh).all() and len(m) == 1
    # once depth is back the target is anchored and tracked
    m.update([det(box)], depth, T, INTR, 2)
    out = m.update([det(box)], depth, T, INTR, 3)
    assert len(m) == 1 and m.targets[0].center_w is not None and out[0].target_id == m.targets[0].id


def test_occluded_target_is_kept_but_not_reported_or_punished():
    m = GlobalTargetMap(TargetMapConfig(min_confirmations=0, output_score_threshold=0.1))
    T = np.eye(4)
    box = card_box(INTR, T)
    m.update([det(box)], card_scene(INTR, T), T, INTR, 0)
    blocked = card_scene(INTR, T)
    blocked[:] = 0.8  # something at 0.8 m hides the card (1.5 m)
    assert m.update([], blocked, T, INTR, 1) == []
    assert len(m) == 1 and m.targets[0].score == pytest.approx(0.9)
    out = m.update([det(box)], card_scene(INTR, T), T, INTR, 2)
    assert [b.target_id for b in out] == [1]


def test_bad_inputs_are_named():
    m = GlobalTargetMap()
    with pytest.raises(ValueError, match="intrinsics are 640x480"):
        m.update([], np.zeros((10, 10), np.float32), np.eye(4), INTR, 0)
    with pytest.raises(ValueError, match="T_wc"):
        m.update([], np.zeros((480, 640), np.float32), np.eye(3), INTR, 0)


def test_unconfirmed_target_stops_being_reported_but_stays_in_the_map():
    m = GlobalTargetMap(TargetMapConfig(max_unconfirmed_frames=2, min_confirmations=1, output_score_threshold=0.5,
                                        confirmation="score"))
    T = np.eye(4)
    depth = card_scene(INTR, T)
    box = card_box(INTR, T)
    for k in range(4):
        m.update([det(box)], depth, T, INTR, k)
    reported = [len(m.update([], depth, T, INTR, k)) for k in range(4, 8)]
    assert reported == [1, 1, 0, 0]  # missed twice: bridged; a third time: no longer reported
    assert len(m) == 1 and m.targets[0].score > 0.5
    assert [b.target_id for b in m.update([det(box)], depth, T, INTR, 8)] == [1]  # confirmed again


def test_target_that_moved_away_is_not_reported():
    """The card is taken away (the camera now sees the wall where it was): its prediction is
    seen through, so it is punished and not reported although it was confirmed a frame ago."""
    m = GlobalTargetMap(TargetMapConfig(max_unconfirmed_frames=2))
    T = np.eye(4)
    box = card_box(INTR, T)
    for k in range(3):
        m.update([det(box)], card_scene(INTR, T), T, INTR, k)
    score = m.targets[0].score
    wall = np.full((INTR.height, INTR.width), 3.0, np.float32)
    assert m.update([], wall, T, INTR, 3) == []
    assert len(m) == 1 and m.targets[0].score == pytest.approx(score * 0.94)
