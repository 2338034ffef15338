"""One object, one target (merging by 3D overlap of compatible classes) and confirmation from
rendered visibility, on analytic cases."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from objectfusion.labelling.label_fusion import LabelState
from objectfusion.labelling.visibility import relabel_instances, rendered_target_fractions
from objectfusion.targets import GlobalTargetMap, TargetMapConfig
from objectfusion.targets.boxes import Box
from test_targets_map import det
from test_targets_prediction import INTR, card_scene

T = np.eye(4)


def two_targets(cls_a, cid_a, cls_b, cid_b, **cfg) -> GlobalTargetMap:
    """Two targets created from boxes far apart in the image (so MIX keeps them apart)."""
    m = GlobalTargetMap(TargetMapConfig(min_confirmations=0, **cfg))
    depth = card_scene(INTR, T)
    m.update([det((100, 100, 60, 60), 0.6, cls_a, cid_a), det((400, 300, 60, 60), 0.5, cls_b, cid_b)], depth, T, INTR, 0)
    assert len(m) == 2
    return m


def test_confusable_targets_at_the_same_place_merge():
    """tv and laptop targets whose surfel boxes (0.5 x 0.4 x 0.1 m, one shifted by 5 cm) have a
    3D IoU of 0.45 / 0.55 = 0.82: one target, the older id, both class votes."""
    m = two_targets("tv", 62, "laptop", 63)
    m.set_geometry(1, [0.0, 0.0, 1.5], [0.5, 0.4, 0.1], 500)
    m.set_geometry(2, [0.05, 0.0, 1.5], [0.5, 0.4, 0.1], 400)
    assert m.merge_overlapping() == {2: 1}
    assert [t.id for t in m.targets] == [1]
    t = m.target(1)
    dist = t.class_distribution()
    assert dist["tv"] == pytest.approx(0.6 / 1.1) and dist["laptop"] == pytest.approx(0.5 / 1.1)
    assert t.class_name == "tv" and t.n_confirmations == 1
    assert m.totals.merged == 1 and m.totals.events[-1][1:] == (2, "merged into 1")


def test_physically_separate_targets_do_not_merge():
    """Two monitors side by side (touching boxes, 1 cm gap) and a cup on a table: no merge."""
    m = two_targets("tv", 62, "tv", 62)
    m.set_geometry(1, [0.0, 0.0, 1.5], [0.5, 0.4, 0.1], 500)
    m.set_geometry(2, [0.51, 0.0, 1.5], [0.5, 0.4, 0.1], 500)
    assert m.merge_overlapping() == {} and len(m) == 2
    # a person sitting on a chair: boxes overlap, classes are not compatible
    m = two_targets("person", 0, "chair", 56)
    m.set_geometry(1, [0.0, 0.0, 2.0], [0.6, 1.5, 0.6], 900)
    m.set_geometry(2, [0.0, 0.3, 2.0], [0.6, 1.0, 0.6], 700)
    assert m.merge_overlapping() == {} and len(m) == 2
    # two cups 3 cm apart (each 8 cm wide): boxes overlap by 5/8 of a side but not in depth
    m = two_targets("cup", 41, "cup", 41)
    m.set_geometry(1, [0.0, 0.0, 1.0], [0.08, 0.1, 0.08], 80)
    m.set_geometry(2, [0.03, 0.0, 1.2], [0.08, 0.1, 0.08], 80)
    assert m.merge_overlapping() == {} and len(m) == 2
    # a chair whose surfel box swelled (a few wrong surfels, 1.5 m wide) contains its neighbour
    # chair: IoU 0.5 * 0.9 * 0.5 / (1.5 * 0.9 * 0.6) = 0.28 < 0.4 -> kept apart
    m = two_targets("chair", 56, "chair", 56)
    m.set_geometry(1, [0.0, 0.0, 2.0], [1.5, 0.9, 0.6], 3000)
    m.set_geometry(2, [0.4, 0.0, 2.0], [0.5, 0.9, 0.5], 900)
    assert m.merge_overlapping() == {} and len(m) == 2


def test_relabel_instances_follows_merges():
    s = LabelState.empty(6)
    s.instance[:, 0] = torch.tensor([0, 1, 2, 3, 2, 5], dtype=torch.int32)
    relabel_instances(s, {2: 1, 3: 2})
    assert s.instance[:, 0].tolist() == [0, 1, 1, 1, 1, 5]


def labelled_state(instances) -> LabelState:
    s = LabelState.empty(len(instances))
    s.instance[:, 0] = torch.tensor(instances, dtype=torch.int32)
    lab = torch.tensor(instances) > 0
    s.top[lab, 0] = 62
    s.top_p[lab, 0] = 0.9
    return s


def test_rendered_fraction_counts_front_surfels():
    """Target 1 has 4 labelled surfels, 3 of them front-most in the render; target 2 has 2, none."""
    s = labelled_state([1, 1, 1, 1, 2, 2, 0])
    index = np.array([[0, 1, -1], [2, 6, 6]])
    assert rendered_target_fractions(s, index) == {1: 0.75, 2: 0.0}


def test_confirmation_from_rendered_visibility():
    """A target with surfels, detected in 2 of the first 3 views. Then:
    * 4 views where the render shows it (fraction 0.8) and no box confirms it: each is a miss and
      its seen rate falls 2/3 -> 2/7 (running mean); it stays in the map (2/7 >= 0.2) but, with
      no CNN box for 4 frames, is not reported;
    * views where it is hidden (fraction 0.05, below min_rendered_fraction) do not count;
    * with 0.3 / 6 removal and misses, it is removed once the running rate < 0.3."""
    cfg = TargetMapConfig(min_confirmations=1, min_seen_rate=0.25, remove_seen_rate=0.2, min_views_to_remove=6)
    m = GlobalTargetMap(cfg)
    depth = card_scene(INTR, T)
    box = (240, 180, 160, 120)
    m.update([det(box, 0.4)], depth, T, INTR, 0)
    m.set_geometry(1, [0.0, 0.0, 1.5], [0.4, 0.3, 0.02], 300)
    seen = {1: 0.8}
    m.update([det(box, 0.4)], depth, T, INTR, 1, rendered_fraction=seen)
    out = m.update([], depth, T, INTR, 2, rendered_fraction=seen)
    t = m.target(1)
    assert t.n_views == 3 and t.seen_rate == pytest.approx(2 / 3)
    assert [b.target_id for b in out] == [1]  # reported without a box: confirmed, in view
    for k in range(3, 7):
        out = m.update([], depth, T, INTR, k, rendered_fraction=seen)
    assert t.n_views == 7 and t.seen_rate == pytest.approx(2 / 7)
    assert out == []  # kept, but stale: no CNN box within max_unconfirmed_frames (2) -> not reported
    hidden = {1: 0.05}
    for k in range(7, 12):
        m.update([], depth, T, INTR, k, rendered_fraction=hidden)
    assert t.n_views == 7 and t.seen_rate == pytest.approx(2 / 7)  # hidden views: not judged
    # the score alone would have removed it long ago: 0.4 * 1.06 * 0.94^10 < 0.3
    assert t.score < cfg.removal_threshold and len(m) == 1
    m.update([], depth, T, INTR, 12, rendered_fraction=seen)  # 2/8 = 0.25: kept
    assert len(m) == 1
    m.update([], depth, T, INTR, 13, rendered_fraction=seen)  # 2/9 = 0.22: kept (>= 0.2)
    m.update([], depth, T, INTR, 14, rendered_fraction=seen)  # 2/10 = 0.2: kept
    assert len(m) == 1
    m.update([], depth, T, INTR, 15, rendered_fraction=seen)  # 2/11 < 0.2: removed
    assert len(m) == 0 and m.totals.removed_seen_rate == 1


def test_score_rule_removes_what_visibility_keeps():
    """The paper's score rule on the same sequence: the target is gone after the misses."""
    m = GlobalTargetMap(TargetMapConfig(min_confirmations=1, confirmation="score"))
    depth = card_scene(INTR, T)
    box = (240, 180, 160, 120)
    m.update([det(box, 0.4)], depth, T, INTR, 0)
    m.update([det(box, 0.4)], depth, T, INTR, 1)
    for k in range(2, 12):
        m.update([], depth, T, INTR, k)
    assert len(m) == 0 and m.totals.removed_score == 1


