"""Checkpoints and --resume (#14): a resumed run's outputs are the uninterrupted run's; a torn
checkpoint falls back to the previous one; another dataset or config is refused; a fatal frame
error keeps the work done."""

from __future__ import annotations

import json
import logging
import shutil

import numpy as np
import pytest

from objectfusion.config import load_run_config
from objectfusion.datasets import DatasetError
from objectfusion.run import run
from objectfusion.run.checkpoint import CheckpointError, list_checkpoints, read_checkpoint
from objectfusion.synthetic import SyntheticSequence, write_sequence
from surfels.trajectory import read_tum_trajectory

FRAMES = 14
OVERRIDES = ["detection.detector=simulated", "detection.every_n=2", "output.progress=false",
             # reproducible: the semantic stage inline, on every 2nd frame (not keyframes, not on a thread)
             "detection.asynchronous=false", "detection.selection=every_n",
             "checkpoint.every_frames=4"]


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    out = tmp_path_factory.mktemp("scene") / "single"
    write_sequence(SyntheticSequence(preset="single", frames=FRAMES, seed=1, noise=True, width=320, height=240), out,
                   progress=False)
    return out


@pytest.fixture(scope="module")
def config():
    return load_run_config(overrides=OVERRIDES)


@pytest.fixture(scope="module")
def reference(scene, config, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref")
    result = run(str(scene), out, config)
    assert result.summary["status"] == "complete"
    return out


def _stop_at(index: int):
    def on_frame(pipe, frame, result, processed):
        if frame.index == index:
            raise KeyboardInterrupt

    return on_frame


def _assert_same_outputs(a, b):
    ta, pa = read_tum_trajectory(a / "trajectory.txt")
    tb, pb = read_tum_trajectory(b / "trajectory.txt")
    assert len(pa) == len(pb) == FRAMES
    np.testing.assert_array_equal(ta, tb)
    assert np.abs(pa[:, :3, 3] - pb[:, :3, 3]).max() < 5e-4
    objects = lambda d: {(o["id"], o["class_name"]) for o in json.loads((d / "objects.json").read_text())["objects"]}  # noqa: E731
    assert objects(a) == objects(b) and objects(a)
    assert (a / "detections.jsonl").read_text() == (b / "detections.jsonl").read_text()
    sa, sb = (json.loads((d / "summary.json").read_text()) for d in (a, b))
    assert sa["surfels"] == sb["surfels"] and sa["frames"] == sb["frames"] == FRAMES
    assert sa["tracking_events"] == sb["tracking_events"]


def test_interrupt_and_resume_match_the_uninterrupted_run(scene, config, reference, tmp_path):
    out = tmp_path / "run"
    part = run(str(scene), out, config, on_frame=_stop_at(9))
    assert part.summary["status"] == "interrupted" and part.summary["last_frame"] == 9
    assert [p.name for p in list_checkpoints(out)] == ["000010", "000008"]  # the newest two
    done = run(str(scene), out, config, resume=True)
    assert done.summary["status"] == "complete" and done.summary["resumed_from"] == 10
    _assert_same_outputs(reference, out)
    # resuming a complete run has nothing to do
    assert run(str(scene), out, config, resume=True).pipeline is None


def test_torn_checkpoint_falls_back_to_the_previous_one(scene, config, reference, tmp_path, caplog):
    out = tmp_path / "run"
    run(str(scene), out, config, on_frame=_stop_at(9))
    newest = out / "checkpoints" / "000010" / "map.surfels"
    data = bytearray(newest.read_bytes())
    data[len(data) // 2] ^= 0xFF
    newest.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="checksum"):
        read_checkpoint(newest.parent)
    with caplog.at_level(logging.WARNING):
        done = run(str(scene), out, config, resume=True)
    assert "000010" in caplog.text and "checksum" in caplog.text
    assert done.summary["resumed_from"] == 8
    _assert_same_outputs(reference, out)


def test_torn_manifest_falls_back(scene, config, tmp_path):
    out = tmp_path / "run"
    run(str(scene), out, config, on_frame=_stop_at(5))
    (out / "checkpoints" / "000006" / "manifest.json").write_text('{"format": "objectfusion.chec')
    done = run(str(scene), out, config, resume=True)
    assert done.summary["resumed_from"] == 4 and done.summary["frames"] == FRAMES


def test_resume_with_another_config_or_dataset_is_refused(scene, config, tmp_path):
    out = tmp_path / "run"
    run(str(scene), out, config, on_frame=_stop_at(5))
    other = load_run_config(overrides=OVERRIDES + ["targets.iou_threshold=0.3"])
    with pytest.raises(CheckpointError, match=r"targets\.iou_threshold: checkpoint has 0\.5, now 0\.3"):
        run(str(scene), out, other, resume=True)
    moved = tmp_path / "copy"
    shutil.copytree(scene, moved)
    with pytest.raises(CheckpointError, match="dataset spec"):
        run(str(moved), out, config, resume=True)
    # the progress bar is presentation only
    quiet = load_run_config(overrides=OVERRIDES + ["output.progress=true"])
    assert run(str(scene), out, quiet, resume=True).summary["status"] == "complete"


def test_fatal_frame_error_keeps_the_work_and_resume_finishes(scene, config, reference, tmp_path):
    data = tmp_path / "data"
    shutil.copytree(scene, data)
    bad = sorted((data / "depth").iterdir())[7]
    good = bad.read_bytes()
    bad.write_bytes(good[:40])  # truncated PNG
    out = tmp_path / "run"
    with pytest.raises(DatasetError, match=bad.name):
        run(str(data), out, config)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed" and bad.name in summary["reason"] and summary["last_frame"] == 6
    _, poses = read_tum_trajectory(out / "trajectory.txt")
    assert len(poses) == 7 and (out / "map.surfels").is_file() and (out / "objects.json").is_file()
    bad.write_bytes(good)
    done = run(str(data), out, config, resume=True)
    assert done.summary["status"] == "complete" and done.summary["resumed_from"] == 7
    ta, pa = read_tum_trajectory(reference / "trajectory.txt")
    tb, pb = read_tum_trajectory(out / "trajectory.txt")
    assert np.abs(pa[:, :3, 3] - pb[:, :3, 3]).max() < 5e-4


def test_disk_full_mid_run_is_a_clear_error_and_resumable(scene, config, reference, tmp_path, monkeypatch):
    import errno

    from objectfusion.run.frame_images import FrameImageWriter
    from objectfusion.run_folder.read import RunFolderError

    real_write = FrameImageWriter.write

    def full_disk(self, p, color):
        if p.index == 6:
            raise OSError(errno.ENOSPC, "No space left on device", str(self.thumbnails / "000006.jpg"))
        real_write(self, p, color)

    monkeypatch.setattr(FrameImageWriter, "write", full_disk)
    out = tmp_path / "run"
    with pytest.raises(RunFolderError, match=r"000006\.jpg: cannot write \(No space left on device\).*--resume"):
        run(str(scene), out, config)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed" and "No space left" in summary["reason"]
    monkeypatch.setattr(FrameImageWriter, "write", real_write)
    done = run(str(scene), out, config, resume=True)
    assert done.summary["status"] == "complete"
    _assert_same_outputs(reference, out)


def test_unusable_output_folder_is_refused_before_the_run(scene, config, tmp_path):
    from objectfusion.run_folder.read import RunFolderError

    a_file = tmp_path / "file"
    a_file.write_text("x")
    with pytest.raises(RunFolderError, match="is not a folder|cannot be created"):
        run(str(scene), a_file / "out", config)
    with pytest.raises(RunFolderError, match="exists and is not a folder"):
        run(str(scene), a_file, config)
    huge = load_run_config(overrides=OVERRIDES + ["output.min_free_mb=1000000000"])
    with pytest.raises(RunFolderError, match=r"MiB free on its disk.*output\.min_free_mb"):
        run(str(scene), tmp_path / "out", huge)
    assert not (tmp_path / "out" / "config.yaml").exists()


@pytest.mark.parametrize("damage", ["map.surfels", "trajectory.txt", "objects.json", "detections.jsonl"])
def test_damaged_run_folder_names_the_file(scene, reference, tmp_path, damage, capsys):
    from objectfusion.cli import main

    folder = tmp_path / "damaged"
    shutil.copytree(reference, folder)
    p = folder / damage
    p.write_bytes(b"\xff\xfe" + p.read_bytes()[: len(p.read_bytes()) // 3])
    commands = {"map.surfels": ["export", str(folder), "--format", "ply", "--out", str(tmp_path / "o")],
                "trajectory.txt": ["eval", "run", str(folder), "--gt", str(scene), "--no-grabcut"],
                "objects.json": ["export", str(folder), "--format", "ply", "--out", str(tmp_path / "o")],
                "detections.jsonl": ["eval", "run", str(folder), "--gt", str(scene), "--no-grabcut"]}
    assert main(commands[damage]) == 2
    assert damage in capsys.readouterr().err


# The default semantic stage: asynchronous (a worker thread), keyframe selection (EnvSLAM). Poses
# from the ground truth: keyframes are chosen by how far the camera moved, and the tracker's
# estimate of the 14-frame single scene moves too little (9 mm in 9 frames) to select any.
DEFAULT_SEMANTIC = ["detection.detector=simulated", "output.progress=false", "checkpoint.every_frames=4",
                    "slam.pose_source=ground_truth"]


def _detection_frames(folder):
    return [json.loads(line)["frame"] for line in (folder / "detections.jsonl").read_text().splitlines()]


def test_resume_under_the_default_asynchronous_keyframe_semantic_stage(scene, tmp_path):
    """Checkpoints wait for the job in flight and carry the keyframe selector's last processed
    frame, so a resumed run of the default configuration ends with the uninterrupted run's poses
    and objects, and its detection log continues the checkpointed one without repeating or losing
    a frame. (Which frames the worker takes may depend on timing, so the logs are compared as
    consistent, not byte for byte.)"""
    config = load_run_config(overrides=DEFAULT_SEMANTIC)
    assert config.detection.asynchronous and config.detection.selection == "keyframe"
    ref = tmp_path / "ref"
    assert run(str(scene), ref, config).summary["status"] == "complete"
    out = tmp_path / "run"
    part = run(str(scene), out, config, on_frame=_stop_at(9))
    assert part.summary["status"] == "interrupted"
    ckpt = read_checkpoint(list_checkpoints(out)[0])
    assert ckpt.frames_done == 10
    selector = ckpt.state["pipeline"]["semantic"]["selector_last"]
    before = _detection_frames(out)
    assert before and selector["index"] == before[-1]  # the selector's reference is the last frame logged
    done = run(str(scene), out, config, resume=True)
    assert done.summary["status"] == "complete" and done.summary["resumed_from"] == 10
    after = _detection_frames(out)
    assert after[: len(before)] == before and after == sorted(set(after))
    gaps = np.diff(after)
    assert len(after) >= 3 and (gaps >= config.detection.every_n).all()
    ta, pa = read_tum_trajectory(ref / "trajectory.txt")
    tb, pb = read_tum_trajectory(out / "trajectory.txt")
    assert len(pa) == len(pb) == FRAMES
    np.testing.assert_array_equal(ta, tb)
    assert np.abs(pa[:, :3, 3] - pb[:, :3, 3]).max() < 5e-4
    objects = lambda d: {(o["id"], o["class_name"]) for o in json.loads((d / "objects.json").read_text())["objects"]}  # noqa: E731
    assert objects(ref) == objects(out) and objects(ref)
