"""Every dataset reader on data with known content, plus each bad-input case."""

from __future__ import annotations

import json
import logging

import cv2
import numpy as np
import pytest

from objectfusion.datasets import DatasetConfig, DatasetError, detect_layout, open_dataset
from objectfusion.datasets.consistency import depth_warp_residual
from objectfusion.datasets.tum import associate_by_time

from analytic import plane_frames
from layouts import camera_json, write_plain, write_sevenscenes, write_tum

FRAMES, INTR = plane_frames(8)


def _assert_same(ds, frames, depth_tol):
    assert len(ds) == len(frames)
    for i in (0, len(frames) - 1):
        f = ds[i]
        assert f.color.dtype == np.uint8 and f.color.shape == frames[i].color.shape
        np.testing.assert_array_equal(f.color, frames[i].color)
        assert f.depth.dtype == np.float32
        np.testing.assert_allclose(f.depth, frames[i].depth, atol=depth_tol)
        assert f.depth[0, 0] == 0  # the hole survives as "no measurement"
        np.testing.assert_allclose(f.gt_pose, frames[i].gt_pose, atol=1e-6)
        assert f.index == i


def test_tum_rgb_first_associations(tmp_path):
    write_tum(FRAMES, INTR, tmp_path / "seq")
    ds = open_dataset(tmp_path / "seq")
    assert ds.layout == "tum"
    _assert_same(ds, FRAMES, 1 / 5000)
    assert ds.intrinsics == INTR


def test_tum_without_associations_pairs_by_nearest_time(tmp_path):
    write_tum(FRAMES, INTR, tmp_path / "seq", associations=None, depth_time_offset=0.012)
    ds = open_dataset(tmp_path / "seq", DatasetConfig(timestamp="color"))
    _assert_same(ds, FRAMES, 1 / 5000)


@pytest.mark.parametrize("associations", ["rgb_first", "depth_first", None])
def test_tum_frames_are_stamped_by_depth_by_default(tmp_path, associations):
    # Depth 12 ms after colour: the frame's timestamp is the depth image's, and its ground-truth
    # pose is the trajectory interpolated there (frames i and i+1 are 1/30 s apart).
    write_tum(FRAMES, INTR, tmp_path / "seq", associations=associations, depth_time_offset=0.012)
    ds = open_dataset(tmp_path / "seq")
    np.testing.assert_allclose(ds.timestamps, [f.timestamp + 0.012 for f in FRAMES], atol=1e-6)
    by_color = open_dataset(tmp_path / "seq", DatasetConfig(timestamp="color"))
    np.testing.assert_allclose(by_color.timestamps, [f.timestamp for f in FRAMES], atol=1e-6)
    t0, t1 = FRAMES[2].timestamp, FRAMES[3].timestamp
    w = 0.012 / (t1 - t0)
    expected_t = (1 - w) * FRAMES[2].gt_pose[:3, 3] + w * FRAMES[3].gt_pose[:3, 3]
    np.testing.assert_allclose(ds[2].gt_pose[:3, 3], expected_t, atol=1e-6)
    with pytest.raises(ValueError, match="dataset.timestamp"):
        DatasetConfig(timestamp="rgb")


def test_tum_pairs_beyond_20ms_are_not_associated(tmp_path):
    # Depth 25 ms late: each depth image is 8 ms before the NEXT colour image, so colour i+1 pairs
    # with depth i and the first colour image has no partner.
    write_tum(FRAMES, INTR, tmp_path / "seq", associations=None, depth_time_offset=0.025)
    ds = open_dataset(tmp_path / "seq", DatasetConfig(timestamp="color"))
    assert len(ds) == len(FRAMES) - 1
    assert ds.timestamps[0] == pytest.approx(FRAMES[1].timestamp, abs=1e-6)
    far = [f for f in FRAMES]
    write_tum(far[:1], INTR, tmp_path / "one", associations=None, depth_time_offset=0.025)
    with pytest.raises(DatasetError, match="no colour/depth pairs within 20 ms"):
        open_dataset(tmp_path / "one")


def test_associate_is_one_to_one_and_closest_first():
    pairs = associate_by_time(np.array([0.0, 0.01, 1.0]), np.array([0.004, 0.5]))
    assert pairs == [(0, 0)]


