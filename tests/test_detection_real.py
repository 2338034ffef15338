"""Bundled ONNX detectors: decoding on hand-built network outputs, and real TUM desk frames."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

import detection
from detection.base import box_iou, nms
from detection.nanodet import INPUT_SIZE, NanoDetDetector
from detection.ssd import OIDV4_DROPPED, OIDV4_TO_COCO, SSDMobileNetV2Detector, ssd_anchors
from detection.vocabulary import COCO80, class_id

TUM_DIR = Path(__file__).parent / "data" / "tum" / "rgb"
SHARED_TUM = Path(__file__).resolve().parents[2] / "shared" / "data" / "tum_fr1_xyz_250" / "rgb"  # beside the checkout
DESK_CLASSES = {"tv", "keyboard", "mouse", "cup"}


def load_rgb(path: Path) -> np.ndarray:
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert bgr is not None, path
    return np.ascontiguousarray(bgr[:, :, ::-1])


@pytest.fixture(scope="module")
def detectors():
    return {"nanodet": detection.create("nanodet", device="cpu"), "ssd": detection.create("ssd", device="cpu")}


@pytest.fixture(scope="module")
def tum_frames():
    files = sorted(TUM_DIR.glob("*.png"))
    assert len(files) >= 2, "tests/data/tum/rgb must hold the copied TUM frames"
    return [load_rgb(f) for f in files]


# --- generic helpers --------------------------------------------------------------------------

def test_box_iou_hand_computed():
    a = np.array([[0, 0, 10, 10]])
    b = np.array([[5, 0, 15, 10], [20, 20, 30, 30], [0, 0, 10, 10]])
    np.testing.assert_allclose(box_iou(a, b), [[50 / 150, 0.0, 1.0]])


def test_nms_suppresses_within_class_only():
    boxes = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [0, 0, 10, 10], [50, 50, 60, 60]], dtype=float)
    scores = np.array([0.9, 0.8, 0.7, 0.6])
    # IoU(0, 1) = 90 / 110 = 0.82 > 0.5: box 1 suppressed; box 2 is another class.
    assert nms(boxes, scores, 0.5, np.array([0, 0, 1, 0])).tolist() == [0, 2, 3]
    # Class-agnostic: box 2 (identical to 0) goes too.
    assert nms(boxes, scores, 0.5).tolist() == [0, 3]
    assert nms(boxes, scores, 0.85, np.array([0, 0, 1, 0])).tolist() == [0, 1, 2, 3]


# --- NanoDet decoding -------------------------------------------------------------------------

def test_nanodet_gfl_decoding_hand_computed(detectors):
    det: NanoDetDetector = detectors["nanodet"]
    outputs = {}
    for (score_name, dist_name), stride in zip(det._output_order, (8, 16, 32)):
        cells = (INPUT_SIZE // stride) ** 2
        outputs[score_name] = np.zeros((1, cells, 80), np.float32)
        outputs[dist_name] = np.zeros((1, cells, 44), np.float32)
    score_name, dist_name = det._output_order[1]  # stride 16, g = 26
    cell = 5 * 26 + 3  # centre x = 3.5 * 16 = 56, y = 5.5 * 16 = 88
    outputs[score_name][0, cell, class_id("cup")] = 0.9
    bins = outputs[dist_name][0, cell].reshape(4, 11)
    for side, b in enumerate((2, 1, 3, 0)):  # left 32 px, top 16, right 48, bottom 0
        bins[side, b] = 60.0
    boxes, scores, labels = det.decode(outputs, width=2 * INPUT_SIZE, height=INPUT_SIZE)
    assert labels.tolist() == [class_id("cup")]
    np.testing.assert_allclose(scores, [0.9], rtol=1e-6)
    # input pixels (24, 72, 104, 88), x scaled by 2
    np.testing.assert_allclose(boxes, [[48, 72, 208, 88]], atol=1e-3)


def test_nanodet_outputs_matched_by_shape(detectors):
    det = detectors["nanodet"]
    shapes = {o.name: tuple(o.shape[1:]) for o in det.session.get_outputs()}
    for (s, d), stride in zip(det._output_order, (8, 16, 32)):
        g2 = (416 // stride) ** 2
        assert shapes[s] == (g2, 80) and shapes[d] == (g2, 44)


# --- SSD anchors and decoding -----------------------------------------------------------------

def test_ssd_anchor_layout():
    a = ssd_anchors()
    assert a.shape == (1917, 4)  # 19*19*3 + (10*10 + 5*5 + 3*3 + 2*2 + 1) * 6
    # layer 0, cell (0, 0): scale 0.1 ratio 1, then scale 0.2 ratio 2 and 0.5
    np.testing.assert_allclose(a[0], [0.5 / 19, 0.5 / 19, 0.1, 0.1])
    np.testing.assert_allclose(a[1], [0.5 / 19, 0.5 / 19, 0.2 / math.sqrt(2), 0.2 * math.sqrt(2)])
    np.testing.assert_allclose(a[2], [0.5 / 19, 0.5 / 19, 0.2 * math.sqrt(2), 0.2 / math.sqrt(2)])
    # ordered y, then x: anchor 3 is cell (y=0, x=1)
    np.testing.assert_allclose(a[3, :2], [0.5 / 19, 1.5 / 19])
    # layer 1 starts at 1083: scale 0.35; its 6th anchor is sqrt(0.35 * 0.5)
    np.testing.assert_allclose(a[1083], [0.05, 0.05, 0.35, 0.35])
    np.testing.assert_allclose(a[1088, 2:], [math.sqrt(0.35 * 0.5)] * 2)
    # last anchor: layer 5 (1x1 map), scale 0.95 extra anchor sqrt(0.95 * 1)
    np.testing.assert_allclose(a[-1], [0.5, 0.5, math.sqrt(0.95), math.sqrt(0.95)])


def test_ssd_decoding_hand_computed(detectors):
    det: SSDMobileNetV2Detector = detectors["ssd"]
    enc = np.zeros((1917, 4), np.float32)
    logits = np.full((1917, 24), -10.0, np.float32)
    k = 1083  # anchor (0.05, 0.05, 0.35, 0.35)
    enc[k] = [10.0, 0.0, 5.0 * math.log(2.0), 0.0]  # cy = ya + ha, h doubled
    labels_file = Path(detection.__file__).parent / "models" / "oidv4_labels.txt"
    labels = [l.strip() for l in labels_file.read_text().splitlines()]
    logits[k, labels.index("Mug")] = 5.0
    logits[k + 1, labels.index("Box")] = 5.0  # dropped class: never output
    boxes, scores, ids = det.decode(enc, logits, width=300, height=600)
    assert ids.tolist() == [class_id("cup")]
    np.testing.assert_allclose(scores, [1 / (1 + math.exp(-5))], rtol=1e-6)
    cx, cy, w, h = 0.05, 0.05 + 0.35, 0.35, 0.7
    expected = [(cx - w / 2) * 300, (cy - h / 2) * 600, (cx + w / 2) * 300, (cy + h / 2) * 600]
    expected = np.clip(expected, 0, [300, 600, 300, 600])
    np.testing.assert_allclose(boxes[0], expected, atol=1e-4)


def test_oidv4_mapping_covers_every_label():
    labels = (Path(detection.__file__).parent / "models" / "oidv4_labels.txt").read_text().split("\n")
    labels = [l.strip() for l in labels if l.strip()][1:]
    assert len(labels) == 23
    assert set(labels) == set(OIDV4_TO_COCO) | set(OIDV4_DROPPED)
    assert all(v in COCO80 for v in OIDV4_TO_COCO.values())
    assert OIDV4_TO_COCO["Computer monitor"] == "tv" and OIDV4_TO_COCO["Coffee cup"] == "cup"


# --- real frames ------------------------------------------------------------------------------

def check_well_formed(dets, det, rgb):
    h, w = rgb.shape[:2]
    for d in dets:
        assert 0 <= d.x_left < d.x_right <= w and 0 <= d.y_top < d.y_bottom <= h
        assert 0.0 <= d.score <= 1.0
        assert d.class_name in COCO80 and COCO80[d.class_id] == d.class_name
        assert d.class_name in det.classes


@pytest.mark.parametrize("name", ["nanodet", "ssd"])
def test_bundled_detector_finds_desk_objects(detectors, tum_frames, name):
    det = detectors[name]
    found = set()
    for rgb in tum_frames:
        dets = det.detect(rgb)
        check_well_formed(dets, det, rgb)
        found |= {d.class_name for d in dets}
    assert found & DESK_CLASSES, f"{name} found only {sorted(found)} on the TUM desk frames"


def test_ssd_monitor_box_matches_hand_label(detectors):
    """Frame 0's monitor, labelled by hand (x 288..570, y 52..330 px): the decoded tv box must overlap it."""
    rgb = load_rgb(TUM_DIR / "1305031102.175304.png")
    tvs = [d for d in detectors["ssd"].detect(rgb) if d.class_name == "tv"]
    assert tvs, "SSD found no tv on TUM frame 0"
    assert box_iou(np.array([tvs[0].xyxy]), np.array([[288, 52, 570, 330]]))[0, 0] >= 0.5


