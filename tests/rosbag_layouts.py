"""Write ROS bags (ROS1 and ROS2) from RGB-D frames with rosbags' writers, so the bag reader is
tested against the folder readers on the same pixels, intrinsics and poses."""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from surfels.camera import Intrinsics
from surfels.trajectory import pose_to_tum


@dataclass
class BagFrame:
    """One frame to write: colour RGB uint8, stored 16-bit depth (raw units), both stamps (s)."""

    color: np.ndarray
    depth_raw: np.ndarray
    t_color: float
    t_depth: float


def _time(ts, t: float):
    ns = int(round(t * 1e6)) * 1000  # TUM stamps have microseconds
    return ts.types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)


def _header(ts, ros1: bool, t: float, frame: str):
    H = ts.types["std_msgs/msg/Header"]
    return H(seq=0, stamp=_time(ts, t), frame_id=frame) if ros1 else H(stamp=_time(ts, t), frame_id=frame)


def _ns(t: float) -> int:
    return int(round(t * 1e6)) * 1000


def _vec(ts, name, xyz):
    return ts.types[name](*[float(v) for v in xyz])


def write_bag(path: Path, frames: list[BagFrame], intr: Intrinsics, *, depth_scale: float = 5000.0,
              depth: str = "32FC1", color: str = "rgb8", compressed: bool = False,
              poses: tuple[np.ndarray, np.ndarray] | None = None, pose: str = "tf",
              static: np.ndarray | None = None, storage: str = "ros1",
              topics: dict | None = None, camera_frame: str = "openni_rgb_optical_frame") -> Path:
    """Write a bag.

    depth: "32FC1" (metres = raw / depth_scale as float32) or "16UC1" (the raw values);
    compressed: colour as PNG CompressedImage and depth as compressedDepth (16UC1 only);
    poses: (stamps, T_wc) ground truth, as /tf ("tf": world -> [kinect ->] camera frame, with
    ``static`` the fixed kinect -> camera transform), or a PoseStamped / Odometry topic;
    storage: "ros1" (.bag), "sqlite3" or "mcap" (ROS2 folders);
    topics: names of rgb, depth, info, pose (defaults: the TUM bags').
    """
    from rosbags.typesys import Stores, get_typestore

    ros1 = storage == "ros1"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    tf_type = "tf2_msgs/msg/TFMessage"
    if ros1:
        from rosbags.typesys import get_types_from_msg

        # The noetic store lacks tf's messages; TUM's 2011 bags carry the old tf/tfMessage.
        tf_type = "tf/msg/tfMessage"
        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", tf_type))
    names = {"rgb": "/camera/rgb/image_color", "depth": "/camera/depth/image", "info": "/camera/rgb/camera_info",
             "pose": "/groundtruth", "depth_info": "/camera/depth/camera_info"}
    names.update(topics or {})
    if compressed:
        names["rgb"] += "/compressed"
        names["depth"] += "/compressedDepth"
    Image, CImage = ts.types["sensor_msgs/msg/Image"], ts.types["sensor_msgs/msg/CompressedImage"]
    Info = ts.types["sensor_msgs/msg/CameraInfo"]
    ser = ts.serialize_ros1 if ros1 else ts.serialize_cdr

    if ros1:
        from rosbags.rosbag1 import Writer

        writer = Writer(path)
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3)
    messages: list[tuple[int, str, object, str]] = []  # (bag time, topic, message, type)

    def add(t, topic, msg):
        messages.append((_ns(t), topic, msg, msg.__msgtype__))

    for f in frames:
        h, w = f.color.shape[:2]
        if compressed:
            ok, png = cv2.imencode(".png", cv2.cvtColor(f.color, cv2.COLOR_RGB2BGR))
            add(f.t_color, names["rgb"], CImage(header=_header(ts, ros1, f.t_color, camera_frame), format="png",
                                                data=png.ravel()))
            ok, dpng = cv2.imencode(".png", f.depth_raw)
            hdr = np.frombuffer(struct.pack("<iff", 0, 0.0, 0.0), dtype=np.uint8)
            add(f.t_depth, names["depth"], CImage(header=_header(ts, ros1, f.t_depth, camera_frame),
                                                  format="16UC1; compressedDepth png", data=np.concatenate([hdr, dpng.ravel()])))
        else:
            img = f.color if color == "rgb8" else cv2.cvtColor(f.color, cv2.COLOR_RGB2BGR)
            add(f.t_color, names["rgb"], Image(header=_header(ts, ros1, f.t_color, camera_frame), height=h, width=w,
                                               encoding=color, is_bigendian=0, step=3 * w, data=img.ravel()))
            if depth == "32FC1":
                d = (f.depth_raw.astype(np.float32) / np.float32(depth_scale))
                d[f.depth_raw == 0] = np.nan  # ROS float depth marks holes with NaN
                data, step = d.view(np.uint8).ravel(), 4 * w
            else:
                data, step = f.depth_raw.astype("<u2").view(np.uint8).ravel(), 2 * w
            add(f.t_depth, names["depth"], Image(header=_header(ts, ros1, f.t_depth, camera_frame), height=h, width=w,
                                                 encoding=depth, is_bigendian=0, step=step, data=data))
    t0 = frames[0].t_color
    K = np.array([intr.fx, 0, intr.cx, 0, intr.fy, intr.cy, 0, 0, 1], dtype=np.float64)
    info_kwargs = dict(header=_header(ts, ros1, t0, camera_frame), height=intr.height, width=intr.width,
                       distortion_model="plumb_bob", binning_x=0, binning_y=0,
                       roi=ts.types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))
    P = np.zeros(12)
    keys = ("D", "K", "R", "P") if ros1 else ("d", "k", "r", "p")
    info_kwargs.update(dict(zip(keys, (np.zeros(5), K, np.eye(3).ravel(), P))))
    # A decoy with other intrinsics: the reader must pick the colour camera's.
    add(t0, names["info"], Info(**info_kwargs))
    decoy = dict(info_kwargs)
    decoy[keys[1]] = K * 2
    decoy[keys[1]][8] = 1
    add(t0, names["depth_info"], Info(**decoy))

    if poses is not None:
        Q, V = "geometry_msgs/msg/Quaternion", "geometry_msgs/msg/Vector3"
        for t, T in zip(*poses):
            if pose == "tf":
                TS, TF = ts.types["geometry_msgs/msg/TransformStamped"], ts.types[tf_type]
                edges = []
                if static is None:
                    edges.append(("/world", camera_frame, T))
                else:
                    edges.append(("/world", "/kinect", T @ np.linalg.inv(static)))
                    edges.append(("/kinect", camera_frame, static))
                trs = []
                for parent, child, E in edges:
                    v = pose_to_tum(E)
                    tr = ts.types["geometry_msgs/msg/Transform"](translation=_vec(ts, V, v[:3]), rotation=_vec(ts, Q, v[3:]))
                    trs.append(TS(header=_header(ts, ros1, t, parent), child_frame_id=child, transform=tr))
                add(t, "/tf", TF(transforms=trs))
            else:
                v = pose_to_tum(T)
                p = ts.types["geometry_msgs/msg/Pose"](position=_vec(ts, "geometry_msgs/msg/Point", v[:3]),
                                                        orientation=_vec(ts, Q, v[3:]))
                if pose == "odometry":
                    cov = lambda P: ts.types[P](pose=p, covariance=np.zeros(36)) if P.endswith("PoseWithCovariance") else None  # noqa: E731
                    tw = ts.types["geometry_msgs/msg/TwistWithCovariance"](
                        twist=ts.types["geometry_msgs/msg/Twist"](linear=_vec(ts, V, (0, 0, 0)), angular=_vec(ts, V, (0, 0, 0))),
                        covariance=np.zeros(36))
                    add(t, names["pose"], ts.types["nav_msgs/msg/Odometry"](
                        header=_header(ts, ros1, t, "world"), child_frame_id=camera_frame,
                        pose=cov("geometry_msgs/msg/PoseWithCovariance"), twist=tw))
                else:
                    add(t, names["pose"], ts.types["geometry_msgs/msg/PoseStamped"](header=_header(ts, ros1, t, "world"), pose=p))
    messages.sort(key=lambda m: m[0])
    with writer:
        conns = {}
        for _, topic, _, msgtype in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
        for t, topic, msg, msgtype in messages:
            writer.write(conns[topic], t, ser(msg, msgtype))
    return path


