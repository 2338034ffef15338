"""Hand-computed cases of the paper's reward (eq. 8), punish (eq. 9), IoU (eq. 7) and MIX (Algorithm 2)."""

from __future__ import annotations

import numpy as np
import pytest

from detection.types import Detection
from objectfusion.targets.boxes import Box, box_iou, iou_matrix
from objectfusion.targets.mix import mix, punish, reward


def B(x, y, w, h, s, label="chair", tid=-1, **kw):
    return Box(float(x), float(y), float(w), float(h), float(s), label, 56, tid, **kw)


def test_iou_hand_computed_and_vectorised():
    a = np.array([[0, 0, 10, 10], [0, 0, 2, 2]], dtype=float)
    b = np.array([[5, 0, 15, 10], [20, 20, 30, 30], [0, 0, 10, 10]], dtype=float)
    iou = iou_matrix(a, b)
    assert iou.shape == (2, 3)
    assert iou[0, 0] == pytest.approx(50 / 150)  # overlap 5x10 of union 100 + 100 - 50
    assert iou[0, 1] == 0.0
    assert iou[0, 2] == pytest.approx(1.0)
    assert iou[1, 2] == pytest.approx(4 / 100)
    assert iou_matrix(np.zeros((0, 4)), b).shape == (0, 3)
    # zero-area boxes never overlap anything
    assert iou_matrix(np.array([[3, 3, 3, 3.0]]), np.array([[3, 3, 3, 3.0]]))[0, 0] == 0.0
    assert box_iou(B(0, 0, 10, 10, 1), B(5, 0, 10, 10, 1)) == pytest.approx(1 / 3)


def test_box_from_detection_keeps_fields():
    d = Detection(1.0, 2.0, 30.0, 40.0, "cup", 41, 0.7, frame_index=3)
    b = Box.from_detection(d)
    assert (b.x_left, b.y_top, b.width, b.height, b.score, b.label, b.class_id, b.target_id) == (1, 2, 30, 40, 0.7, "cup", 41, -1)
    assert b.observed and b.in_view
    back = b.with_(target_id=4).to_detection(frame_index=3)
    assert back.xyxy == (1.0, 2.0, 31.0, 42.0) and back.extras["target_id"] == 4


def test_reward_averages_geometry_and_raises_mean_score():
    r = reward(B(10, 20, 100, 50, 0.8, tid=5), B(14, 24, 96, 54, 0.6, tid=3), theta_conf=1.06)
    assert (r.x_left, r.y_top, r.width, r.height) == (12, 22, 98, 52)
    # eq. 8 read as min(1, theta_conf * (score_A + score_B) / 2)
    assert r.score == pytest.approx(1.06 * 0.7)
    assert r.target_id == 3  # the older id survives
    assert reward(B(0, 0, 1, 1, 0.5), B(0, 0, 1, 1, 0.5, tid=7), 1.06).target_id == 7
    assert reward(B(0, 0, 1, 1, 0.5), B(0, 0, 1, 1, 0.5), 1.06).target_id == -1


def test_reward_score_is_capped_at_one():
    assert reward(B(0, 0, 1, 1, 0.95), B(0, 0, 1, 1, 0.99), 1.06).score == 1.0  # 1.06 * 0.97 = 1.028


def test_punish_keeps_geometry_and_decays_score():
    p = punish(B(3, 4, 5, 6, 0.8, tid=2), 0.94)
    assert (p.x_left, p.y_top, p.width, p.height, p.target_id) == (3, 4, 5, 6, 2)
    assert p.score == pytest.approx(0.752)


def test_mix_rewards_matches_and_punishes_each_side_with_its_factor():
    a = [B(0, 0, 100, 100, 0.9, "person"), B(300, 300, 50, 50, 0.5, "chair")]
    b = [B(10, 0, 100, 100, 0.7, "person", tid=1), B(500, 100, 40, 40, 0.6, "chair", tid=2)]
    out = mix(a, b, iou_threshold=0.5, theta_conf=1.06, theta_pun_a=0.94, theta_pun_b=0.5, removal_threshold=0.0)
    assert len(out) == 3
    # IoU(a0, b0) = 90*100 / (110*100) = 0.818 > 0.5
    assert (out[0].x_left, out[0].width, out[0].target_id) == (5, 100, 1)
    assert out[0].score == pytest.approx(1.06 * 0.8)
    assert out[1].x_left == 300 and out[1].score == pytest.approx(0.5 * 0.94)
    assert out[2].target_id == 2 and out[2].score == pytest.approx(0.6 * 0.5)


def test_mix_label_mismatch_is_not_rewarded():
    out = mix([B(0, 0, 10, 10, 0.8, "cup")], [B(0, 0, 10, 10, 0.6, "bottle")], 0.5, 1.06, 0.94, 0.94, 0.0)
    assert [o.label for o in out] == ["cup", "bottle"]
    assert [o.score for o in out] == pytest.approx([0.8 * 0.94, 0.6 * 0.94])


def test_mix_iou_must_exceed_threshold():
    a, b = [B(0, 0, 10, 10, 0.8)], [B(5, 0, 10, 10, 0.8)]  # IoU exactly 1/3
    assert len(mix(a, b, 1 / 3, 1.06, 0.94, 0.94, 0.0)) == 2
    assert len(mix(a, b, 0.3, 1.06, 0.94, 0.94, 0.0)) == 1


