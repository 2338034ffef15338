"""Small objects on a desk keep their surfels through plane removal and clustering."""

import numpy as np
import torch

from objectfusion.labelling.analytic_scene import AnalyticBox, look_at, raycast_view
from objectfusion.labelling.config import LabellingConfig, SegmentationConfig
from objectfusion.labelling.label_fusion import LabelState
from objectfusion.labelling.labeller import LabelBox, SemanticLabeller
from objectfusion.labelling.segmentation import segment_render
from surfels.camera import Intrinsics

K = Intrinsics(320, 240, 262.5, 262.5, 159.5, 119.5)  # the pipeline's fusion resolution (TUM / 2)
MOUSE = AnalyticBox((0.0, 0.0, 0.0), (0.06, 0.10, 0.035), 64, 1)  # 6 x 10 x 3.5 cm on the desk plane z = 0
CUP = AnalyticBox((-0.25, 0.05, 0.0), (-0.17, 0.13, 0.10), 41, 2)  # 8 cm cup, 10 cm high


def loose(box, pad_px=4.0):
    x0, y0, x1, y1, c, t = box
    return LabelBox(x0 - pad_px, y0 - pad_px, x1 + pad_px, y1 + pad_px, c, 0.45, t)


def test_small_objects_on_a_plane_keep_their_surfels():
    """A mouse and a cup on the desk plane seen from ~0.9 m at 320x240 (the mouse is ~26 x 30 px)
    with loose boxes at NanoDet-like scores (0.45), labelled twice: each keeps >= 75 % of its
    visible pixels (the mouse loses only the bottom 1.2 cm of its sides to the plane) and the
    desk around it is not taken for it (IoU >= 0.7)."""
    v = raycast_view(K, look_at((0.2, -0.6, 0.6), (0.0, 0.05, 0.03)), [MOUSE, CUP])
    state = LabelState.empty(len(v.points))
    lab = SemanticLabeller(LabellingConfig())
    for _ in range(2):  # one observation at 0.45 stays below the masks' min_probability 0.5
        lab.update(state, torch.from_numpy(v.points), v.index, v.vertex, [loose(b) for b in v.boxes])
    _, inst = segment_render(v.index, state, SegmentationConfig())
    for t in (1, 2):
        gt = v.instance_mask == t
        assert gt.sum() >= 300, f"target {t}: {gt.sum()} px visible"  # the scene is what it claims
        recall = (gt & (inst == t)).sum() / gt.sum()
        iou = (gt & (inst == t)).sum() / (gt | (inst == t)).sum()
        assert recall >= 0.75 and iou >= 0.7, (t, recall, iou)
    top = (v.instance_mask == 1) & (v.vertex[..., 2] > MOUSE.hi[2] - 1e-3)
    assert (inst[top] == 1).all()  # the whole top of the mouse