def test_detector_rejects_bad_input(detectors):
    with pytest.raises(ValueError, match="HxWx3 uint8"):
        detectors["nanodet"].detect(np.zeros((480, 640), np.uint8))
    with pytest.raises(ValueError, match="HxWx3 uint8"):
        detectors["ssd"].detect(np.zeros((480, 640, 3), np.float32))


@pytest.mark.skipif(not SHARED_TUM.is_dir(), reason="shared TUM data not present")
@pytest.mark.parametrize("name", ["nanodet", "ssd"])
def test_desk_objects_on_most_shared_frames(detectors, name):
    files = sorted(SHARED_TUM.glob("*.png"))[::50]
    hits = sum(bool({d.class_name for d in detectors[name].detect(load_rgb(f))} & DESK_CLASSES) for f in files)
    assert hits >= len(files) // 2, f"{name}: desk objects on {hits}/{len(files)} frames"


def test_factory_unknown_name_lists_known():
    with pytest.raises(ValueError) as err:
        detection.create("yolov99")
    msg = str(err.value)
    assert "yolov99" in msg and all(k in msg for k in ("nanodet", "ssd", "torchvision", "replay", "simulated"))


def test_model_path_override_missing_file():
    with pytest.raises(FileNotFoundError, match="no_such.onnx"):
        detection.create("nanodet", model_path="/nonexistent/no_such.onnx")