def test_a_fragment_inside_its_object_is_merged():
    """A 'laptop' target of 12 surfels whose 10 x 10 x 10 cm box lies inside the 'tv' monitor's
    (IoU 0.001 / 0.06: far below merge_min_iou) merges as a fragment; the same box with as many
    surfels as the monitor (an object of its own in front of it) does not."""
    m = two_targets("tv", 62, "laptop", 63)
    m.set_geometry(1, [0.0, 0.0, 1.5], [0.6, 0.4, 0.25], 3000)
    m.set_geometry(2, [0.1, 0.05, 1.5], [0.1, 0.1, 0.1], 12)
    assert m.merge_overlapping() == {2: 1}
    m = two_targets("tv", 62, "laptop", 63)
    m.set_geometry(1, [0.0, 0.0, 1.5], [0.6, 0.4, 0.25], 3000)
    m.set_geometry(2, [0.1, 0.05, 1.5], [0.1, 0.1, 0.1], 1000)
    assert m.merge_overlapping() == {}


def test_pieces_of_one_object_merge_two_of_a_kind_side_by_side_do_not():
    """A chair's back (0.12 x 0.6 x 0.73 m) and its seat (0.42 x 0.26 x 0.39 m), overlapping
    partly: IoU 0.0091 / 0.086 = 0.11 and 21% of the seat inside the back's box (neither rule merges),
    but their union (0.45 x 0.6 x 0.73) grows the longer side by at most 7% per axis: one chair.
    Two chairs 0.45 m apart (each 0.5 m wide, boxes overlapping by 5 cm): the union is 0.95 m
    wide, 1.9 times one chair: two chairs."""
    m = two_targets("chair", 56, "chair", 56, piece_max_growth=0.25)
    m.set_geometry(1, [-1.24, -0.77, 2.575], [0.12, 0.6, 0.73], 300)  # x -1.30..-1.18
    m.set_geometry(2, [-1.06, -0.65, 2.465], [0.42, 0.26, 0.39], 530)  # x -1.27..-0.85
    assert m.merge_overlapping() == {2: 1}
    m = two_targets("chair", 56, "chair", 56, piece_max_growth=0.25)
    m.set_geometry(1, [0.0, 0.0, 2.0], [0.5, 0.5, 0.9], 900)
    m.set_geometry(2, [0.45, 0.0, 2.0], [0.5, 0.5, 0.9], 900)
    assert m.merge_overlapping() == {}
    # the same pieces with the rule off (the default)
    m = two_targets("chair", 56, "chair", 56)
    m.set_geometry(1, [-1.24, -0.77, 2.575], [0.12, 0.6, 0.73], 300)
    m.set_geometry(2, [-1.06, -0.65, 2.465], [0.42, 0.26, 0.39], 530)
    assert m.merge_overlapping() == {}