def write_realsense_bag(path: Path, colors: list[np.ndarray], depths_raw: list[np.ndarray], stamps: list[float],
                        color_intr: Intrinsics, depth_intr: Intrinsics, T_color_ref: np.ndarray,
                        depth_units: float = 0.001) -> Path:
    """A ROS1 bag in older librealsense's recording layout (as its ros_writer source describes it):
    depth (mono16, ``depth_units`` metres per unit) in its own camera on sensor 0 (the extrinsics reference), colour (rgb8) on sensor 1 with its
    extrinsics ``T_color_ref`` (reference -> colour) on ``.../Color_0/tf/0``, both camera infos and
    the Depth Units option; plus an infrared stream the reader must not take for colour."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    Image, Info = ts.types["sensor_msgs/msg/Image"], ts.types["sensor_msgs/msg/CameraInfo"]
    roi = ts.types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    dev = "/device_0"
    depth_s, color_s, ir_s = f"{dev}/sensor_0/Depth_0", f"{dev}/sensor_1/Color_0", f"{dev}/sensor_0/Infrared_1"

    def info(intr, t):
        K = np.array([intr.fx, 0, intr.cx, 0, intr.fy, intr.cy, 0, 0, 1], dtype=np.float64)
        return Info(header=_header(ts, True, t, ""), height=intr.height, width=intr.width, distortion_model="Brown Conrady",
                    D=np.zeros(5), K=K, R=np.zeros(9), P=np.zeros(12), binning_x=0, binning_y=0, roi=roi)

    def image(arr, enc, t, bpp):
        h, w = arr.shape[:2]
        return Image(header=_header(ts, True, t, "0"), height=h, width=w, encoding=enc, is_bigendian=0, step=w * bpp,
                     data=np.ascontiguousarray(arr).view(np.uint8).ravel())

    v = pose_to_tum(T_color_ref)
    Q, V = ts.types["geometry_msgs/msg/Quaternion"], ts.types["geometry_msgs/msg/Vector3"]
    tf = ts.types["geometry_msgs/msg/Transform"](translation=V(*[float(x) for x in v[:3]]), rotation=Q(*[float(x) for x in v[3:]]))
    msgs = [(0.0, f"{depth_s}/info/camera_info", info(depth_intr, 0.0)),
            (0.0, f"{color_s}/info/camera_info", info(color_intr, 0.0)),
            (0.0, f"{ir_s}/info/camera_info", info(depth_intr, 0.0)),
            (0.0, f"{color_s}/tf/0", tf),
            (0.0, f"{dev}/sensor_0/option/Depth Units/value", ts.types["std_msgs/msg/Float32"](data=depth_units))]
    for c, d, t in zip(colors, depths_raw, stamps):
        msgs.append((t, f"{color_s}/image/data", image(c, "rgb8", t, 3)))
        msgs.append((t + 0.002, f"{depth_s}/image/data", image(d.astype("<u2"), "mono16", t + 0.002, 2)))
        msgs.append((t + 0.002, f"{ir_s}/image/data", image((d // 256).astype(np.uint8), "mono8", t + 0.002, 1)))
    msgs.sort(key=lambda m: m[0])
    with Writer(path) as w:
        conns = {}
        for t, topic, msg in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msg.__msgtype__, typestore=ts)
            w.write(conns[topic], _ns(t + 1.0), ts.serialize_ros1(msg, msg.__msgtype__))
    return path


def record_with_librealsense(path: Path, color: np.ndarray, depth_raw: np.ndarray, intr: Intrinsics,
                             translation: tuple[float, float, float], depth_units: float, frames: int = 3) -> Path:
    """A genuine RealSense recording: pyrealsense2's software device (a depth and a colour sensor
    with ``intr``, extrinsics depth -> colour = pure ``translation``) recorded by librealsense's
    own recorder (a ROS2 .db3 since librealsense 2.56), ``frames`` times the same images."""
    import gc
    import time

    import pyrealsense2 as rs

    def rs_intr():
        i = rs.intrinsics()
        i.width, i.height, i.ppx, i.ppy, i.fx, i.fy = intr.width, intr.height, intr.cx, intr.cy, intr.fx, intr.fy
        i.model, i.coeffs = rs.distortion.none, [0.0] * 5
        return i

    def stream(kind, uid, bpp, fmt):
        s = rs.video_stream()
        s.type, s.index, s.uid, s.width, s.height, s.fps, s.bpp, s.fmt = kind, 0, uid, intr.width, intr.height, 30, bpp, fmt
        s.intrinsics = rs_intr()
        return s

    dev = rs.software_device()
    depth_sensor, color_sensor = dev.add_sensor("Depth"), dev.add_sensor("Color")
    p_depth = depth_sensor.add_video_stream(stream(rs.stream.depth, 0, 2, rs.format.z16))
    p_color = color_sensor.add_video_stream(stream(rs.stream.color, 1, 3, rs.format.rgb8))
    depth_sensor.add_read_only_option(rs.option.depth_units, depth_units)
    ext = rs.extrinsics()
    ext.rotation, ext.translation = [1, 0, 0, 0, 1, 0, 0, 0, 1], list(translation)
    p_depth.register_extrinsics_to(p_color, ext)
    recorder = rs.recorder(str(path), dev)
    depth_sensor.open(p_depth)
    color_sensor.open(p_color)
    depth_sensor.start(lambda f: None)
    color_sensor.start(lambda f: None)
    for k in range(frames):
        for sensor, profile, img, bpp in ((depth_sensor, p_depth, depth_raw, 2), (color_sensor, p_color, color, 3)):
            f = rs.software_video_frame()
            f.pixels, f.bpp, f.stride = np.ascontiguousarray(img).copy(), bpp, bpp * intr.width
            f.timestamp, f.domain, f.frame_number = 1000.0 + 33.3 * k, rs.timestamp_domain.hardware_clock, k
            f.profile = profile.as_video_stream_profile()
            sensor.on_video_frame(f)
        time.sleep(0.04)  # frames 40 ms apart in the recording's clock: pairs never mix
    for sensor in (depth_sensor, color_sensor):
        sensor.stop()
        sensor.close()
    del recorder  # the recorder writes the file when it is released
    gc.collect()
    return path