def test_icl_depth_first_associations_and_negative_fy(tmp_path):
    from surfels.camera import Intrinsics

    icl = Intrinsics(INTR.width, INTR.height, INTR.fx, -INTR.fy, INTR.cx, INTR.cy)
    frames, _ = plane_frames(6, icl)
    write_tum(frames, icl, tmp_path / "living_room_traj2_frei_png", associations="depth_first")
    ds = open_dataset(tmp_path / "living_room_traj2_frei_png")
    assert ds.layout == "icl"
    assert ds.intrinsics.fy < 0
    _assert_same(ds, frames, 1 / 5000)
    res, n = depth_warp_residual(ds[0], ds[5], ds.intrinsics)
    assert n > 1000 and res < 1e-3


def test_icl_preset_intrinsics_when_no_camera_json(tmp_path):
    write_tum(FRAMES, INTR, tmp_path / "icl_kt2", associations="depth_first", with_camera_json=False)
    with pytest.raises(DatasetError, match="is 160x120 but the intrinsics"):
        open_dataset(tmp_path / "icl_kt2")[0]  # the preset is 640x480: a clear size error, not garbage
    assert open_dataset(tmp_path / "icl_kt2").intrinsics.fy == -480.0


def test_sevenscenes(tmp_path):
    write_sevenscenes(FRAMES, tmp_path / "seq-01")
    camera_json(tmp_path / "seq-01" / "camera.json", INTR, 1000.0)
    ds = open_dataset(tmp_path / "seq-01")
    assert ds.layout == "7scenes"
    _assert_same(ds, FRAMES, 1 / 1000)


@pytest.mark.parametrize("pose_format", ["tum", "matrix"])
def test_plain_layout(tmp_path, pose_format):
    write_plain(FRAMES, INTR, tmp_path / "mine", pose_format)
    ds = open_dataset(tmp_path / "mine")
    assert ds.layout == "plain"
    _assert_same(ds, FRAMES, 1 / 1000)


def test_selection_options_and_depth_range(tmp_path):
    write_tum(FRAMES, INTR, tmp_path / "seq")
    ds = open_dataset(tmp_path / "seq", DatasetConfig(start=1, stride=2, max_frames=3, depth_max=2.0))
    assert len(ds) == 3
    np.testing.assert_allclose(ds.timestamps, [FRAMES[k].timestamp for k in (1, 3, 5)], atol=1e-6)
    f = ds[1]
    assert f.extras["source_index"] == 3
    assert np.all(f.depth <= 2.0) and np.any(FRAMES[3].depth > 2.0) and np.any(f.depth == 0)


def test_intrinsics_override_file(tmp_path):
    write_tum(FRAMES, INTR, tmp_path / "seq")
    other = tmp_path / "k.json"
    other.write_text(json.dumps({**INTR.to_dict(), "fx": 99.0, "depth_scale": 5000}))
    assert open_dataset(tmp_path / "seq", DatasetConfig(intrinsics=str(other))).intrinsics.fx == 99.0


def test_warp_residual_on_exact_data_is_tiny(tmp_path):
    write_tum(FRAMES, INTR, tmp_path / "seq")
    ds = open_dataset(tmp_path / "seq")
    res, n = depth_warp_residual(ds[0], ds[5], ds.intrinsics)
    assert n > 1000 and res < 1e-3
    # A transposed rotation is caught.
    bad = ds[5]
    bad.gt_pose = bad.gt_pose.copy()
    bad.gt_pose[:3, :3] = bad.gt_pose[:3, :3].T
    assert depth_warp_residual(ds[0], bad, ds.intrinsics)[0] > 5e-3


def test_tum_sample_reads_and_warps_consistently(tum_sample):
    ds = open_dataset(tum_sample)
    assert len(ds) == 250 and ds.layout == "tum" and ds.intrinsics.fx == pytest.approx(517.3)
    residuals = []
    for i in (10, 100, 200):
        a, b = ds[i], ds[i + 5]
        assert a.gt_pose is not None and b.gt_pose is not None
        residuals.append(depth_warp_residual(a, b, ds.intrinsics)[0])
    assert np.median(residuals) < 0.015, residuals


# ---- bad input -----------------------------------------------------------------------------


@pytest.fixture
def tum_dir(tmp_path):
    return write_tum(FRAMES, INTR, tmp_path / "seq")


def test_missing_folder(tmp_path):
    with pytest.raises(DatasetError, match="dataset not found"):
        open_dataset(tmp_path / "nope")


def test_unknown_layout(tmp_path):
    with pytest.raises(DatasetError, match="unknown dataset layout"):
        detect_layout(tmp_path)


