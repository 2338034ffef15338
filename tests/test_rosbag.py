"""ROS bag layout: bags written from the TUM sample's first frames read back as the folder reader
reads the folder (same pixels, intrinsics, stamps and poses), plus topic selection and errors."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

pytest.importorskip("rosbags")

from surfels.camera import Intrinsics
from surfels.trajectory import pose_from_tum, read_tum_trajectory

from objectfusion.cli import main
from objectfusion.datasets import DatasetConfig, DatasetError, detect_layout, open_dataset
from objectfusion.datasets.ros_images import decode_depth

from rosbag_layouts import BagFrame, write_bag

N = 8


def _tum_frames(folder, n=N):
    rows = [line.split() for line in (folder / "associations.txt").read_text().splitlines()
            if line.strip() and not line.startswith("#")][:n]
    frames = []
    for t_c, c, t_d, d in rows:
        color = cv2.cvtColor(cv2.imread(str(folder / c), cv2.IMREAD_UNCHANGED), cv2.COLOR_BGR2RGB)
        frames.append(BagFrame(color, cv2.imread(str(folder / d), cv2.IMREAD_UNCHANGED), float(t_c), float(t_d)))
    return frames


def _tum_intrinsics(folder):
    cam = json.loads((folder / "camera.json").read_text())
    return Intrinsics(cam["width"], cam["height"], cam["fx"], cam["fy"], cam["cx"], cam["cy"])


def _gt_near(folder, frames):
    t, T = read_tum_trajectory(folder / "groundtruth.txt")
    lo, hi = frames[0].t_color - 0.2, frames[-1].t_color + 0.2
    keep = (t > lo) & (t < hi)
    return t[keep], T[keep]


def _assert_same_frames(bag_ds, folder_ds, pose_atol=1e-9):
    assert len(bag_ds) == len(folder_ds) == N
    np.testing.assert_allclose(bag_ds.timestamps, folder_ds.timestamps, rtol=0, atol=1e-6)
    assert bag_ds.intrinsics == folder_ds.intrinsics
    for i in range(N):
        b, f = bag_ds[i], folder_ds[i]
        assert b.color.dtype == np.uint8 and b.depth.dtype == np.float32
        np.testing.assert_array_equal(b.color, f.color)
        np.testing.assert_array_equal(b.depth, f.depth)  # bit-identical metres, holes = 0
        assert f.gt_pose is not None
        np.testing.assert_allclose(b.gt_pose, f.gt_pose, rtol=0, atol=pose_atol)


@pytest.fixture(scope="module")
def tum_bag_inputs(tum_sample):
    frames = _tum_frames(tum_sample)
    return frames, _tum_intrinsics(tum_sample), _gt_near(tum_sample, frames)


@pytest.fixture(scope="module")
def folder_ds(tum_sample):
    # The recorded images, as the bags hold them (the folder reader would undistort them with
    # camera.json's distortion; the bag reader gets no distortion from these CameraInfo messages).
    return open_dataset(tum_sample, DatasetConfig(max_frames=N, undistort=False))


def test_ros1_bag_with_float_depth_and_tf_reads_as_the_folder(tmp_path, tum_sample, tum_bag_inputs, folder_ds):
    frames, intr, gt = tum_bag_inputs
    # The TUM bags' own layout: 32FC1 metres on /camera/depth/image, mocap on /tf as
    # /world -> /kinect (moving) -> camera optical frame (fixed mount, republished on /tf).
    mount = pose_from_tum(np.array([0.01, -0.02, 0.03, 0.5, -0.5, 0.5, -0.5]))
    bag = write_bag(tmp_path / "fr1.bag", frames, intr, depth="32FC1", poses=gt, pose="tf", static=mount)
    assert detect_layout(bag) == "rosbag"
    ds = open_dataset(bag)
    assert ds.layout == "rosbag" and ds.depth_scale == 1000.0
    assert ds.describe()["topics"] == {"rgb": "/camera/rgb/image_color", "depth": "/camera/depth/image",
                                       "camera_info": "/camera/rgb/camera_info", "pose": "/tf"}
    # Interpolating world->kinect and then applying the mount differs from interpolating the
    # composed pose only at second order in the 10 ms rotation steps: < 1 micrometre.
    _assert_same_frames(ds, folder_ds, pose_atol=1e-6)


def test_ros1_bag_compressed_images_with_intrinsics_file(tmp_path, tum_sample, tum_bag_inputs, folder_ds):
    frames, intr, gt = tum_bag_inputs
    bag = write_bag(tmp_path / "c.bag", frames, intr, compressed=True, color="rgb8", poses=gt, pose="pose")
    # 16-bit depth in TUM's units (5000 per metre): the intrinsics file's depth_scale applies.
    ds = open_dataset(bag, DatasetConfig(intrinsics=str(tum_sample / "camera.json")))
    assert ds.depth_scale == 5000.0
    assert ds.describe()["topics"]["rgb"] == "/camera/rgb/image_color/compressed"
    _assert_same_frames(ds, folder_ds)


@pytest.mark.parametrize("storage,pose", [("sqlite3", "pose"), ("mcap", "odometry")])
def test_ros2_bags_read_as_the_folder(tmp_path, tum_sample, tum_bag_inputs, folder_ds, storage, pose):
    frames, intr, gt = tum_bag_inputs
    bag = write_bag(tmp_path / f"ros2_{storage}", frames, intr, depth="16UC1", color="bgr8", poses=gt, pose=pose,
                    storage=storage)
    config = DatasetConfig(intrinsics=str(tum_sample / "camera.json"), pose_topic="/groundtruth")
    _assert_same_frames(open_dataset(bag, config), folder_ds)
    # The storage file alone opens too, and the named ground-truth topic is found without --set.
    single = next(p for p in bag.iterdir() if p.suffix in (".db3", ".mcap"))
    ds = open_dataset(single, DatasetConfig(intrinsics=str(tum_sample / "camera.json")))
    assert ds.describe()["topics"]["pose"] == "/groundtruth"
    assert ds.has_ground_truth


def test_bag_depth_first_stamping_and_selection(tmp_path, tum_sample, tum_bag_inputs):
    frames, intr, gt = tum_bag_inputs
    bag = write_bag(tmp_path / "s.bag", frames, intr, poses=gt)
    by_color = open_dataset(bag, DatasetConfig(timestamp="color", start=2, stride=2))
    np.testing.assert_allclose(by_color.timestamps, [f.t_color for f in frames[2::2]], atol=1e-6)
    folder = open_dataset(tum_sample, DatasetConfig(timestamp="color", start=2, stride=2, max_frames=3, undistort=False))
    np.testing.assert_array_equal(by_color[1].depth, folder[1].depth)


def test_topic_overrides_and_errors(tmp_path, tum_bag_inputs):
    frames, intr, _ = tum_bag_inputs
    topics = {"rgb": "/cam_a/image", "depth": "/cam_a/depth_registered", "info": "/cam_a/info",
              "depth_info": "/cam_b/info"}
    bag = write_bag(tmp_path / "o.bag", frames[:3], intr, topics=topics)
    # "/cam_a/image" is not named like colour but it is the only non-depth image topic.
    ds = open_dataset(bag)
    assert ds.describe()["topics"] == {"rgb": "/cam_a/image", "depth": "/cam_a/depth_registered",
                                       "camera_info": "/cam_a/info", "pose": None}
    assert not ds.has_ground_truth
    with pytest.raises(DatasetError, match=r"o\.bag: dataset.rgb_topic '/nope' is not in the bag"):
        open_dataset(bag, DatasetConfig(rgb_topic="/nope"))
    with pytest.raises(DatasetError, match="dataset.rgb_topic '/cam_a/info' has type sensor_msgs/msg/CameraInfo"):
        open_dataset(bag, DatasetConfig(rgb_topic="/cam_a/info"))
    # The decoy camera info (doubled focal lengths) is taken only when named.
    ds = open_dataset(bag, DatasetConfig(camera_info_topic="/cam_b/info"))
    assert ds.intrinsics.fx == pytest.approx(2 * intr.fx)
    two = write_bag(tmp_path / "two.bag", frames[:2], intr, topics={"rgb": "/a/rgb/image", "depth": "/a/depth/image"})
    # Colour at 1 s, its depth 60 ms later: nothing pairs.
    write_bag(tmp_path / "far.bag", [BagFrame(frames[0].color, frames[0].depth_raw, 1.0, 1.06)], intr)
    with pytest.raises(DatasetError, match=r"far\.bag: no colour/depth pairs within 20 ms between /camera/rgb/image_color"):
        open_dataset(tmp_path / "far.bag")
    assert len(open_dataset(two)) == 2
    (tmp_path / "broken.bag").write_bytes(b"#ROSBAG V2.0\n garbage")
    with pytest.raises(DatasetError, match=r"broken\.bag: cannot open the ROS bag"):
        open_dataset(tmp_path / "broken.bag")


def test_depth_decoding_rules():
    class Msg:
        pass

    m = Msg()
    raw = np.array([[0, 1000], [2500, 65535]], dtype=">u2")
    m.height, m.width, m.step, m.encoding, m.is_bigendian, m.data = 2, 2, 4, "16UC1", 1, raw.view(np.uint8).ravel()
    np.testing.assert_array_equal(decode_depth(m, "sensor_msgs/msg/Image", 1000.0, "x"),
                                  np.array([[0, 1.0], [2.5, 65.535]], dtype=np.float32))
    f = np.array([[np.nan, 1.5], [-1.0, np.inf]], dtype="<f4")
    m.encoding, m.is_bigendian, m.step, m.data = "32FC1", 0, 8, f.view(np.uint8).ravel()
    np.testing.assert_array_equal(decode_depth(m, "sensor_msgs/msg/Image", 1000.0, "x"), [[0, 1.5], [0, 0]])
    m.encoding = "8UC1"
    with pytest.raises(DatasetError, match="depth encoding '8UC1' is not supported"):
        decode_depth(m, "sensor_msgs/msg/Image", 1000.0, "bag: /d at 1.0 s")


def test_info_command_on_a_bag(tmp_path, tum_bag_inputs, capsys):
    frames, intr, gt = tum_bag_inputs
    bag = write_bag(tmp_path / "i.bag", frames[:4], intr, poses=gt, pose="tf")
    assert main(["info", str(bag), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["layout"] == "rosbag" and info["frames"] == 4 and info["ground_truth_poses"] == 4
    assert info["topics"]["depth"] == "/camera/depth/image"
    assert main(["info", str(tmp_path / "missing.bag")]) == 2


def test_realsense_recording_units_and_depth_registered_to_colour(tmp_path):
    from rosbag_layouts import write_realsense_bag

    intr = Intrinsics(64, 48, 50.0, 50.0, 32.0, 24.0)
    # Depth camera: a wall at 2 m with a 10x10 px square at 1 m (rows and columns 20..29), in
    # 0.5 mm units. The colour camera sits 8 cm to the depth camera's left (x_color = x_depth + 0.08),
    # so a point at depth z moves fx * 0.08 / z pixels right: the square 4 px, the wall 2 px.
    raw = np.full((48, 64), 4000, np.uint16)
    raw[20:30, 20:30] = 2000
    T_color_ref = np.eye(4)
    T_color_ref[0, 3] = 0.08
    color = np.random.default_rng(0).integers(0, 255, (48, 64, 3), dtype=np.uint8)
    bag = write_realsense_bag(tmp_path / "rs.bag", [color, color], [raw, raw], [10.0, 10.033], intr, intr, T_color_ref,
                              depth_units=0.0005)
    ds = open_dataset(bag)
    assert ds.describe()["topics"] == {"rgb": "/device_0/sensor_1/Color_0/image/data",
                                       "depth": "/device_0/sensor_0/Depth_0/image/data",
                                       "camera_info": "/device_0/sensor_1/Color_0/info/camera_info", "pose": None}
    assert ds.depth_scale == 2000.0 and len(ds) == 2
    np.testing.assert_allclose(ds.timestamps, [10.002, 10.035], atol=1e-6)  # stamped by depth
    f = ds[1]
    np.testing.assert_array_equal(f.color, color)
    d = f.depth
    assert (d[20:30, 24:34] == 1.0).all()  # the square, shifted 4 px
    assert (d[20:30, 22:24] == 0).all()  # the wall behind the square's old place is hidden from depth
    assert (d[:, :2] == 0).all()  # no depth pixel lands left of column 2
    assert (d[:20, 2:] == 2.0).all() and (d[20:30, 34:] == 2.0).all()


def test_recording_made_by_librealsense_reads_with_depth_registered(tmp_path):
    pytest.importorskip("pyrealsense2")
    from rosbag_layouts import record_with_librealsense

    # The same scene as above, recorded by librealsense itself (ROS2 .db3, compressed images,
    # text options and extrinsics).
    intr = Intrinsics(64, 48, 50.0, 50.0, 32.0, 24.0)
    raw = np.full((48, 64), 4000, np.uint16)
    raw[20:30, 20:30] = 2000
    color = np.random.default_rng(1).integers(0, 255, (48, 64, 3), dtype=np.uint8)
    path = record_with_librealsense(tmp_path / "rs.db3", color, raw, intr, (0.08, 0.0, 0.0), 0.0005)
    ds = open_dataset(path)
    assert ds.layout == "rosbag" and ds.depth_scale == 2000.0 and ds.intrinsics == intr
    assert ds.describe()["topics"]["depth"] == "/device_0/sensor_0/Depth_0/image/data/compressedDepth"
    assert len(ds) == 3
    f = ds[2]
    np.testing.assert_array_equal(f.color, color)
    d = f.depth
    assert (d[20:30, 24:34] == 1.0).all() and (d[20:30, 22:24] == 0).all() and (d[:, :2] == 0).all()
    assert (d[:20, 2:] == 2.0).all() and (d[20:30, 34:] == 2.0).all()


def test_realsense_spec_plays_a_recording_through_the_live_pipeline(tmp_path):
    """The live path (pyrealsense2 pipeline + librealsense's align) on a file recorded by
    librealsense, since no camera is attached here."""
    pytest.importorskip("pyrealsense2")
    from objectfusion.config import load_run_config
    from objectfusion.run import run
    from rosbag_layouts import record_with_librealsense

    intr = Intrinsics(64, 48, 50.0, 50.0, 32.0, 24.0)
    raw = np.full((48, 64), 4000, np.uint16)
    raw[20:30, 20:30] = 2000
    color = np.random.default_rng(2).integers(0, 255, (48, 64, 3), dtype=np.uint8)
    path = record_with_librealsense(tmp_path / "live.db3", color, raw, intr, (0.08, 0.0, 0.0), 0.0005, frames=4)
    ds = open_dataset(f"realsense:{path}")
    assert ds.layout == "realsense" and len(ds) == 4 and ds.depth_scale == 2000.0 and ds.intrinsics == intr
    frames = list(ds)
    # librealsense's playback syncer drops framesets depending on its threads' timing (3 or 4 of
    # the 4 on a quiet machine, 2 seen on a loaded one): what is checked is that the stream gives
    # frames, never more than recorded, each registered as below, and ends without error.
    assert 1 <= len(frames) <= 4
    for f in frames:
        np.testing.assert_array_equal(f.color, color)
        # librealsense's align moved the square 4 px right, as the bag reader's registration does.
        assert f.depth[25, 26] == 1.0 and f.depth[25, 36] == 2.0 and f.depth[5, 40] == 2.0
    assert np.all(np.diff([f.timestamp for f in frames]) > 0)
    with pytest.raises(DatasetError, match="a live camera has no end"):
        open_dataset("realsense:")
    # objectfusion run on it, end to end.
    config = load_run_config([], ["detection.detector=none", "output.progress=false", "dataset.max_frames=3"])
    summary = run(f"realsense:{path}", tmp_path / "out", config).summary
    # (the syncer may drop a frameset here too: the run ends normally when the stream does)
    assert 1 <= summary["frames"] <= 3 and summary["layout"] == "realsense" and summary["status"] == "complete"


def test_colour_decoding_of_packed_yuv_and_padded_rows():
    from objectfusion.datasets.ros_images import decode_color

    class Msg:
        pass

    m = Msg()
    # UYVY (ROS "yuv422"): U=V=128 is grey; OpenCV's BT.601 video range gives 1.164 * (Y - 16),
    # 214 for Y = 200. Rows padded to 20 bytes.
    row = np.array([128, 200, 128, 200] * 4 + [0] * 4, np.uint8)
    m.height, m.width, m.step, m.encoding, m.data = 3, 8, 20, "yuv422", np.tile(row, 3)
    rgb = decode_color(m, "sensor_msgs/msg/Image", "x")
    assert rgb.shape == (3, 8, 3) and np.abs(rgb.astype(int) - round(1.164 * (200 - 16))).max() <= 1
    m.encoding, m.step, m.width = "bgr8", 7, 2
    m.data = np.tile(np.array([1, 2, 3, 4, 5, 6, 9], np.uint8), 3)
    np.testing.assert_array_equal(decode_color(m, "sensor_msgs/msg/Image", "x")[0], [[3, 2, 1], [6, 5, 4]])
    m.encoding = "bayer_rggb8"
    with pytest.raises(DatasetError, match="colour encoding 'bayer_rggb8' is not supported"):
        decode_color(m, "sensor_msgs/msg/Image", "bag: /c at 1.0 s")
