"""A box's background evidence does not erase another object's label (``background_scope``)."""

import numpy as np
import torch

from objectfusion.labelling.analytic_scene import AnalyticBox, look_at, raycast_view
from objectfusion.labelling.config import LabellingConfig, SegmentationConfig
from objectfusion.labelling.label_fusion import BACKGROUND, LabelState
from objectfusion.labelling.labeller import LabelBox, LabelObservations, SemanticLabeller, keep_background_in_scope
from objectfusion.labelling.segmentation import segment_render
from surfels.camera import Intrinsics

K = Intrinsics(320, 240, 262.5, 262.5, 159.5, 119.5)
DESK = AnalyticBox((-0.6, -0.35, 0.0), (0.6, 0.35, 0.75), 60, 1)  # a block 1.2 x 0.7 m, top at 0.75 m
KEYBOARD = AnalyticBox((-0.2, -0.15, 0.75), (0.2, 0.0, 0.775), 66, 2)  # 40 x 15 x 2.5 cm on the top


def _boxes(v, pad_px):
    out = []
    for x0, y0, x1, y1, c, t in v.boxes:
        p = pad_px if c == 66 else 0.0
        out.append(LabelBox(x0 - p, y0 - p, x1 + p, y1 + p, c, 0.8, t))
    return out


def _desk_top_in_keyboard_box(scope):
    """Label the desk and the keyboard for 3 frames, then 6 frames in which only the keyboard is
    boxed (the desk's detection missed): how much of the desk top inside the keyboard's (loose)
    box that was labelled desk is still labelled desk, and how much of the keyboard is labelled keyboard."""
    v = raycast_view(K, look_at((0.1, -1.3, 1.5), (0.0, 0.0, 0.75)), [DESK, KEYBOARD])
    both = _boxes(v, pad_px=14.0)
    kb = [b for b in both if b.class_id == 66]
    x0, y0, x1, y1 = kb[0].xyxy
    state = LabelState.empty(len(v.points))
    lab = SemanticLabeller(LabellingConfig(background_scope=scope))
    pts = torch.from_numpy(v.points)
    for _ in range(3):
        lab.update(state, pts, v.index, v.vertex, both)
    cls0, _ = segment_render(v.index, state, SegmentationConfig())
    for _ in range(6):
        lab.update(state, pts, v.index, v.vertex, kb)
    cls, _ = segment_render(v.index, state, SegmentationConfig())
    rr, cc = np.mgrid[0:K.height, 0:K.width]
    in_box = (cc >= x0) & (cc < x1) & (rr >= y0) & (rr < y1)
    top = in_box & (v.instance_mask == 1)
    assert top.sum() >= 300, top.sum()  # the scene is what it claims: a ring of desk top in the box
    desk0 = top & (cls0 == 61)
    assert desk0.sum() >= 0.8 * top.sum()  # both boxes: the desk top is the desk's
    kbd = v.instance_mask == 2
    return (cls[desk0] == 61).mean(), (cls[kbd] == 67).mean()


def test_missed_desk_keeps_its_top_under_the_keyboard_box():
    """The keyboard's box sees the desk top around the keyboard as its support plane. With
    ``own_class`` (default) that says "not keyboard" and leaves the desk's label alone: >= 95 % of
    the desk top in the box stays desk; with the paper's "all" the six background observations
    (0.7 each) erase it (<= 10 % left). The keyboard keeps its own label either way."""
    kept, kbd = _desk_top_in_keyboard_box("own_class")
    assert kept >= 0.95 and kbd >= 0.8, (kept, kbd)
    kept_all, kbd_all = _desk_top_in_keyboard_box("all")
    assert kept_all <= 0.1 and kbd_all >= 0.8, (kept_all, kbd_all)


def test_background_in_scope_hand_case():
    """Hand case of the rule on four surfels: current labels keyboard (66), desk (60), background,
    none; every one observed as background by a keyboard box, plus an object observation."""
    state = LabelState.empty(5)
    state.top[:, 0] = torch.tensor([66, 60, BACKGROUND, 255, 60], dtype=state.top.dtype)
    obs = LabelObservations(rows=np.arange(5), labels=np.array([BACKGROUND] * 4 + [66]),
                            strengths=np.full(5, 0.7, np.float32), target_ids=np.array([0, 0, 0, 0, 2]),
                            box_classes=np.full(5, 66))
    # own class, another class (dropped), background, none, and object evidence (always kept)
    assert keep_background_in_scope(state, obs).tolist() == [True, False, True, True, True]
