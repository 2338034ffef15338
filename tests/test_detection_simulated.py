"""Simulated detector: its measured precision / recall follow its configured noise model."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import detection
from detection import MatchCounts, SimulatedNoiseConfig, match_detections
from detection.simulated import SIMILAR_CLASSES, SimulatedDetector, miss_probability

W, H = 640, 480


def write_boxes(path: Path, frames: list[list[dict]]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as f:
        for i, boxes in enumerate(frames):
            f.write(json.dumps({"index": i, "timestamp": i / 30.0, "boxes": boxes}) + "\n")
    return path


def box(x, y, w, h, name, inst, vis=1.0):
    return {"x_left": x, "y_top": y, "width": w, "height": h, "class_name": name,
            "class_id": detection.vocabulary.class_id(name), "instance_id": inst, "visibility": vis}


# Four well separated boxes per frame: large visible, large half-occluded, small (20 px), and a
# class without a similar class (no confusion possible: "person" is not in SIMILAR_CLASSES).
FIXED = [box(40, 40, 120, 100, "cup", 1), box(300, 40, 200, 150, "tv", 2, 0.5),
         box(60, 300, 20, 20, "mouse", 3), box(400, 280, 100, 160, "person", 4)]
assert "person" not in SIMILAR_CLASSES


def measure(det: SimulatedDetector, frames: range, iou=0.7) -> MatchCounts:
    counts = MatchCounts()
    for i in frames:
        counts += match_detections(det.detect(image_size=(W, H), frame_index=i), det.ground_truth(i), iou)
    return counts


def test_precision_recall_match_analytic_expectation(tmp_path):
    n = 1500
    path = write_boxes(tmp_path / "seq" / "gt" / "boxes.jsonl", [FIXED] * n)
    noise = SimulatedNoiseConfig(jitter_center=0.0, jitter_size=0.0, miss_base=0.1, miss_occlusion=0.4,
                                 miss_small=0.5, small_box_px=40.0, confusion_prob=0.2, duplicate_prob=0.3,
                                 false_positives_per_frame=0.5, fp_score_std=0.05, tp_score_std=0.05)
    det = detection.create("simulated", path=tmp_path / "seq", seed=3, noise=noise, score_threshold=0.0)
    # Hand-computed miss probabilities: 0.1; 0.1 + 0.4 * 0.5 = 0.3; 0.1 + 0.5 * (1 - 20/40) = 0.35; 0.1.
    p_miss = np.array([0.1, 0.3, 0.35, 0.1])
    widths, heights = [120, 200, 20, 100], [100, 150, 20, 160]
    np.testing.assert_allclose(miss_probability([1, 0.5, 1, 1], widths, heights, noise), p_miss)
    confusable = np.array([1, 1, 1, 0])
    hit = 1 - p_miss
    tp = (hit * (1 - 0.2 * confusable)).sum()
    fp = (hit * 0.2 * confusable).sum() + hit.sum() * 0.3 + 0.5  # confused + duplicates + random
    counts = measure(det, range(n))
    assert counts.recall == pytest.approx(tp / 4, abs=0.015)
    assert counts.precision == pytest.approx(tp / (tp + fp), abs=0.015)


def realistic_frames(n: int, seed: int = 1) -> list[list[dict]]:
    rng = np.random.default_rng(seed)
    names = ["cup", "tv", "keyboard", "mouse", "book", "chair", "bottle", "laptop"]
    frames = []
    for _ in range(n):
        boxes = []
        for k in range(int(rng.integers(3, 8))):
            side, aspect = rng.uniform(25, 250), np.exp(rng.uniform(-0.6, 0.6))
            w, h = side * np.sqrt(aspect), side / np.sqrt(aspect)
            vis = 1.0 if rng.random() < 0.7 else rng.uniform(0.1, 1.0)
            boxes.append(box(rng.uniform(0, W - w), rng.uniform(0, H - h), w, h, names[k % len(names)], k, vis))
        frames.append(boxes)
    return frames


@pytest.fixture(scope="module")
def realistic(tmp_path_factory):
    return write_boxes(tmp_path_factory.mktemp("sim") / "boxes.jsonl", realistic_frames(400))


def test_defaults_look_like_a_per_frame_cnn(realistic):
    """Paper Table 1 (Faster R-CNN baseline): precision ~0.65-0.8, recall ~0.75-0.95 at IoU 0.7."""
    counts = measure(SimulatedDetector(realistic, seed=0), range(400))
    assert 0.65 <= counts.precision <= 0.8, counts
    assert 0.75 <= counts.recall <= 0.95, counts


def test_noise_free_config_reproduces_ground_truth(realistic):
    clean = SimulatedNoiseConfig(miss_base=0, miss_occlusion=0, miss_small=0, min_visibility=0, jitter_center=0,
                                 jitter_size=0, confusion_prob=0, false_positives_per_frame=0, duplicate_prob=0)
    counts = measure(SimulatedDetector(realistic, noise=clean, score_threshold=0.0), range(50), iou=0.999)
    assert counts.fp == 0 and counts.fn == 0 and counts.tp > 150


def test_misses_grow_with_occlusion_and_smallness(tmp_path):
    frame = [box(20, 20, 150, 150, "cup", 0), box(300, 20, 150, 150, "cup", 1, vis=0.3),
             box(100, 300, 12, 12, "cup", 2), box(400, 300, 150, 150, "cup", 3, vis=0.05)]
    det = SimulatedDetector(write_boxes(tmp_path / "b.jsonl", [frame] * 600), seed=0)
    seen = np.zeros(4)
    for i in range(600):
        for d in det.detect(image_size=(W, H), frame_index=i):
            if d.extras["kind"] in ("true", "confused"):
                seen[d.extras["instance_id"]] += 1
    rate = seen / 600
    cfg = det.noise  # defaults: p_miss 0.04 (visible), 0.04 + 0.5 * 0.7 = 0.39 (occluded),
    p = np.array([cfg.miss_base, cfg.miss_base + cfg.miss_occlusion * 0.7,
                  cfg.miss_base + cfg.miss_small * (1 - 12 / cfg.small_box_px)])
    # TP scores drop with occlusion, so a few occluded detections fall under score_threshold.
    np.testing.assert_allclose(rate[:3], 1 - p, atol=0.05)
    assert rate[1] < rate[0] - 0.2 and rate[2] < rate[0] - 0.2
    assert rate[3] == 0  # below min_visibility: never detected


def test_scores_separate_true_from_false(realistic):
    det = SimulatedDetector(realistic, seed=0)
    true, false = [], []
    for i in range(200):
        for d in det.detect(image_size=(W, H), frame_index=i):
            assert 0.0 <= d.score <= 1.0 and 0 <= d.x_left < d.x_right <= W and 0 <= d.y_top < d.y_bottom <= H
            (true if d.extras["kind"] == "true" else false).append(d.score)
    assert {"true"} != set() and len(false) > 50
    assert np.mean(true) > np.mean(false) + 0.2
    kinds = {d.extras["kind"] for i in range(200) for d in det.detect(image_size=(W, H), frame_index=i)}
    assert kinds == {"true", "confused", "duplicate", "random"}


def test_frame_output_independent_of_call_order(realistic):
    a = SimulatedDetector(realistic, seed=7)
    b = SimulatedDetector(realistic, seed=7)
    forward = [a.detect(image_size=(W, H), frame_index=i) for i in range(10)]
    backward = [b.detect(image_size=(W, H), frame_index=i) for i in reversed(range(10))][::-1]
    assert forward == backward
    other = SimulatedDetector(realistic, seed=8)
    assert [other.detect(image_size=(W, H), frame_index=i) for i in range(10)] != forward
    rgb = np.zeros((H, W, 3), np.uint8)
    assert a.detect(rgb, frame_index=3) == forward[3]
    assert a.detect(rgb, timestamp=3 / 30.0) == forward[3]


def test_bad_inputs(tmp_path):
    with pytest.raises(FileNotFoundError, match="boxes.jsonl"):
        detection.create("simulated", path=tmp_path)
    bad = write_boxes(tmp_path / "b.jsonl", [[{"x_left": 1, "y_top": 1, "width": 2, "class_name": "cup"}]])
    with pytest.raises(ValueError, match=r"b\.jsonl:1.*height"):
        SimulatedDetector(bad)
    good = write_boxes(tmp_path / "g.jsonl", [FIXED])
    with pytest.raises(TypeError, match="jiter"):
        SimulatedDetector(good, jiter_center=0.1)
    with pytest.raises(ValueError, match="frame_index"):
        SimulatedDetector(good).detect(np.zeros((H, W, 3), np.uint8))


def test_truncated_boxes_are_missed_more():
    cfg = SimulatedNoiseConfig()
    p = miss_probability([1.0, 1.0], [100, 100], [100, 100], cfg, truncated=[False, True])
    np.testing.assert_allclose(p, [cfg.miss_base, cfg.miss_base + cfg.miss_truncated])


def test_on_a_generated_synthetic_sequence(tmp_path):
    """End to end with the synthetic generator's gt/boxes.jsonl (objectfusion is used by the test only)."""
    synthetic = pytest.importorskip("objectfusion.synthetic")
    seq = synthetic.SyntheticSequence("multi", frames=8, seed=0, noise=False)
    out = synthetic.write_sequence(seq, tmp_path / "multi")
    det = detection.create("simulated", path=out, seed=0)
    counts = MatchCounts()
    for i in range(8):
        dets = det.detect(frame_index=i, image_size=(seq.intrinsics.width, seq.intrinsics.height))
        counts += match_detections(dets, det.ground_truth(i), 0.7)
    assert counts.tp + counts.fn >= 40, counts  # the scene shows several objects per frame
    # Few boxes (about 70): wide bounds around the tuned 0.65-0.8 / 0.75-0.95.
    assert 0.55 <= counts.precision <= 0.9, counts
    assert 0.65 <= counts.recall <= 0.97, counts
