"""Segmentation by reprojection on the synthetic multi-object preset: noise-free frames, ground-
truth poses (SurfelSLAM pose_source="ground_truth"), perfect boxes from the generator."""

import numpy as np
import pytest

synthetic = pytest.importorskip("objectfusion.synthetic")
slam_mod = pytest.importorskip("surfels.slam")
render_mod = pytest.importorskip("surfels.render")

from objectfusion.labelling.config import LabellingConfig, SegmentationConfig  # noqa: E402
from objectfusion.labelling.labeller import LabelBox, SemanticLabeller, map_target_geometries  # noqa: E402
from objectfusion.labelling.map_channels import ensure_label_channels, label_state, surfel_positions  # noqa: E402
from objectfusion.labelling.segmentation import segment_render  # noqa: E402
from objectfusion.metrics.segmentation import ConfusionMatrix  # noqa: E402
from surfels.config import SLAMConfig  # noqa: E402


def test_multi_preset_perfect_boxes_ground_truth_poses():
    seq = synthetic.SyntheticSequence(preset="multi", frames=2, seed=0, noise=False, width=320, height=240)
    slam = slam_mod.SurfelSLAM(SLAMConfig(pose_source="ground_truth"), seq.intrinsics)
    labeller = SemanticLabeller(LabellingConfig())
    cm = ConfusionMatrix(81)
    for i in range(len(seq)):
        frame = seq[i]
        res = slam.step(frame)
        assert res.tracking_ok
        ensure_label_channels(slam.map)
        render = render_mod.render_map(slam.map, res.pose, seq.intrinsics)  # "global": the whole map
        boxes = [LabelBox(b["x_left"], b["y_top"], b["x_left"] + b["width"], b["y_top"] + b["height"],
                          b["class_id"], 0.9, b["instance_id"]) for b in frame.extras["boxes"]]
        labeller.update(label_state(slam.map), None, render.index, render.vertex, boxes)
        cls, inst = segment_render(render.index, label_state(slam.map), SegmentationConfig())
        if i == len(seq) - 1:
            cm.add(frame.extras["class_mask"], cls)
    m = cm.metrics()
    object_ious = [v for k, v in m["iou"].items() if k != 0]
    # Measured (2026-12-17, box-fit selection with cluster union, exclusivity and the nearest-core
    # overlap rule): mean IoU 0.86, object classes 0.92 0.87 0.73 0.77 0.78 1.0 0.76 0.94. The
    # paper's rule alone (largest cluster, smaller box wins) gave 0.75 with a chair at 0.47 and a
    # plant occluded by it at 0.01. The target is 0.9; what is left: the laptop's base is
    # removed as its box's dominant plane, and chair legs and backrests are thin.
    assert m["mean_iou"] >= 0.85, m["iou"]
    assert min(object_ious) >= 0.7, m["iou"]
    assert m["pixel_accuracy"] >= 0.9
    geo = map_target_geometries(label_state(slam.map), surfel_positions(slam.map))
    assert len(geo) >= 7 and all(g.n_surfels > 0 and np.all(g.extent >= 0) for g in geo)