def targets_seen_apart(cls, cid, **cfg) -> GlobalTargetMap:
    """Two targets of one class, created in different frames and never confirmed in the same one
    (target 1 detected in frames 0 and 2, target 2 in frame 1)."""
    m = GlobalTargetMap(TargetMapConfig(min_confirmations=0, **cfg))
    depth = card_scene(INTR, T)
    m.update([det((100, 100, 60, 60), 0.6, cls, cid)], depth, T, INTR, 0)
    m.update([det((400, 300, 60, 60), 0.6, cls, cid)], depth, T, INTR, 1)
    m.update([det((100, 100, 60, 60), 0.6, cls, cid)], depth, T, INTR, 2)
    assert [t.id for t in m.targets] == [1, 2]
    return m


def test_targets_never_confirmed_together_merge_when_their_boxes_overlap():
    """The chair back / seat pieces of the test above (IoU 0.11, 21% of the seat's box inside the
    back's: neither the IoU nor the fragment rule merges them), now seen apart (each confirmed
    by a box in frames where the other was not): one chair. The same boxes confirmed in one frame
    (``two_targets``) are two objects; seen apart but 1 m apart, or with the rule off: no merge."""
    back, seat = ([-1.24, -0.77, 2.575], [0.12, 0.6, 0.73]), ([-1.06, -0.65, 2.465], [0.42, 0.26, 0.39])
    m = targets_seen_apart("chair", 56)
    assert m.target(1).together == [] and m.target(2).together == []
    m.set_geometry(1, *back, 300)
    m.set_geometry(2, *seat, 530)
    assert m.merge_overlapping() == {2: 1}
    assert m.target(1).n_confirmations == 2  # its own re-detection + the other's creating box
    m = two_targets("chair", 56, "chair", 56)
    assert m.target(1).together == [[2, 1]] and m.target(2).together == [[1, 1]]
    m.set_geometry(1, *back, 300)
    m.set_geometry(2, *seat, 530)
    assert m.merge_overlapping() == {}
    m = targets_seen_apart("chair", 56)
    m.set_geometry(1, [0.0, 0.0, 2.0], [0.5, 0.5, 0.9], 900)
    m.set_geometry(2, [1.0, 0.0, 2.0], [0.5, 0.5, 0.9], 900)
    assert m.merge_overlapping() == {}
    m = targets_seen_apart("chair", 56, merge_exclusive=False)
    m.set_geometry(1, *back, 300)
    m.set_geometry(2, *seat, 530)
    assert m.merge_overlapping() == {}
    # incompatible classes seen apart at the same place (a person on a chair) stay apart
    m = GlobalTargetMap(TargetMapConfig(min_confirmations=0))
    depth = card_scene(INTR, T)
    m.update([det((100, 100, 60, 60), 0.6, "person", 0)], depth, T, INTR, 0)
    m.update([det((400, 300, 60, 60), 0.6, "chair", 56)], depth, T, INTR, 1)
    m.set_geometry(1, [0.0, 0.0, 2.0], [0.6, 1.5, 0.6], 900)
    m.set_geometry(2, [0.0, 0.3, 2.0], [0.6, 1.0, 0.6], 700)
    assert m.merge_overlapping() == {}