def test_missing_image_names_the_file(tum_dir):
    victim = sorted((tum_dir / "rgb").iterdir())[2]
    victim.unlink()
    ds = open_dataset(tum_dir)
    with pytest.raises(DatasetError, match=f"{victim.name}: colour image not found"):
        ds[2]


def test_unreadable_image(tum_dir):
    victim = sorted((tum_dir / "depth").iterdir())[1]
    victim.write_bytes(b"not a png")
    with pytest.raises(DatasetError, match=f"{victim.name}: cannot decode depth image"):
        open_dataset(tum_dir)[1]


def test_depth_not_16_bit(tum_dir):
    victim = sorted((tum_dir / "depth").iterdir())[0]
    cv2.imwrite(str(victim), np.zeros((INTR.height, INTR.width), np.uint8))
    with pytest.raises(DatasetError, match="expected a single-channel 16-bit depth PNG, got uint8"):
        open_dataset(tum_dir)[0]


def test_size_mismatch(tum_dir):
    victim = sorted((tum_dir / "depth").iterdir())[0]
    cv2.imwrite(str(victim), np.zeros((10, 12), np.uint16))
    with pytest.raises(DatasetError, match="depth is 12x10 but colour .* is 160x120"):
        open_dataset(tum_dir)[0]


def test_empty_list_file(tmp_path):
    write_tum(FRAMES, INTR, tmp_path / "seq", associations=None)
    (tmp_path / "seq" / "rgb.txt").write_text("# nothing here\n")
    with pytest.raises(DatasetError, match=r"rgb.txt: no entries"):
        open_dataset(tmp_path / "seq")


def test_malformed_list_line_names_file_and_line(tmp_path):
    write_tum(FRAMES, INTR, tmp_path / "seq", associations=None)
    p = tmp_path / "seq" / "depth.txt"
    lines = p.read_text().splitlines()
    lines[3] = "abc depth/x.png"
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=r"depth.txt:4: timestamp 'abc' is not a number"):
        open_dataset(tmp_path / "seq")


def test_malformed_association_line(tum_dir):
    p = tum_dir / "associations.txt"
    p.write_text(p.read_text() + "1.0 rgb/x.png\n")
    with pytest.raises(DatasetError, match=r"associations.txt:9: expected 't path t path' \(4 fields\), got 2"):
        open_dataset(tum_dir)


def test_pose_line_with_wrong_field_count(tum_dir):
    p = tum_dir / "groundtruth.txt"
    lines = p.read_text().splitlines()
    lines[2] = "1.0 2.0 3.0"
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=r"groundtruth.txt:3: expected 8 fields"):
        open_dataset(tum_dir)


def test_unknown_intrinsics(tmp_path):
    write_tum(FRAMES, INTR, tmp_path / "myseq", with_camera_json=False)
    with pytest.raises(DatasetError, match="unknown intrinsics"):
        open_dataset(tmp_path / "myseq")


def test_intrinsics_file_missing_key(tmp_path):
    write_tum(FRAMES, INTR, tmp_path / "seq")
    (tmp_path / "seq" / "camera.json").write_text(json.dumps({"width": 160, "height": 120, "fx": 1}))
    with pytest.raises(DatasetError, match=r"camera.json: missing key\(s\) fy, cx, cy"):
        open_dataset(tmp_path / "seq")


def test_bad_frame_is_skipped_with_a_warning_when_configured(tum_dir, caplog):
    sorted((tum_dir / "rgb").iterdir())[3].unlink()
    ds = open_dataset(tum_dir, DatasetConfig(on_bad_frame="skip"))
    with caplog.at_level(logging.WARNING):
        got = [f.index for f in ds]
    assert got == [0, 1, 2, 4, 5, 6, 7]
    assert ds.skipped and ds.skipped[0][0] == 3
    assert "skipping frame 3" in caplog.text
    with pytest.raises(DatasetError):
        list(open_dataset(tum_dir))  # the default stops with the error


def test_synthetic_spec_generates_frames_with_ground_truth():
    ds = open_dataset("synthetic:single", DatasetConfig(max_frames=3, seed=2, noise=False))
    assert ds.layout == "synthetic" and len(ds) == 3 and ds.has_ground_truth
    f = ds[2]
    assert f.color.shape == (480, 640, 3) and f.gt_pose is not None
    assert f.extras["class_mask"].shape == (480, 640) and f.extras["boxes"]
    np.testing.assert_allclose(ds.ground_truth()[1][2], f.gt_pose)
    with pytest.raises(DatasetError, match="unknown synthetic scene 'kitchen'"):
        open_dataset("synthetic:kitchen")
