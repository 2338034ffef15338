"""Eq. 22-27 against a hand-computed confusion matrix."""

import numpy as np
import pytest

from objectfusion.metrics.segmentation import (
    ConfusionMatrix, confusion_matrix, mean_accuracy, mean_iou, mean_precision, pixel_accuracy, segmentation_metrics,
)


def test_confusion_matrix_counts_pixels():
    gt = np.array([[0, 0, 1], [1, 2, 2]])
    pred = np.array([[0, 1, 1], [1, 2, 0]])
    n = confusion_matrix(gt, pred, num_classes=3)
    # n_ij = true i predicted j
    np.testing.assert_array_equal(n, [[1, 1, 0], [0, 2, 0], [1, 0, 1]])
    cm = ConfusionMatrix(3)
    cm.add(gt, pred)
    cm.add(gt, pred)  # accumulation over frames
    np.testing.assert_array_equal(cm.matrix, 2 * n)


def test_metrics_by_hand():
    # rows = truth, columns = prediction; class 3 is predicted but absent from the truth.
    n = np.array([
        [50, 10, 0, 0],
        [5, 20, 5, 0],
        [0, 0, 10, 10],
        [0, 0, 0, 0],
    ])
    # t = (60, 30, 20, 0); predicted = (55, 30, 15, 10); total = 110; n_ii = (50, 20, 10, 0)
    m = segmentation_metrics(n)
    assert m["pixel_accuracy"] == pytest.approx(80 / 110)                                       # eq. 22
    acc = [50 / 60, 20 / 30, 10 / 20]
    assert m["mean_accuracy"] == pytest.approx(np.mean(acc))                                    # eq. 23
    iou = [50 / (60 + 55 - 50), 20 / (30 + 30 - 20), 10 / (20 + 15 - 10)]
    assert m["iou"] == pytest.approx({0: iou[0], 1: iou[1], 2: iou[2]})                         # eq. 24
    assert m["mean_iou"] == pytest.approx(np.mean(iou))                                         # eq. 25
    prec = [50 / 55, 20 / 30, 10 / 15]
    assert m["precision"] == pytest.approx({0: prec[0], 1: prec[1], 2: prec[2]})               # eq. 26
    assert m["mean_precision"] == pytest.approx(np.mean(prec))                                  # eq. 27
    assert m["n_cl"] == 3
    assert m["mean_iou_no_background"] == pytest.approx(np.mean(iou[1:]))
    assert m["mean_accuracy_no_background"] == pytest.approx(np.mean(acc[1:]))
    assert m["mean_precision_no_background"] == pytest.approx(np.mean(prec[1:]))
    assert pixel_accuracy(n) == m["pixel_accuracy"] and mean_iou(n) == m["mean_iou"]
    assert mean_accuracy(n) == m["mean_accuracy"] and mean_precision(n) == m["mean_precision"]


def test_never_predicted_class_and_names():
    n = np.array([[10, 0], [4, 0]])
    m = segmentation_metrics(n, class_names=["background", "cup"])
    assert m["precision"]["cup"] == 0.0 and m["iou"]["cup"] == 0.0 and m["accuracy"]["cup"] == 0.0
    assert m["iou"]["background"] == pytest.approx(10 / 14)


def test_ignore_label_and_errors():
    cm = ConfusionMatrix(3, ignore_label=255)
    cm.add(np.array([0, 255, 2]), np.array([0, 1, 1]))
    np.testing.assert_array_equal(cm.matrix, [[1, 0, 0], [0, 0, 0], [0, 1, 0]])
    with pytest.raises(ValueError, match="shape"):
        cm.add(np.zeros((2, 2)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="0..2"):
        cm.add(np.array([3]), np.array([0]))