def test_merge_uses_the_merge_box_when_given():
    """Projection boxes 1 m apart, merge boxes (one-piece) at the same place: merged; and the
    other way round: not merged."""
    m = targets_seen_apart("tv", 62, merge_exclusive=False)
    m.set_geometry(1, [0.0, 0.0, 1.5], [0.5, 0.4, 0.1], 500, merge_box=([0.0, 0.0, 1.5], [0.5, 0.4, 0.1]))
    m.set_geometry(2, [1.0, 0.0, 1.5], [0.5, 0.4, 0.1], 400, merge_box=([0.02, 0.0, 1.5], [0.5, 0.4, 0.1]))
    assert m.merge_overlapping() == {2: 1}
    m = targets_seen_apart("tv", 62, merge_exclusive=False)
    m.set_geometry(1, [0.0, 0.0, 1.5], [0.5, 0.4, 0.1], 500, merge_box=([0.0, 0.0, 1.5], [0.5, 0.4, 0.1]))
    m.set_geometry(2, [0.02, 0.0, 1.5], [0.5, 0.4, 0.1], 400, merge_box=([1.0, 0.0, 1.5], [0.5, 0.4, 0.1]))
    assert m.merge_overlapping() == {}


def test_targets_rarely_confirmed_together_still_merge():
    """Target 1 boxed in frames 0 and 2, target 2 in frames 1, 2 and 3: together in 1 frame, half
    of the 2 frames of the less often boxed one: merged at exclusive_max_together 0.5, not at 0.4."""
    back, seat = ([-1.24, -0.77, 2.575], [0.12, 0.6, 0.73]), ([-1.06, -0.65, 2.465], [0.42, 0.26, 0.39])
    for limit, want in ((0.5, {2: 1}), (0.4, {})):
        m = GlobalTargetMap(TargetMapConfig(min_confirmations=0, exclusive_max_together=limit))
        depth = card_scene(INTR, T)
        a, b = det((100, 100, 60, 60), 0.6, "chair", 56), det((400, 300, 60, 60), 0.6, "chair", 56)
        for k, boxes in enumerate([[a], [b], [a, b], [b]]):
            m.update(boxes, depth, T, INTR, k)
        assert m.target(1).together == [[2, 1]] and m.target(2).together == [[1, 1]]
        assert (m.target(1).n_confirmations, m.target(2).n_confirmations) == (1, 2)
        m.set_geometry(1, *back, 300)
        m.set_geometry(2, *seat, 530)
        assert m.merge_overlapping() == want


def test_objects_list_only_targets_seen_in_most_of_their_views():
    """Two targets whose surfels the render shows in all 8 views: one boxed in every view (seen
    rate 1), one -- a duplicate piece boxed now and then -- in views 0, 4 (2/8 = 0.25). Both stay
    in the map (0.25 >= remove_seen_rate 0.1) and the second is reported in its own frames
    (>= min_seen_rate 0.25), but only the first is an object of objects.json (list_min_seen_rate
    0.4); with the rule off (0) both are."""
    from objectfusion.targets.listing import is_listed

    cfg = TargetMapConfig(min_confirmations=0)
    m = GlobalTargetMap(cfg)
    depth = card_scene(INTR, T)
    a, b = (100, 100, 60, 60), (400, 300, 60, 60)
    visible = {1: 0.9, 2: 0.9}
    for k in range(8):
        boxes = [det(a, 0.6)] + ([det(b, 0.5)] if k % 4 == 0 else [])
        m.update(boxes, depth, T, INTR, k, rendered_fraction=visible if k else None)
        if k == 0:
            m.set_geometry(1, [-0.5, -0.4, 1.5], [0.2, 0.2, 0.1], 300)
            m.set_geometry(2, [0.4, 0.3, 1.5], [0.2, 0.2, 0.1], 300)
    t1, t2 = m.target(1), m.target(2)
    assert (t1.n_views, t2.n_views) == (8, 8)
    assert t1.seen_rate == pytest.approx(1.0) and t2.seen_rate == pytest.approx(2 / 8)
    assert [is_listed(300, 20, t.seen_rate, cfg.list_min_seen_rate) for t in (t1, t2)] == [True, False]
    assert [is_listed(300, 20, t.seen_rate, 0.0) for t in (t1, t2)] == [True, True]
    assert not is_listed(19, 20, 1.0, cfg.list_min_seen_rate)  # too few surfels, however often seen


