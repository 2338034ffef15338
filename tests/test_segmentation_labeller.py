"""Algorithm 3 + segmentation by reprojection on exact ray-cast views with perfect boxes."""

import numpy as np
import pytest
import torch

from objectfusion.labelling.analytic_scene import AnalyticBox, look_at, raycast_view
from objectfusion.labelling.config import LabellingConfig, SegmentationConfig
from objectfusion.labelling.label_fusion import LabelState
from objectfusion.labelling.labeller import LabelBox, SemanticLabeller, map_target_geometries, segment_box_points
from objectfusion.labelling.segmentation import colorize, segment_render
from objectfusion.metrics.segmentation import ConfusionMatrix
from surfels.camera import Intrinsics

K = Intrinsics(320, 240, 262.5, 262.5, 159.5, 119.5)
OBJECTS = [
    AnalyticBox((-0.35, -0.1, 0.0), (-0.15, 0.1, 0.30), 41, 1),   # cup
    AnalyticBox((-0.05, 0.0, 0.0), (0.15, 0.25, 0.12), 73, 2),    # book
    AnalyticBox((0.25, -0.15, 0.0), (0.40, 0.0, 0.22), 39, 3),    # bottle
]


def _boxes(view, score=0.9):
    return [LabelBox(x0, y0, x1, y1, c, score, t) for (x0, y0, x1, y1, c, t) in view.boxes]


def _views(eyes):
    return [raycast_view(K, look_at(e, (0.0, 0.05, 0.1)), OBJECTS, wall_y=0.8) for e in eyes]


def _persistent(views, voxel=0.004):
    """Give the surfels of several views common ids: one surfel per occupied world voxel."""
    keys = [np.floor(v.vertex[v.index >= 0] / voxel).astype(np.int64) for v in views]
    allk, inv = np.unique(np.concatenate(keys), axis=0, return_inverse=True)
    positions = torch.from_numpy(((allk + 0.5) * voxel).astype(np.float32))
    out, start = [], 0
    for v, k in zip(views, keys):
        idx = np.full(v.index.shape, -1, dtype=np.int64)
        idx[v.index >= 0] = inv.reshape(-1)[start:start + len(k)]
        start += len(k)
        out.append(idx)
    return positions, out


def _iou_per_object(view, inst):
    return [((view.instance_mask == t) & (inst == t)).sum() / ((view.instance_mask == t) | (inst == t)).sum()
            for t in (1, 2, 3)]


def test_one_frame_perfect_boxes_segments_every_object():
    view = _views([(0.0, -1.0, 0.9)])[0]
    state = LabelState.empty(len(view.points))
    labeller = SemanticLabeller(LabellingConfig())
    geo = labeller.update(state, torch.from_numpy(view.points), view.index, view.vertex, _boxes(view))
    cls, inst = segment_render(view.index, state, SegmentationConfig())
    ious = _iou_per_object(view, inst)
    assert min(ious) >= 0.9, ious
    cm = ConfusionMatrix(81)
    cm.add(view.class_mask, cls)
    m = cm.metrics()
    assert m["mean_iou"] >= 0.9 and m["pixel_accuracy"] >= 0.97
    # class mask agrees with instance mask and the geometry matches the analytic boxes
    assert set(np.unique(cls[inst == 1])) == {42}
    by_id = {g.target_id: g for g in geo}
    for box in OBJECTS:
        g = by_id[box.target_id]
        assert g.class_id == box.class_id
        assert np.all(g.aabb_max <= np.asarray(box.hi) + 0.01) and np.all(g.aabb_min >= np.asarray(box.lo) - 0.01)
        assert g.aabb_max[2] == pytest.approx(box.hi[2], abs=0.01)  # the top is seen
        assert np.all(g.obb_extent <= np.linalg.norm(np.subtract(box.hi, box.lo)) + 0.01)
        assert g.n_surfels > 100
    prev = colorize(cls, inst, np.zeros((*cls.shape, 3), np.uint8))
    assert prev.shape == (*cls.shape, 3) and prev.dtype == np.uint8 and prev[cls > 0].any()