def test_mix_theta_one_keeps_tmp_targets_unchanged():
    """Step (3) of Algorithm 1: MIX(Map_tmp, Map_local) with theta = 1 keeps targets out of view."""
    tmp = [B(-200, 10, 50, 50, 0.41, tid=0, in_view=False), B(900, 10, 50, 50, 0.77, "tv", tid=1, in_view=False)]
    local = [B(100, 100, 40, 40, 0.66, tid=2)]
    out = mix(tmp, local, 0.3, 1.06, 1.0, 1.0, 0.3)
    assert [(o.target_id, o.score, o.in_view) for o in out] == [(0, 0.41, False), (1, 0.77, False), (2, 0.66, True)]


def test_mix_removal_threshold_drops_low_scores():
    out = mix([B(0, 0, 10, 10, 0.33)], [B(50, 50, 10, 10, 0.9)], 0.3, 1.06, 0.94, 0.94, removal_threshold=0.32)
    assert len(out) == 1 and out[0].score == pytest.approx(0.9 * 0.94)  # 0.33 * 0.94 = 0.310 < 0.32


def test_mix_is_one_to_one_greedy_by_iou():
    a = [B(0, 0, 100, 100, 0.8)]
    b = [B(30, 0, 100, 100, 0.8, tid=1), B(5, 0, 100, 100, 0.8, tid=2)]
    out = mix(a, b, 0.3, 1.06, 0.94, 0.94, 0.0)
    assert len(out) == 2
    assert out[0].target_id == 2 and out[0].x_left == pytest.approx(2.5)  # the better overlap wins
    assert out[1].target_id == 1 and out[1].score == pytest.approx(0.8 * 0.94)
    # deterministic: same answer on repetition, empty inputs give empty output
    assert mix(a, b, 0.3, 1.06, 0.94, 0.94, 0.0) == out
    assert mix([], [], 0.3, 1.06, 0.94, 0.94, 0.0) == []


def test_mix_rejects_bad_threshold():
    with pytest.raises(ValueError, match="iou_threshold"):
        mix([], [], 1.5, 1.06, 0.94, 0.94, 0.0)


def test_mix_centre_match_associates_small_boxes_with_low_iou():
    """Two 20x20 boxes shifted by 6 px in x and y: IoU = 14*14 / (800 - 196) = 0.3245 < 0.5, each
    centre inside the other: associated with centre_min_iou 0.2, not with the paper's rule."""
    a = [Box(100, 100, 20, 20, 0.5, "mouse", 64, 1)]
    b = [Box(106, 106, 20, 20, 0.5, "mouse", 64, -1, observed=True)]
    assert box_iou(a[0], b[0]) == pytest.approx(196 / 604)
    assert len(mix(a, b, 0.5, 1.06, 0.94, 0.94, 0.0)) == 2
    out = mix(a, b, 0.5, 1.06, 0.94, 0.94, 0.0, centre_min_iou=0.2, centre_max_px=48)
    assert len(out) == 1 and out[0].target_id == 1 and out[0].observed
    # shifted by 11 px: centres fall outside each other's box -> not associated
    c = [Box(111, 111, 20, 20, 0.5, "mouse", 64, -1)]
    assert len(mix(a, c, 0.5, 1.06, 0.94, 0.94, 0.0, centre_min_iou=0.01)) == 2
    # large boxes (60 px) are not matched by centres: a shifted duplicate stays apart
    big_a = [Box(100, 100, 60, 60, 0.5, "tv", 62, 1)]
    big_b = [Box(118, 118, 60, 60, 0.5, "tv", 62, -1, observed=True)]
    assert box_iou(big_a[0], big_b[0]) < 0.5
    assert len(mix(big_a, big_b, 0.5, 1.06, 0.94, 0.94, 0.0, centre_min_iou=0.2, centre_max_px=48)) == 2


def test_mix_contained_box_is_associated_when_enabled():
    """A desk target whose labelled part projects to 200 x 80 px inside its 300 x 160 detection:
    IoU 16000 / 48000 = 0.333 <= 0.5, so the paper's rule leaves them apart (a second target);
    with ``contain_min`` 0.9 (all of the smaller box inside) and ``contain_min_iou`` 0.25 they are
    one pair. A 60 x 40 box inside the same detection (IoU 0.05) stays apart, and so does a box
    of the same size shifted half its width (half of it inside)."""
    det = B(100, 100, 300, 160, 0.8, "dining table")
    part = B(150, 150, 200, 80, 0.7, "dining table", tid=3)
    small = B(120, 110, 60, 40, 0.7, "dining table", tid=4)
    shifted = B(250, 100, 300, 160, 0.7, "dining table", tid=5)
    assert [b.target_id for b in mix([det], [part], 0.5, 1.0, 1.0, 1.0, 0.0)] == [-1, 3]
    out = mix([det], [part], 0.5, 1.0, 1.0, 1.0, 0.0, contain_min=0.9, contain_min_iou=0.25)
    assert [b.target_id for b in out] == [3]
    for other in (small, shifted):
        out = mix([det], [other], 0.5, 1.0, 1.0, 1.0, 0.0, contain_min=0.9, contain_min_iou=0.25)
        assert [b.target_id for b in out] == [-1, other.target_id]
