"""Keyframe selection (static camera skipped, large motion selected) and the asynchronous semantic
stage (same objects as the synchronous one on a short synthetic sequence)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from detection.config import DetectionConfig
from surfels.camera import Intrinsics

from objectfusion.config import load_run_config
from objectfusion.semantic_stage.frame_selection import FrameSelector, pose_change, view_overlap
from objectfusion.run import run
from objectfusion.synthetic import SyntheticSequence, write_sequence

K = Intrinsics(64, 48, 50.0, 50.0, 31.5, 23.5)
DEPTH = np.full((48, 64), 2.0, np.float32)


def _pose(tx=0.0, yaw_deg=0.0):
    a = np.radians(yaw_deg)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    T[0, 3] = tx
    return T


def _selected(selector, poses):
    out = []
    for i, T in enumerate(poses):
        if selector.is_due(i, T, DEPTH):
            selector.accept(i, T)
            out.append(i)
    return out


def test_pose_change_and_overlap_known_answers():
    dt, dr = pose_change(_pose(), _pose(0.3, 10.0))
    assert dt == pytest.approx(0.3) and dr == pytest.approx(10.0)
    assert view_overlap(DEPTH, _pose(), _pose(), K) == 1.0
    # Points at 2 m, half-width of the view there is 2 * 31.5 / 50 = 1.26 m: a 1.26 m sideways
    # shift leaves about half the points inside the reference view.
    assert view_overlap(DEPTH, _pose(1.26), _pose(), K) == pytest.approx(0.5, abs=0.08)
    assert view_overlap(DEPTH, _pose(yaw_deg=180.0), _pose(), K) == 0.0


def test_static_camera_is_skipped_and_a_large_motion_selected():
    cfg = DetectionConfig(selection="keyframe", every_n=4, keyframe_max_gap=0)
    poses = [_pose()] * 20 + [_pose(0.5)] * 6
    assert _selected(FrameSelector(cfg, K), poses) == [0, 20]


def test_static_camera_still_processed_every_max_gap_and_motion_capped_by_every_n():
    cfg = DetectionConfig(selection="keyframe", every_n=4, keyframe_max_gap=10)
    assert _selected(FrameSelector(cfg, K), [_pose()] * 25) == [0, 10, 20]
    moving = [_pose(0.1 * i) for i in range(13)]  # 0.1 m a frame: every frame is a keyframe
    assert _selected(FrameSelector(cfg, K), moving) == [0, 4, 8, 12]


def test_rotation_alone_makes_a_keyframe():
    cfg = DetectionConfig(selection="keyframe", every_n=1, keyframe_max_gap=0, keyframe_rotation_deg=4.5,
                          keyframe_overlap=0.0)
    poses = [_pose(yaw_deg=1.0 * i) for i in range(12)]
    assert _selected(FrameSelector(cfg, K), poses) == [0, 5, 10]


def test_every_n_selection_is_the_frame_index_rule():
    cfg = DetectionConfig(selection="every_n", every_n=3)
    assert _selected(FrameSelector(cfg, K), [_pose()] * 10) == [0, 3, 6, 9]
    with pytest.raises(ValueError, match="selection"):
        FrameSelector(DetectionConfig(selection="sometimes"), K)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    out = tmp_path_factory.mktemp("scene") / "multi"
    write_sequence(SyntheticSequence(preset="multi", frames=32, seed=1, noise=False, width=320, height=240), out)
    return out


def _objects(scene, out, asynchronous):
    cfg = load_run_config(overrides=["detection.detector=simulated", "slam.pose_source=ground_truth",
                                     f"detection.asynchronous={str(asynchronous).lower()}", "output.progress=false"])
    result = run(str(scene), out, cfg)
    objects = json.loads((out / "objects.json").read_text())["objects"]
    return {o["class_name"] for o in objects if o["n_surfels"] >= 50}, result.summary


def test_asynchronous_semantic_stage_finds_the_same_objects(scene, tmp_path):
    sync, s_sync = _objects(scene, tmp_path / "sync", False)
    asyn, s_async = _objects(scene, tmp_path / "async", True)
    assert {"tv", "dining table"} <= sync
    assert asyn == sync
    assert s_async["processed_frames"] >= 2 and s_sync["processed_frames"] >= 2


def test_semantic_worker_runs_one_job_at_a_time_and_surfaces_errors():
    import threading

    from detection.scheduling import DetectionScheduler
    from objectfusion.semantic_stage.worker import SemanticJob, SemanticWorker
    from objectfusion.targets.config import TargetMapConfig
    from objectfusion.targets.target_map import GlobalTargetMap

    release = threading.Event()

    class Gated:
        name = "gated"

        def detect(self, rgb):
            release.wait(5)
            if rgb[0, 0, 0] == 99:
                raise RuntimeError("model exploded")
            return []

    def job(i, value=0):
        return SemanticJob(i, 0.1 * i, i, np.full((48, 64, 3), value, np.uint8), DEPTH, np.eye(4))

    worker = SemanticWorker(DetectionScheduler(Gated(), every_n=1), GlobalTargetMap(TargetMapConfig()), K, True)
    assert worker.submit(job(0)) and worker.busy
    assert not worker.submit(job(1)) and worker.dropped_busy == 1  # busy: dropped, not queued
    assert worker.poll() == []
    release.set()
    (res,) = worker.drain()
    assert res.job.index == 0 and res.raw == [] and res.fused == []
    assert worker.submit(job(2, 99))
    with pytest.raises(RuntimeError, match="semantic stage failed"):
        worker.drain()
    worker.close()
