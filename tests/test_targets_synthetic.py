"""End to end on a synthetic scene: fusing the simulated detector's boxes with Algorithm 1 must
beat the raw per-frame boxes (the paper's Table 1 effect), with ground-truth poses."""

from __future__ import annotations

import json

import pytest

import detection
from objectfusion.metrics.detection import detection_scores
from objectfusion.targets import GlobalTargetMap, TargetMapConfig


def test_fusion_beats_raw_detections_on_multi(tmp_path):
    synthetic = pytest.importorskip("objectfusion.synthetic")
    seq = synthetic.SyntheticSequence("multi", frames=120, seed=3, noise=True, width=320, height=240)
    frames = [seq[i] for i in range(0, 120, 4)]
    (tmp_path / "gt").mkdir()
    with open(tmp_path / "gt" / "boxes.jsonl", "w") as f:
        for fr in frames:
            boxes = [{k: b[k] for k in ("x_left", "y_top", "width", "height", "class_name", "class_id", "instance_id",
                                        "visibility")} for b in fr.extras["boxes"]]
            f.write(json.dumps({"index": fr.index, "timestamp": fr.timestamp, "boxes": boxes}) + "\n")
    sim = detection.create("simulated", path=str(tmp_path), seed=3)
    m = GlobalTargetMap(TargetMapConfig())
    raw, fused, gt = {}, {}, {}
    for fr in frames:
        raw[fr.index] = sim.detect(fr.color, frame_index=fr.index)
        fused[fr.index] = m.update(raw[fr.index], fr.depth, fr.gt_pose, seq.intrinsics, fr.index)
        gt[fr.index] = fr.extras["boxes"]
    r = detection_scores(raw, gt, iou=0.7, skip_first=10)
    f = detection_scores(fused, gt, iou=0.7, skip_first=10)
    assert r["tp"] > 20  # the scene really has detectable objects
    # the acceptance targets of the issue (measured here: raw P 0.76 F 0.79, fused P 0.98 F 0.98)
    assert f["precision"] >= r["precision"] + 0.10
    assert f["f"] >= r["f"] + 0.05
    assert f["recall"] >= r["recall"] - 0.05
    # fused boxes carry stable ids: far fewer distinct ids than reported boxes
    ids = {b.target_id for bs in fused.values() for b in bs}
    assert 0 < len(ids) < sum(len(bs) for bs in fused.values()) / 3
