"""Boxes larger in metres than their class can be (targets.class_max_size_m)."""

from __future__ import annotations

import numpy as np
import pytest

from objectfusion.targets import GlobalTargetMap, TargetMapConfig
from objectfusion.targets.size_prior import implausible_boxes, parse_class_sizes
from surfels.camera import Intrinsics
from test_targets_map import det

INTR = Intrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)


def test_metric_size_from_box_and_centre_depth():
    """Flat depth 1.05 m: a box of w x h pixels is w * 1.05 / 525 = w / 500 metres wide. A
    'scissors' (0.4 m at most) of 340 x 360 px is 0.68 x 0.72 m: dropped; of 300 x 150 px
    (0.6 x 0.3 m, only one side too long) and of 60 x 40 px: kept; a 'tv' of 340 x 360 px
    (class not listed) kept; the same scissors box with no depth at its centre: kept. A negative
    fy (ICL-NUIM) gives the same answer."""
    depth = np.full((480, 640), 1.05, dtype=np.float32)
    xywh = np.array([[100, 50, 340, 360], [100, 50, 300, 150], [100, 50, 60, 40], [100, 50, 340, 360]], dtype=np.float64)
    sizes = parse_class_sizes(["scissors=0.4"])
    labels = ["scissors", "scissors", "scissors", "tv"]
    assert implausible_boxes(xywh, labels, depth, INTR, sizes, 3, 16).tolist() == [True, False, False, False]
    flipped = Intrinsics(640, 480, 525.0, -525.0, 319.5, 239.5)
    assert implausible_boxes(xywh, labels, depth, flipped, sizes, 3, 16).tolist() == [True, False, False, False]
    hole = depth.copy()
    hole[200:260, 240:300] = 0.0  # around the first box's centre (270, 230), wider than the widened patch
    hole[150:310, 190:350] = 0.0
    assert implausible_boxes(xywh[:1], labels[:1], hole, INTR, sizes, 3, 16).tolist() == [False]


def test_an_implausible_detection_creates_no_target():
    depth = np.full((480, 640), 1.05, dtype=np.float32)
    m = GlobalTargetMap(TargetMapConfig(min_confirmations=0))
    m.update([det((100, 50, 340, 360), 0.5, "scissors", 76), det((500, 300, 60, 40), 0.5, "scissors", 76)],
             depth, np.eye(4), INTR, 0)
    assert len(m) == 1 and m.targets[0].box.width == 60 and m.totals.implausible == 1
    m = GlobalTargetMap(TargetMapConfig(min_confirmations=0, class_max_size_m=[]))
    m.update([det((100, 50, 340, 360), 0.5, "scissors", 76)], depth, np.eye(4), INTR, 0)
    assert len(m) == 1 and m.totals.implausible == 0


@pytest.mark.parametrize("entry", ["scissors", "scissor=0.3", "scissors=big", "scissors=0"])
def test_bad_size_entries_are_refused(entry):
    with pytest.raises(ValueError, match="class_max_size_m"):
        parse_class_sizes([entry])
