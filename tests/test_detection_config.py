"""DetectionConfig: allowed field types, and the factory wiring from config."""

from __future__ import annotations

import dataclasses
import json
import typing

import pytest

import detection
from detection import DetectionConfig, SimulatedNoiseConfig, create_from_config

ALLOWED = {int, float, bool, str, type(None)}


def check_types(cls):
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        t = hints[f.name]
        if dataclasses.is_dataclass(t):
            check_types(t)
            continue
        origin = typing.get_origin(t)
        args = typing.get_args(t)
        if origin in (list, tuple, typing.Union, typing.Literal):
            assert origin is typing.Literal or set(args) - {Ellipsis} <= ALLOWED, (cls.__name__, f.name, t)
        else:
            assert t in ALLOWED, (cls.__name__, f.name, t)


def test_config_field_types_are_plain():
    check_types(DetectionConfig)
    cfg = DetectionConfig()
    assert (cfg.detector, cfg.every_n, cfg.asynchronous, cfg.selection) == ("nanodet", 4, True, "keyframe")
    assert isinstance(cfg.simulated, SimulatedNoiseConfig)


def test_create_from_config_simulated_uses_sequence_dir(tmp_path):
    (tmp_path / "gt").mkdir()
    (tmp_path / "gt" / "boxes.jsonl").write_text(json.dumps({"index": 0, "timestamp": 0.0, "boxes": [
        {"x_left": 10, "y_top": 10, "width": 100, "height": 100, "class_name": "cup", "class_id": 41,
         "instance_id": 1, "visibility": 1.0}]}) + "\n")
    cfg = DetectionConfig(detector="simulated", seed=5,
                          simulated=SimulatedNoiseConfig(false_positives_per_frame=0.0, duplicate_prob=0.0))
    det = create_from_config(cfg, sequence_dir=str(tmp_path))
    assert det.seed == 5 and det.noise.false_positives_per_frame == 0.0
    with pytest.raises(ValueError, match="needs a path"):
        create_from_config(cfg)
    with pytest.raises(ValueError, match="nanodet.*only replay"):
        detection.create("nanodet:foo")


def test_create_from_config_onnx_options():
    det = create_from_config(DetectionConfig(detector="ssd", score_threshold=0.6, nms_iou=0.4, device="cpu", tiles_cols=1))
    assert (det.name, det.score_threshold, det.nms_iou) == ("ssd", 0.6, 0.4)
    # the default config adds 2x1 test-time tiles around the same detector
    tiled = create_from_config(DetectionConfig(detector="ssd", score_threshold=0.6, device="cpu"))
    assert tiled.name == "ssd+tiles2x1" and tiled.inner.score_threshold == 0.6


def test_detection_never_imports_objectfusion_or_surfels():
    import subprocess
    import sys

    code = ("import sys, detection, detection.nanodet, detection.ssd, detection.simulated, detection.replay, "
            "detection.scheduling, detection.torchvision_frcnn; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('objectfusion', 'surfels')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
