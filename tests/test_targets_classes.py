"""Class evidence of targets: confusion sets, the fused class distribution (hand-computed), and
association by geometry within a confusion set."""

from __future__ import annotations

import numpy as np
import pytest

from objectfusion.targets import GlobalTargetMap, TargetMapConfig
from objectfusion.targets.classes import (
    N_CLASSES,
    ClassGroups,
    class_distribution,
    class_mode,
    merge_class_evidence,
    new_class_evidence,
    update_class_evidence,
)
from test_targets_map import det
from test_targets_prediction import INTR, card_box, card_scene

TV, LAPTOP, CUP = 62, 63, 41


def test_confusion_sets_group_labels():
    g = ClassGroups("confusion_sets", [["tv", "laptop"], ["cup", "bowl"], ["bowl", "vase"]])
    assert g.compatible("tv", "laptop") and not g.compatible("tv", "cup")
    assert g.compatible("cup", "vase")  # sets sharing "bowl" join
    assert g.compatible("mouse", "mouse") and not g.compatible("mouse", "keyboard")
    np.testing.assert_array_equal(g.matrix(["tv", "cup"], ["laptop", "vase", "tv"]),
                                  [[True, False, True], [False, True, False]])
    assert ClassGroups("exact").matrix(["tv"], ["laptop"]).tolist() == [[False]]
    assert ClassGroups("any").matrix(["tv"], ["cup"]).tolist() == [[True]]
    with pytest.raises(ValueError, match="association"):
        ClassGroups("fuzzy")


def test_histogram_update_by_hand():
    """tv 0.5, laptop 0.4, laptop 0.6 -> histogram tv 0.5, laptop 1.0 -> p = 1/3, 2/3."""
    e = new_class_evidence("histogram")
    for cid, s in ((TV, 0.5), (LAPTOP, 0.4), (LAPTOP, 0.6)):
        e = update_class_evidence(e, cid, s, "histogram")
    p = class_distribution(e)
    assert p[TV] == pytest.approx(1 / 3) and p[LAPTOP] == pytest.approx(2 / 3)
    assert p.sum() == pytest.approx(1.0) and class_mode(e) == LAPTOP
    # 17 x tv and 30 x laptop at one score: laptop, 30/47
    e = new_class_evidence("histogram")
    for cid in [TV] * 17 + [LAPTOP] * 30:
        e = update_class_evidence(e, cid, 0.45, "histogram")
    assert class_mode(e) == LAPTOP and class_distribution(e)[LAPTOP] == pytest.approx(30 / 47)


def test_bayes_update_by_hand():
    """Uniform prior over 80 classes, then tv at 0.6: L(tv) = 0.6, L(other) = 0.4 / 79;
    p(tv) = 0.6 / (0.6 + 79 * 0.4 / 79) = 0.6. Then laptop at 0.6: p(tv) = p(laptop) =
    0.6 * (0.4/79) / Z with Z = 2 * 0.6 * 0.4/79 + 78 * (0.4/79)^2 (uniform prior cancels)."""
    e = update_class_evidence(new_class_evidence("bayes"), TV, 0.6, "bayes")
    assert e[TV] == pytest.approx(0.6) and e[CUP] == pytest.approx(0.4 / 79)
    e = update_class_evidence(e, LAPTOP, 0.6, "bayes")
    o = 0.4 / 79
    z = 2 * 0.6 * o + 78 * o * o
    assert e[TV] == pytest.approx(0.6 * o / z) and e[LAPTOP] == pytest.approx(0.6 * o / z)
    assert e.sum() == pytest.approx(1.0)
    # merging two posteriors of one object = one posterior after both detections
    a = update_class_evidence(new_class_evidence("bayes"), TV, 0.6, "bayes")
    b = update_class_evidence(new_class_evidence("bayes"), LAPTOP, 0.6, "bayes")
    np.testing.assert_allclose(merge_class_evidence(a, b, "bayes"), e, rtol=1e-9)
    assert len(e) == N_CLASSES


def test_monitor_called_tv_and_laptop_is_one_target_with_a_distribution():
    """A static card detected as tv (0.5) in frame 0, then laptop (0.4, 0.6) in frames 1-2: one
    target, class laptop, distribution tv 1/3, laptop 2/3 (score-weighted histogram)."""
    m = GlobalTargetMap(TargetMapConfig(min_confirmations=0))
    T = np.eye(4)
    depth = card_scene(INTR, T)
    box = card_box(INTR, T)
    m.update([det(box, 0.5, "tv", TV)], depth, T, INTR, 0)
    m.update([det(box, 0.4, "laptop", LAPTOP)], depth, T, INTR, 1)
    out = m.update([det(box, 0.6, "laptop", LAPTOP)], depth, T, INTR, 2)
    assert len(m) == 1
    t = m.targets[0]
    assert t.class_name == "laptop" and t.class_id == LAPTOP and t.n_confirmations == 2
    dist = t.class_distribution()
    assert list(dist) == ["laptop", "tv"]
    assert dist["laptop"] == pytest.approx(2 / 3) and dist["tv"] == pytest.approx(1 / 3)
    assert [b.label for b in out] == ["laptop"] and out[0].class_id == LAPTOP  # boxes carry the mode


def test_incompatible_classes_at_one_place_stay_apart():
    m = GlobalTargetMap(TargetMapConfig(min_confirmations=0))
    T = np.eye(4)
    depth = card_scene(INTR, T)
    box = card_box(INTR, T)
    m.update([det(box, 0.9, "tv", TV)], depth, T, INTR, 0)
    m.update([det(box, 0.9, "cup", CUP)], depth, T, INTR, 1)
    assert sorted(t.class_name for t in m.targets) == ["cup", "tv"]