def test_multi_view_fusion_survives_a_wrong_class_box():
    eyes = [(0.0, -1.0, 0.9), (-0.4, -0.9, 0.8), (0.4, -0.9, 1.0), (0.1, -1.1, 0.7)]
    views = _views(eyes)
    positions, indices = _persistent(views)
    state = LabelState.empty(len(positions))
    labeller = SemanticLabeller(LabellingConfig())
    for f, (v, idx) in enumerate(zip(views, indices)):
        boxes = _boxes(v)
        if f == 2:  # the detector calls the cup a bowl (45) once, with a high score
            boxes = [LabelBox(b.x0, b.y0, b.x1, b.y1, 45 if b.target_id == 1 else b.class_id, 0.9, b.target_id) for b in boxes]
        labeller.update(state, positions, idx, torch.from_numpy(v.vertex), boxes)
    cls, inst = segment_render(indices[-1], state)
    v = views[-1]
    assert min(_iou_per_object(v, inst)) >= 0.9
    # cup surfels labelled before the wrong box stay cups (a surfel first seen in the wrong frame
    # takes a few correct frames to recover: lambda damps the contradicting evidence)
    seen_before = np.isin(indices[-1], np.concatenate([indices[0][views[0].instance_mask == 1],
                                                       indices[1][views[1].instance_mask == 1]]))
    cup = (v.instance_mask == 1) & seen_before
    assert cup.sum() > 1000
    assert (cls[cup] == 42).mean() > 0.97
    geo = {g.target_id: g for g in map_target_geometries(state, positions)}
    assert geo[1].class_id == 41 and geo[2].class_id == 73 and geo[3].class_id == 39


def test_segment_box_points_on_a_point_list():
    view = _views([(0.0, -1.0, 0.9)])[0]
    v, u = np.nonzero(view.index >= 0)
    uv = np.stack([u, v], 1).astype(float)
    x0, y0, x1, y1, _, tid = view.boxes[0]
    sub = (uv[:, 0] >= x0 - 30) & (uv[:, 0] < x1 + 30) & (uv[:, 1] >= y0 - 30) & (uv[:, 1] < y1 + 30)
    mask = segment_box_points(view.points[sub], uv[sub], (x0, y0, x1, y1), LabellingConfig(), np.random.default_rng(0),
                              radius_m=0.02)
    truth = view.instance_mask[v, u][sub] == tid
    assert (mask & truth).sum() / (mask | truth).sum() >= 0.95


@pytest.mark.parametrize("selection", ["box_fit", "largest"])
def test_frame_batched_selection_equals_the_per_box_reference(selection):
    # The batched Algorithm 3 (all boxes at once) takes exactly the decisions of the per-box
    # reference with the same generator, also for boxes cut by the image edge, tiny boxes and
    # nested / overlapping boxes.
    from objectfusion.labelling.config import ClusterConfig
    from objectfusion.labelling.frame_selection import select_frame_surfels
    from objectfusion.labelling.labeller import select_frame_surfels_per_box

    cfg = LabellingConfig(box_shrink_px=1.0, cluster=ClusterConfig(selection=selection))
    for view in _views([(0.0, -1.0, 0.9), (-0.4, -0.9, 0.8)]):
        boxes = [b[:4] for b in view.boxes] + [(-5.0, -5.0, 60.0, 50.0), (10.0, 10.0, 11.5, 11.5),
                                               (100.5, 50.2, 300.7, 200.1)]
        fast = select_frame_surfels(view.index, view.vertex, boxes, cfg, np.random.default_rng(7))
        ref = select_frame_surfels_per_box(view.index, view.vertex, boxes, cfg, np.random.default_rng(7))
        assert fast.is_object.any() and (~fast.is_object).any()
        for b in range(len(boxes)):
            for got, want in zip(fast.box_rows(b), ref.box_rows(b)):
                np.testing.assert_array_equal(got, want)
            p, q = fast.planes[b], ref.planes[b]
            assert (p is None) == (q is None)
            if p is not None:
                np.testing.assert_array_equal(p.inliers, q.inliers)
                np.testing.assert_array_equal(p.normal, q.normal)


def test_half_threshold_compare_matches_numpy_on_every_float16():
    from objectfusion.labelling.segmentation import _at_least

    every = np.arange(65536, dtype=np.uint32).astype(np.uint16).view(np.float16)
    with np.errstate(invalid="ignore"):
        for t in (0.5, 0.3, 1e-5, 0.999, 1.0, 0.0, -0.1, 1e-8):
            np.testing.assert_array_equal(_at_least(every, t), every >= t)