def test_unmatched_box_confirms_the_target_whose_surfels_it_shows():
    """A plant target whose labelled surfels are its upper half (rendered ids in rows 100-160 of a
    320x240 render, x 200-240): its projected box (x 400-480, y 200-320 at 640x480) has IoU 0.5
    with the detection of the whole plant (y 200-440), no MIX match. The render shows the target
    in 60 / 120 of the box's rows and nothing else labelled: the detection confirms target 1
    instead of starting a new one, with the detection's geometry. A detection of an incompatible
    class, or whose box shows another target of a compatible class as much, starts a new target."""
    from objectfusion.targets.surfel_match import surfel_matches

    m = GlobalTargetMap(TargetMapConfig(min_confirmations=0))
    depth = card_scene(INTR, T)
    m.update([det((400, 200, 80, 120), 0.7, "potted plant", 58)], depth, T, INTR, 0)
    inst = np.zeros((240, 320), dtype=np.int64)
    inst[100:160, 200:240] = 1
    out = m.update([det((400, 200, 80, 240), 0.7, "potted plant", 58)], depth, T, INTR, 1, rendered_instances=inst)
    assert [b.target_id for b in out] == [1] and len(m) == 1 and m.totals.surfel_matches == 1
    assert (out[0].x_left, out[0].y_top, out[0].width, out[0].height) == (400, 200, 80, 240)
    assert m.target(1).n_confirmations == 1
    # without the render: a second target (the paper's association)
    m2 = GlobalTargetMap(TargetMapConfig(min_confirmations=0))
    m2.update([det((400, 200, 80, 120), 0.7, "potted plant", 58)], depth, T, INTR, 0)
    m2.update([det((400, 200, 80, 240), 0.7, "potted plant", 58)], depth, T, INTR, 1)
    assert len(m2) == 2
    # the rule alone: share and fill, compatibility, one detection per target
    plant = [Box(400, 200, 80, 240, 0.7, "potted plant", 58, -1, observed=True)]
    tgt = [Box(400, 200, 80, 120, 0.6, "potted plant", 58, 1)]
    compat = m.groups.matrix
    assert surfel_matches(plant, tgt, inst, 0.5, 0.5, compat, 0.6, 0.15) == [(0, 0)]
    cup = [Box(400, 200, 80, 240, 0.7, "cup", 41, -1, observed=True)]
    assert surfel_matches(cup, tgt, inst, 0.5, 0.5, compat, 0.6, 0.15) == []
    other = inst.copy()
    other[160:220, 200:240] = 2  # a second target fills the lower half of the box
    # ... a second plant: target 1 is half the plant pixels (< 0.6), no match
    assert surfel_matches(plant, tgt, other, 0.5, 0.5, compat, 0.6, 0.15, labels={2: "potted plant"}) == []
    # ... the table in front of the plant: other classes do not count, the plant's pixels are all
    assert surfel_matches(plant, tgt, other, 0.5, 0.5, compat, 0.6, 0.15, labels={2: "dining table"}) == [(0, 0)]
    # a detection far from the target's projected box (IoU < 0.25) is not taken for it
    moved = [Box(400, 200, 200, 240, 0.7, "potted plant", 58, -1, observed=True)]
    assert surfel_matches(moved, tgt, inst, 0.5, 0.5, compat, 0.6, 0.15, min_iou=0.25) == []
    assert surfel_matches(plant, tgt, inst, 0.5, 0.5, compat, 0.6, 0.6) == []  # fill 0.25 < 0.6
    two = plant + [Box(402, 202, 78, 230, 0.6, "potted plant", 58, -1, observed=True)]
    # one detection per target: the one it fills most (the smaller box, 2400 / 8970 > 2400 / 9600)
    assert surfel_matches(two, tgt, inst, 0.5, 0.5, compat, 0.6, 0.15) == [(1, 0)]
