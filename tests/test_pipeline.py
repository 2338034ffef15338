"""The whole pipeline on a small synthetic scene: run folder contents, metrics, bad input."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from objectfusion.config import load_run_config
from objectfusion.datasets import DatasetError
from objectfusion.evaluation import evaluate_run
from objectfusion.run_folder.read import read_jsonl
from objectfusion.run import run
from objectfusion.synthetic import SyntheticSequence, write_sequence
from surfels.map_io import load_map
from surfels.trajectory import read_tum_trajectory

FRAMES = 48


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    out = tmp_path_factory.mktemp("scene") / "multi"
    write_sequence(SyntheticSequence(preset="multi", frames=FRAMES, seed=0, noise=False, width=320, height=240), out)
    return out


@pytest.fixture(scope="module")
def run_dir(scene, tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    # Inline, every 4th frame: the reproducible mode whose processed frames this module counts.
    cfg = load_run_config(overrides=["detection.detector=simulated", "slam.pose_source=ground_truth",
                                     "detection.asynchronous=false", "detection.selection=every_n",
                                     "output.progress=false"])
    run(str(scene), out, cfg)
    return out


def test_run_folder_has_every_output(run_dir):
    for name in ("trajectory.txt", "map.surfels", "summary.json", "config.yaml", "detections.jsonl", "objects.json"):
        assert (run_dir / name).is_file(), name
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["frames"] == FRAMES and summary["tracking_failures"] == 0
    assert summary["tracking_events"] == {"failures": [], "lost_intervals": [], "relocalisations": [], "rejected_candidates": 0,
                                          "loop_closures": [], "rejected_closures": {}, "closure_reactivations": 0}
    assert summary["processed_frames"] == FRAMES // 4
    assert {"slam_ms", "targets_ms", "labelling_ms", "segmentation_ms"} <= set(summary["timings_ms"])
    stamps, poses = read_tum_trajectory(run_dir / "trajectory.txt")
    assert len(stamps) == FRAMES
    records = list(read_jsonl(run_dir / "detections.jsonl"))
    assert [r["frame"] for r in records] == list(range(0, FRAMES, 4))
    assert all("target_id" in b for r in records for b in r["fused"])
    assert all(b["target_id"] >= 1 for r in records for b in r["fused"])


def test_segmentation_images_and_objects(run_dir, scene):
    mask = cv2.imread(str(run_dir / "segmentation" / "global" / "000040.png"), cv2.IMREAD_UNCHANGED)
    assert mask.shape == (240, 320) and mask.dtype == np.uint8
    gt = cv2.imread(str(scene / "labels" / "class" / "000040.png"), cv2.IMREAD_UNCHANGED)
    labelled = (mask > 0) & (gt > 0)
    assert labelled.sum() > 0.5 * (gt > 0).sum()  # most object pixels are labelled
    assert (mask[labelled] == gt[labelled]).mean() > 0.8  # ... mostly with the right class
    objects = json.loads((run_dir / "objects.json").read_text())["objects"]
    names = {o["class_name"] for o in objects}
    assert {"tv", "dining table"} <= names
    for o in objects:
        assert o["n_surfels"] > 0 and np.all(np.array(o["aabb_max"]) >= np.array(o["aabb_min"]))


def test_saved_map_carries_the_labels(run_dir):
    m = load_map(run_dir / "map.surfels")
    cls = m.channel("semantic_class").reshape(-1)
    inst = m.channel("semantic_instance").reshape(-1)
    assert len(cls) == len(m) and (cls >= 0).any() and ((cls >= 0) == (inst > 0)).all()


def test_eval_run_reports_every_metric(run_dir, scene):
    m = evaluate_run(run_dir, str(scene), skip_first=2)
    assert m["ate_rmse_m"] < 1e-6  # ground-truth poses were used
    assert set(m["detection"]) >= {"raw", "fused"}
    for key in ("global", "active", "baseline_grabcut"):
        s = m["segmentation"][key]
        assert {"pixel_accuracy", "mean_accuracy", "iou", "mean_iou", "precision", "mean_precision"} <= set(s)
    assert m["detection"]["fused"]["precision"] > m["detection"]["raw"]["precision"]
    assert m["segmentation"]["global"]["mean_iou"] > m["segmentation"]["baseline_grabcut"]["mean_iou"]


def test_simulated_detector_needs_a_synth_folder(tmp_path):
    from analytic import plane_frames
    from layouts import write_tum

    frames, intr = plane_frames(4)
    write_tum(frames, intr, tmp_path / "seq")
    cfg = load_run_config(overrides=["detection.detector=simulated", "output.progress=false"])
    with pytest.raises(DatasetError, match="simulated detector needs a folder written by `objectfusion synth`"):
        run(str(tmp_path / "seq"), tmp_path / "out", cfg)


def test_geometry_only_run(tmp_path):
    from analytic import plane_frames
    from layouts import write_tum

    frames, intr = plane_frames(6)
    write_tum(frames, intr, tmp_path / "seq")
    cfg = load_run_config(overrides=["detection.detector=none", "slam.pose_source=ground_truth", "output.progress=false"])
    result = run(str(tmp_path / "seq"), tmp_path / "out", cfg)
    assert result.summary["frames"] == 6 and not (tmp_path / "out" / "detections.jsonl").exists()
    assert len(load_map(tmp_path / "out" / "map.surfels")) > 0
