"""Replay detector: JSON-lines and YOLO-folder formats, round trips and error messages."""

from __future__ import annotations

import json

import numpy as np
import pytest

import detection
from detection import Detection, DetectionBatch, ReplayDetector, write_jsonl, write_yolo_folder

RGB = np.zeros((480, 640, 3), np.uint8)


def sample_batches():
    return [
        DetectionBatch(0, 100.0, [Detection(10.5, 20.25, 50.0, 40.0, "cup", 41, 0.9),
                                  Detection(300.0, 100.0, 200.0, 150.0, "tv", 62, 0.55)], 12.0),
        DetectionBatch(4, 100.133333, [], 11.0),
        DetectionBatch(8, 100.266667, [Detection(0.0, 0.0, 640.0, 480.0, "dining table", 60, 0.31)], 10.0),
    ]


def same(a: list[Detection], b: list[Detection], atol=1e-9):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert (x.class_name, x.class_id) == (y.class_name, y.class_id)
        np.testing.assert_allclose([x.x_left, x.y_top, x.width, x.height, x.score],
                                   [y.x_left, y.y_top, y.width, y.height, y.score], atol=atol)


def test_jsonl_round_trip_by_frame_and_timestamp(tmp_path):
    path = write_jsonl(tmp_path / "dets.jsonl", sample_batches())
    replay = detection.create(f"replay:{path}")
    assert replay.frames == [0, 4, 8]
    for batch in sample_batches():
        got = replay.detect(RGB, frame_index=batch.frame_index)
        same(got, batch.detections)
        assert all(d.frame_index == batch.frame_index for d in got)
        same(replay.detect(RGB, timestamp=batch.timestamp + 2e-4), batch.detections)
    assert replay.detect(RGB, frame_index=3) == []  # not stored: no detections
    assert replay.detect(RGB, timestamp=50.0) == []


def test_jsonl_accepts_xyxy_boxes_class_ids_and_comments(tmp_path):
    path = tmp_path / "ext.jsonl"
    path.write_text("# produced by some external detector\n\n" + json.dumps(
        {"timestamp": 5.0, "detections": [{"box": [10, 20, 60, 60], "class_name": "mouse", "score": 0.7},
                                          {"x_left": 1, "y_top": 2, "width": 3, "height": 4, "class_id": 73}]}) + "\n")
    dets = ReplayDetector(path).detect(timestamp=5.0)
    assert [(d.class_name, d.xyxy, d.score) for d in dets] == [("mouse", (10, 20, 60, 60), 0.7),
                                                               ("book", (1, 2, 4, 6), 1.0)]


@pytest.mark.parametrize("line, message", [
    ('{"detections": []}', "'frame'"),
    ('{"frame": 0, "detections": [{"box": [0, 0, 1, 1], "class_name": "spaceship"}]}', "spaceship"),
    ('{"frame": 0, "detections": [{"x_left": 0, "class_name": "cup"}]}', "y_top"),
    ('{"frame": 0, "detections": [{"box": [0, 0, 1, 1], "class_name": "cup", "score": 3}]}', "score"),
    ('{"frame": 0, "detections": ', "not valid JSON"),
])
def test_jsonl_errors_name_file_and_line(tmp_path, line, message):
    path = tmp_path / "bad.jsonl"
    path.write_text('{"frame": 9, "detections": []}\n' + line + "\n")
    with pytest.raises(ValueError) as err:
        ReplayDetector(path)
    assert "bad.jsonl:2" in str(err.value) and message in str(err.value)


def test_replay_needs_frame_identity_and_existing_path(tmp_path):
    path = write_jsonl(tmp_path / "d.jsonl", sample_batches())
    with pytest.raises(ValueError, match="frame_index"):
        ReplayDetector(path).detect(RGB)
    with pytest.raises(FileNotFoundError, match="nothing_here"):
        detection.create("replay", path=tmp_path / "nothing_here.jsonl")


def test_yolo_folder_round_trip(tmp_path):
    folder = write_yolo_folder(tmp_path / "yolo", sample_batches(), width=640, height=480)
    assert sorted(p.name for p in folder.glob("*.txt")) == ["0.txt", "4.txt", "8.txt"]
    replay = detection.create("replay", path=folder)
    for batch in sample_batches():
        same(replay.detect(RGB, frame_index=batch.frame_index), batch.detections, atol=1e-4)


def test_yolo_hand_written_with_classes_txt_and_timestamp_names(tmp_path):
    (tmp_path / "classes.txt").write_text("keyboard\ncup\n")
    (tmp_path / "1305031102.175304.txt").write_text("1 0.5 0.5 0.25 0.5 0.8\n0 0.1 0.2 0.1 0.1\n")
    (tmp_path / "000012.txt").write_text("0 0.5 0.5 1.0 1.0\n")
    replay = ReplayDetector(tmp_path)
    rgb = np.zeros((200, 400, 3), np.uint8)
    dets = replay.detect(rgb, timestamp=1305031102.175304)
    assert [(d.class_name, d.class_id) for d in dets] == [("cup", 41), ("keyboard", 66)]
    np.testing.assert_allclose(dets[0].xyxy, (150, 50, 250, 150))
    assert dets[0].score == pytest.approx(0.8) and dets[1].score == 1.0
    assert [d.xyxy for d in replay.detect(rgb, frame_index=12)] == [(0, 0, 400, 200)]


def test_yolo_bad_line_names_file(tmp_path):
    (tmp_path / "3.txt").write_text("5 0.5 0.5\n")
    with pytest.raises(ValueError, match=r"3\.txt:1"):
        ReplayDetector(tmp_path).detect(RGB, frame_index=3)
