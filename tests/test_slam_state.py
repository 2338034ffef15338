"""SurfelSLAM checkpoints (#14): a SLAM restored from a checkpoint mid-sequence carries on exactly
as the uninterrupted one, including the tracking-trust state (failure streak, lost state, events),
the keyframe database with its ferns, and the motion mask's history.

The sequence is test_relocalisation's teleport: 20 tracked frames, a teleport at frame 20 that
fails 3 frames in a row (lost from frame 22 on) and a relocalisation at frame 23. Stopping after
frame 21 (two failures in a row, not yet lost) or after frame 22 (lost) is where a checkpoint
without the monitor's state would go wrong: the resumed run would need three fresh failures to
be lost, or would try to track instead of relocalising, and its events would lack the past.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from objectfusion.run.checkpoint import read_checkpoint, write_checkpoint
from surfels.config import SLAMConfig
from surfels.slam import SurfelSLAM
from test_relocalisation import K, frame_at, teleport_sequence


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def frames():
    return [frame_at(T, i) for i, T in enumerate(teleport_sequence())]


@pytest.fixture(scope="module")
def uninterrupted(frames):
    torch.set_num_threads(1)
    slam = SurfelSLAM(SLAMConfig(initial_pose="ground_truth"), K)
    for f in frames:
        slam.step(f)
    return slam


def _restored(slam: SurfelSLAM, tmp_path) -> SurfelSLAM:
    """A fresh SLAM loaded from a checkpoint of ``slam`` written and read through the run's codec."""
    path = write_checkpoint(tmp_path, slam.frame_count, {}, {"slam": slam.state_dict()}, slam.map)
    ckpt = read_checkpoint(path)
    fresh = SurfelSLAM(SLAMConfig(initial_pose="ground_truth"), K)
    fresh.load_state_dict(ckpt.state["slam"], ckpt.surfel_map)
    return fresh


@pytest.mark.parametrize("stop_after", [21, 22])
def test_resumed_slam_has_the_uninterrupted_events_keyframes_and_poses(frames, uninterrupted, stop_after, tmp_path):
    ref = uninterrupted
    ev = ref.events
    assert ev.lost_intervals == [[20, 22]] and [r["frame"] for r in ev.relocalisations][0] == 23  # the scene does its job
    first = SurfelSLAM(SLAMConfig(initial_pose="ground_truth"), K)
    for f in frames[: stop_after + 1]:
        first.step(f)
    assert first.lost == (stop_after == 22)
    slam = _restored(first, tmp_path)
    assert slam.lost == first.lost and slam.events.to_dict() == first.events.to_dict()
    for f in frames[stop_after + 1:]:
        slam.step(f)
    assert slam.events.to_dict() == ev.to_dict()
    np.testing.assert_array_equal(slam.tracking_ok, ref.tracking_ok)
    _, est = slam.trajectory()
    _, want = ref.trajectory()
    assert np.abs(est - want).max() < 1e-9
    assert len(slam.map) == len(ref.map)
    a, b = slam.keyframes.state_dict(), ref.keyframes.state_dict()
    assert len(ref.keyframes) >= 2
    for key in ("frames", "poses", "codes", "offsets", "uv", "points_c", "descriptors"):
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    np.testing.assert_array_equal(a["ferns"]["codes"], b["ferns"]["codes"])
    np.testing.assert_array_equal(slam._masker.mask, ref._masker.mask)


def test_motion_mask_history_survives_a_checkpoint(frames, tmp_path):
    slam = SurfelSLAM(SLAMConfig(initial_pose="ground_truth"), K)
    for f in frames[:8]:
        slam.step(f)
    fresh = _restored(slam, tmp_path)
    saved, loaded = slam._masker.state_dict(), fresh._masker.state_dict()
    assert len(saved["history_depth"]) == slam.config.motion_mask.history_frames
    for key in saved:
        np.testing.assert_array_equal(saved[key], loaded[key], err_msg=key)


def test_state_of_another_configuration_is_refused(frames):
    slam = SurfelSLAM(SLAMConfig(initial_pose="ground_truth"), K)
    for f in frames[:3]:
        slam.step(f)
    state = slam.state_dict()
    cfg = SLAMConfig(initial_pose="ground_truth")
    cfg.keyframes.enabled = False
    other = SurfelSLAM(cfg, K)
    with pytest.raises(ValueError, match="keyframes saved with it"):
        other.load_state_dict(state, slam.map)


@pytest.mark.parametrize("whole_map", [True, False])
def test_known_poses_fuse_a_revisit_into_the_old_surface(whole_map):
    """Ground-truth poses: the camera looks at one view, turns away for longer than the active
    window, and comes back. Fusing into the whole map (known poses do not drift) adds nothing on
    the return; the active area alone lays a second copy of the view's surface."""
    from test_slam import INTR, look_at, room_frame

    cfg = SLAMConfig(pose_source="ground_truth")
    cfg.map.active_window = 5
    cfg.map.known_poses_fuse_whole_map = whole_map
    slam = SurfelSLAM(cfg, INTR)
    a = look_at([0.0, 0.0, -1.0], [0.0, 0.3, 2.5])
    b = look_at([0.0, 0.0, -1.0], [0.0, 0.3, -2.5])  # the opposite wall
    for i in range(8):
        slam.step(room_frame(a, i))
    before = len(slam.map)
    for i in range(8, 16):
        slam.step(room_frame(b, i))
    away = len(slam.map)
    for i in range(16, 24):
        slam.step(room_frame(a, i))
    added = len(slam.map) - away
    if whole_map:
        assert added < 0.02 * before, (before, away, added)
    else:
        assert added > 0.5 * before, (before, away, added)
