"""GrabCut baseline on a synthetic image: a coloured disc on a textured background."""

import numpy as np

from detection.types import Detection
from objectfusion.baselines.config import GrabCutConfig
from objectfusion.baselines.grabcut import grabcut_segment


def _scene(h=200, w=260, seed=0):
    rng = np.random.default_rng(seed)
    # textured background: blue-grey checkerboard with noise
    v, u = np.mgrid[0:h, 0:w]
    check = ((u // 12 + v // 12) % 2).astype(float)
    img = np.stack([60 + 40 * check, 80 + 40 * check, 120 + 30 * check], -1) + rng.normal(0, 8, (h, w, 3))
    discs = [(90, 100, 40, (220, 50, 40)), (190, 70, 25, (240, 200, 30))]  # (cx, cy, r, rgb)
    truth = np.zeros((h, w), np.int32)
    for k, (cx, cy, r, col) in enumerate(discs):
        inside = (u - cx) ** 2 + (v - cy) ** 2 <= r ** 2
        img[inside] = np.array(col) + rng.normal(0, 8, (inside.sum(), 3))
        truth[inside] = k + 1
    return np.clip(img, 0, 255).astype(np.uint8), truth, discs


def _iou(a, b):
    return (a & b).sum() / (a | b).sum()


def test_grabcut_segments_discs_inside_their_boxes():
    img, truth, discs = _scene()
    boxes = [Detection.from_xyxy(cx - r - 4, cy - r - 4, cx + r + 4, cy + r + 4, "sports ball", 32, 0.8)
             for cx, cy, r, _ in discs]
    cls, inst = grabcut_segment(img, boxes, GrabCutConfig(iterations=3))
    assert _iou(inst == 1, truth == 1) >= 0.9
    assert _iou(inst == 2, truth == 2) >= 0.9
    assert set(np.unique(cls)) == {0, 33}
    # a box-filling baseline would score the square's IoU: pi / 4 * (r / (r + 4))^2 ~ 0.65
    assert _iou(inst == 1, truth == 1) > np.pi / 4 * (40 / 44) ** 2 + 0.1


def test_downscaled_crop_and_overlap_resolved_by_score():
    img, truth, discs = _scene()
    cx, cy, r, _ = discs[0]
    low = Detection.from_xyxy(cx - r - 4, cy - r - 4, cx + r + 4, cy + r + 4, "orange", 49, 0.3)
    high = Detection.from_xyxy(cx - r - 4, cy - r - 4, cx + r + 4, cy + r + 4, "apple", 47, 0.9)
    cls, inst = grabcut_segment(img, [high, low], GrabCutConfig(max_crop_side_px=48))
    disc = truth == 1
    assert (cls[disc] == 48).mean() > 0.85  # the higher-scoring apple wins the overlap
    assert _iou(inst > 0, disc) >= 0.85      # still a good cut after downscaling to 48 px
    assert (inst[disc] == 1).mean() > 0.85   # instance ids follow box order when there is no target id
