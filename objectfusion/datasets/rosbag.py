"""ROS bags as a dataset layout, read with ``rosbags`` (ROS1 ``.bag``; ROS2 bag folders, ``.db3``, ``.mcap``).

- Topics: a colour and a depth image topic (``sensor_msgs/Image`` or ``CompressedImage``), a
  ``sensor_msgs/CameraInfo`` for the intrinsics, and optionally ground truth from /tf or a pose
  topic. Each is auto-detected (see :func:`pick_topics`) unless ``dataset.rgb_topic``,
  ``dataset.depth_topic``, ``dataset.camera_info_topic`` or ``dataset.pose_topic`` names it.
- Pairing: colour and depth messages are paired by their header stamps, nearest first within
  20 ms, each used once, as the TUM reader pairs rgb.txt and depth.txt; a frame is stamped by its
  depth or colour image (``dataset.timestamp``).
- Lazy: opening the bag reads every image message once to index its header stamp and where it
  lies (bag time and its rank among messages at that time); pixels are decoded only when a frame
  is asked for, by reading that one message back through the bag's index.
- Intrinsics: ``dataset.intrinsics`` (a JSON file) > the first CameraInfo message (K, width,
  height). 16-bit depth is millimetres (REP 118) unless that JSON file gives a ``depth_scale``.
- RealSense recordings (librealsense's: ROS1 ``.bag`` up to 2.5x, ROS2 ``.db3`` since; topics
  ``/device_0/sensor_S/Color_0/image/data[/compressed]``, ``.../Depth_0/image/data[/compressedDepth]``,
  the streams' camera infos, the Depth Units option and each stream's extrinsics ``.../tf/...``):
  the depth units come from the Depth Units option, and depth, which a RealSense records in its
  own camera, is re-projected into the colour camera
  (:mod:`objectfusion.datasets.depth_registration`) with the two streams' intrinsics and
  extrinsics. A stream's extrinsics are the transform from its reference stream into the stream
  (librealsense's ``device::get_extrinsics`` fetches reference -> stream; a recording made with
  pyrealsense2 2.59 confirms it against its own /tf_static), so
  ``T_color_depth = T_color_ref @ inv(T_depth_ref)``; a stream without one is the reference.
"""

from __future__ import annotations

import json
import os
import re
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from surfels.camera import Intrinsics

from objectfusion.datasets import intrinsics as intr_mod
from objectfusion.datasets.base import DatasetConfig, FrameSource
from objectfusion.datasets.depth_registration import DepthRegistration
from objectfusion.datasets.errors import DatasetError
from objectfusion.datasets.ros_images import COMPRESSED_TYPE, IMAGE_TYPES, decode_color, decode_depth
from objectfusion.datasets.ros_poses import POSE_TYPES, TF_TYPES, TfTree, pose_message, stamp_seconds, transform_matrix
from objectfusion.datasets.tum import MAX_ASSOCIATION_DT, associate_by_time, poses_at

BAG_SUFFIXES = (".bag", ".db3", ".mcap")
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
# 16UC1 depth is millimetres by REP 118.
ROS_DEPTH_SCALE = 1000.0
# Topic-name hints, lower case.
_DEPTH_HINTS = ("depth",)
_COLOR_HINTS = ("rgb", "color", "colour")
_NOT_COLOR_HINTS = ("depth", "infrared", "/ir", "_ir", "mono", "fisheye", "confidence")
_GT_HINTS = ("groundtruth", "ground_truth", "gt", "mocap", "vicon", "optitrack")
TF_TOPICS = ("/tf", "tf")
TF_STATIC_TOPICS = ("/tf_static", "tf_static")
# librealsense's recordings: /device_D/sensor_S/<Stream>_<index>/image/data.
_REALSENSE_IMAGE = re.compile(r"^((/device_\d+/sensor_\d+)/[A-Za-z]+_\d+)/image/data(/compressed|/compressedDepth)?$")
TRANSFORM_TYPE = "geometry_msgs/msg/Transform"
FLOAT32_TYPE = "std_msgs/msg/Float32"
STRING_TYPE = "std_msgs/msg/String"


def is_bag(path: Path) -> bool:
    """A ROS1 .bag file, a ROS2 .db3/.mcap file, or a ROS2 bag folder (metadata.yaml + storage files)."""
    if path.is_file():
        return path.suffix.lower() in BAG_SUFFIXES
    return path.is_dir() and (path / "metadata.yaml").is_file() and any(
        p.suffix.lower() in (".db3", ".mcap") for p in path.iterdir())


def _import_reader():
    try:
        from rosbags.highlevel import AnyReader
    except ImportError:  # pragma: no cover - rosbags is a core dependency
        raise DatasetError("reading ROS bags needs the rosbags package: pip install rosbags") from None
    return AnyReader


@dataclass
class BagTopics:
    """The topics a bag dataset reads; pose None = no ground truth, TF_TOPICS[0] = the tf tree."""

    rgb: str
    depth: str
    camera_info: str | None
    pose: str | None


def _rank_unique(bag: Path, kind: str, field: str, candidates: list[str], rank, types: dict[str, str]) -> str:
    if not candidates:
        raise DatasetError(f"{bag}: no {kind} image topic found (image topics: "
                           f"{', '.join(t for t, m in types.items() if m in IMAGE_TYPES) or 'none'}); "
                           f"name one with --set dataset.{field}=TOPIC")
    best = max(rank(t) for t in candidates)
    top = sorted(t for t in candidates if rank(t) == best)
    if len(top) > 1:
        raise DatasetError(f"{bag}: several {kind} image topics ({', '.join(top)}); pick one with "
                           f"--set dataset.{field}=TOPIC")
    return top[0]


def _common_prefix(a: str, b: str) -> int:
    return len(os.path.commonprefix([a, b]))


def pick_topics(bag: Path, types: dict[str, str], config: DatasetConfig) -> BagTopics:
    """The topics to read, from ``types`` (topic -> message type) and the config's overrides.

    Auto-detection: depth = an image topic named like 'depth' (raw preferred over compressed,
    'registered'/'aligned' preferred); colour = an image topic named like rgb/color and not like
    depth/infrared (raw preferred); camera info = the CameraInfo topic sharing the longest prefix
    with the colour topic; ground truth = /tf when present, else one pose topic named like
    ground truth / mocap. Ties are errors that list the candidates.
    """
    def check(topic: str, field: str, allowed: tuple[str, ...]) -> str:
        if topic not in types:
            raise DatasetError(f"{bag}: dataset.{field} {topic!r} is not in the bag (topics: {', '.join(sorted(types))})")
        if types[topic] not in allowed:
            raise DatasetError(f"{bag}: dataset.{field} {topic!r} has type {types[topic]}; expected {' or '.join(allowed)}")
        return topic

    images = [t for t, m in types.items() if m in IMAGE_TYPES]
    raw_first = lambda t: types[t] != COMPRESSED_TYPE  # noqa: E731
    if config.depth_topic:
        depth = check(config.depth_topic, "depth_topic", IMAGE_TYPES)
    else:
        cands = [t for t in images if any(h in t.lower() for h in _DEPTH_HINTS)]
        depth = _rank_unique(bag, "depth", "depth_topic", cands, lambda t: (
            raw_first(t), any(h in t.lower() for h in ("registered", "aligned")), "camera_info" not in t), types)
    if config.rgb_topic:
        rgb = check(config.rgb_topic, "rgb_topic", IMAGE_TYPES)
    else:
        cands = [t for t in images if t != depth and not any(h in t.lower() for h in _NOT_COLOR_HINTS)]
        rgb = _rank_unique(bag, "colour", "rgb_topic", cands, lambda t: (
            any(h in t.lower() for h in _COLOR_HINTS), raw_first(t)), types)
    if config.camera_info_topic:
        info = check(config.camera_info_topic, "camera_info_topic", (CAMERA_INFO_TYPE,))
    else:
        infos = [t for t, m in types.items() if m == CAMERA_INFO_TYPE]
        info = max(sorted(infos), key=lambda t: _common_prefix(t, rgb)) if infos else None
    pose: str | None
    if config.pose_topic == "none":
        pose = None
    elif config.pose_topic:
        pose = check(config.pose_topic, "pose_topic", POSE_TYPES + TF_TYPES)
    else:
        tf = [t for t in TF_TOPICS if types.get(t) in TF_TYPES]
        named = sorted(t for t, m in types.items() if m in POSE_TYPES and any(h in t.lower() for h in _GT_HINTS))
        pose = tf[0] if tf else (named[0] if len(named) == 1 else None)
    return BagTopics(rgb, depth, info, pose)


@dataclass
class _MessageRef:
    """Where one message lies: its topic and bag time (ns), and its rank among that topic's
    messages at that same bag time."""

    topic: str
    time_ns: int
    rank: int


class BagFile:
    """An open bag with per-message random access. A lock serialises reads, since a frame may be
    loaded from another thread (a prefetching reader) and the bag's file position is shared."""

    def __init__(self, path: Path) -> None:
        self.path = path
        AnyReader = _import_reader()
        from rosbags.typesys import Stores, get_typestore

        try:
            # ROS2 bags may carry no message definitions (librealsense's do not): the standard
            # messages then come from rosbags' own store.
            self.reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
            self.reader.open()
        except Exception as exc:  # rosbags raises several reader-specific errors
            raise DatasetError(f"{path}: cannot open the ROS bag ({type(exc).__name__}: {exc})") from None
        self.types = {t: info.msgtype for t, info in self.reader.topics.items() if info.msgtype}
        self._lock = threading.Lock()

    def connections(self, topic: str):
        return [c for c in self.reader.connections if c.topic == topic]

    def iter_messages(self, topic: str):
        """(message, msgtype, ref) for every message on ``topic``, in bag-time order."""
        seen: dict[int, int] = {}
        with self._lock:
            for con, t, raw in self.reader.messages(connections=self.connections(topic)):
                rank = seen.get(t, 0)
                seen[t] = rank + 1
                yield self._deserialize(raw, con.msgtype, topic, t), con.msgtype, _MessageRef(topic, t, rank)

    def read(self, ref: _MessageRef):
        """The message at ``ref`` and its type."""
        with self._lock:
            for k, (con, _, raw) in enumerate(self.reader.messages(
                    connections=self.connections(ref.topic), start=ref.time_ns, stop=ref.time_ns + 1)):
                if k == ref.rank:
                    return self._deserialize(raw, con.msgtype, ref.topic, ref.time_ns), con.msgtype
        raise DatasetError(f"{self.path}: topic {ref.topic} has no message at bag time {ref.time_ns} ns "
                           "(was the bag changed after it was opened?)")

    def _deserialize(self, raw, msgtype: str, topic: str, t: int):
        try:
            return self.reader.deserialize(raw, msgtype)
        except Exception as exc:
            raise DatasetError(f"{self.path}: cannot decode a {msgtype} message on {topic} at bag time "
                               f"{t * 1e-9:.6f} s ({exc})") from None

    def close(self) -> None:
        with self._lock:
            if self.reader.stack is not None:
                self.reader.close()


def _index_images(bag: BagFile, topic: str) -> tuple[np.ndarray, list[_MessageRef], str]:
    """Header stamps (s) and references of a topic's images, and the first image's frame_id.
    A zero header stamp (an unset clock) falls back to the bag's record time."""
    stamps, refs, frame_id = [], [], ""
    for msg, _, ref in bag.iter_messages(topic):
        t = stamp_seconds(msg.header.stamp)
        stamps.append(t if t > 0 else ref.time_ns * 1e-9)
        refs.append(ref)
        frame_id = frame_id or msg.header.frame_id
    if not refs:
        raise DatasetError(f"{bag.path}: topic {topic} has no messages")
    return np.array(stamps), refs, frame_id


def _intrinsics_from_info(msg, where: str) -> Intrinsics:
    K = np.asarray(msg.K if hasattr(msg, "K") else msg.k, dtype=np.float64).reshape(3, 3)
    try:
        return Intrinsics(int(msg.width), int(msg.height), float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]))
    except ValueError as exc:
        raise DatasetError(f"{where}: {exc}") from None


def _first(bag: BagFile, topic: str):
    messages = bag.iter_messages(topic)
    try:
        for msg, _, _ in messages:
            return msg
    finally:
        messages.close()  # release the bag's lock now, not when the generator is collected
    raise DatasetError(f"{bag.path}: topic {topic} has no messages")


def _camera(bag: BagFile, topics: BagTopics, config: DatasetConfig) -> tuple[Intrinsics, float | None, str]:
    """Colour intrinsics, the depth scale of a JSON intrinsics file (None: the bag's), and the source."""
    if config.intrinsics:
        model = intr_mod.read_intrinsics_file(Path(config.intrinsics), ROS_DEPTH_SCALE)
        # Only a depth_scale the file states overrides the bag's own (e.g. RealSense's units).
        stated = "depth_scale" in json.loads(Path(config.intrinsics).read_text())
        return model.intrinsics, model.depth_scale if stated else None, model.source
    if topics.camera_info is None:
        raise DatasetError(f"{bag.path}: no sensor_msgs/CameraInfo topic; name one with --set "
                           "dataset.camera_info_topic=TOPIC or pass --intrinsics FILE")
    where = f"{bag.path}: {topics.camera_info}"
    return _intrinsics_from_info(_first(bag, topics.camera_info), where), None, f"{bag.path}:{topics.camera_info}"


def _parse_rs_transform(text: str, where: str) -> np.ndarray:
    """T from librealsense 2.59's text extrinsics 'rotation=r0,...,r8;translation=x,y,z', whose
    rotation is rs2_extrinsics' column-major 3x3."""
    try:
        fields = dict(part.split("=", 1) for part in text.strip().split(";") if part)
        rot = np.array([float(v) for v in fields["rotation"].split(",")]).reshape(3, 3).T
        t = np.array([float(v) for v in fields["translation"].split(",")])
    except (KeyError, ValueError) as exc:
        raise DatasetError(f"{where}: expected 'rotation=9 numbers;translation=3 numbers', got {text!r} ({exc})") from None
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = rot, t
    return T


def _extrinsics(bag: BagFile, stream: str) -> np.ndarray:
    """T_stream_ref of a RealSense stream, identity where it has none (it is the reference)."""
    tfs = sorted(t for t, m in bag.types.items() if m in (TRANSFORM_TYPE, STRING_TYPE) and t.startswith(f"{stream}/tf/"))
    if not tfs:
        return np.eye(4)
    msg = _first(bag, tfs[0])
    return _parse_rs_transform(msg.data, f"{bag.path}: {tfs[0]}") if bag.types[tfs[0]] == STRING_TYPE else transform_matrix(msg)


def _realsense(bag: BagFile, topics: BagTopics, color: Intrinsics) -> tuple[float | None, DepthRegistration | None]:
    """For a RealSense recording: the depth scale from its Depth Units option and the depth -> colour
    registration; (None, None) for other bags."""
    m_rgb, m_dep = _REALSENSE_IMAGE.match(topics.rgb), _REALSENSE_IMAGE.match(topics.depth)
    if not (m_rgb and m_dep):
        return None, None
    scale = None
    for name in ("Depth Units", "Depth_Units"):
        units_topic = f"{m_dep.group(2)}/option/{name}/value"
        if bag.types.get(units_topic) in (FLOAT32_TYPE, STRING_TYPE):
            value = _first(bag, units_topic).data
            try:
                # A float32 option: its decimal value to float32's 7 significant digits (0.001, not
                # 0.0010000000475), so that 1 mm units scale by exactly 1000.
                units = float(f"{float(value):.7g}")
            except ValueError:
                units = 0.0
            if not units > 0:
                raise DatasetError(f"{bag.path}: {units_topic} is {value!r}; expected metres per depth unit > 0")
            scale = 1.0 / units
    c_stream, d_stream = m_rgb.group(1), m_dep.group(1)
    infos = [t for t in (f"{d_stream}/info/camera_info", f"{d_stream}/image/camera_info") if bag.types.get(t) == CAMERA_INFO_TYPE]
    if not infos:
        raise DatasetError(f"{bag.path}: RealSense depth stream {d_stream} has no camera info; its depth cannot be "
                           "registered to the colour camera")
    depth_intr = _intrinsics_from_info(_first(bag, infos[0]), f"{bag.path}: {infos[0]}")
    T_color_depth = _extrinsics(bag, c_stream) @ np.linalg.inv(_extrinsics(bag, d_stream))
    return scale, DepthRegistration(depth_intr, color, T_color_depth)


def _ground_truth(bag: BagFile, topics: BagTopics, stamps: np.ndarray, camera_frame: str,
                  config: DatasetConfig) -> list[np.ndarray | None]:
    if topics.pose is None:
        return [None] * len(stamps)
    if bag.types.get(topics.pose) in TF_TYPES:
        tree = TfTree()
        for topic in (topics.pose,) + tuple(t for t in TF_STATIC_TOPICS if bag.types.get(t) in TF_TYPES):
            for msg, _, _ in bag.iter_messages(topic):
                tree.add_message(msg, static=topic in TF_STATIC_TOPICS)
        frame = config.camera_frame or camera_frame
        if not frame:
            raise DatasetError(f"{bag.path}: the images of {topics.rgb} have no header.frame_id to look up in "
                               f"{topics.pose}; name it with --set dataset.camera_frame=FRAME")
        return tree.poses_at(stamps, frame, config.world_frame)
    t, T = [], []
    for msg, msgtype, _ in bag.iter_messages(topics.pose):
        ti, Ti = pose_message(msg, msgtype)
        t.append(ti)
        T.append(Ti)
    if not t:
        return [None] * len(stamps)
    return poses_at(stamps, np.array(t), np.stack(T))


@dataclass
class BagDataset:
    """What :func:`open_bag` found: frames, camera and a pixel loader."""

    sources: list[FrameSource]
    intrinsics: Intrinsics
    depth_scale: float
    intrinsics_source: str
    topics: BagTopics
    bag: BagFile
    registration: DepthRegistration | None = None

    def load(self, src: FrameSource):
        rgb_ref, depth_ref = src.key
        where_c = f"{self.bag.path}: {rgb_ref.topic} at {src.timestamp:.6f} s"
        where_d = f"{self.bag.path}: {depth_ref.topic} at {src.timestamp:.6f} s"
        msg, msgtype = self.bag.read(rgb_ref)
        color = decode_color(msg, msgtype, where_c)
        msg, msgtype = self.bag.read(depth_ref)
        depth = decode_depth(msg, msgtype, self.depth_scale, where_d)
        if self.registration is not None:
            depth = self.registration(depth)
        if color.shape[:2] != depth.shape:
            raise DatasetError(f"{where_d}: depth is {depth.shape[1]}x{depth.shape[0]} but colour is "
                               f"{color.shape[1]}x{color.shape[0]}; expected depth registered to the colour image")
        return color, depth, {}


def open_bag(path: Path, config: DatasetConfig) -> BagDataset:
    """Index a bag: pair colour and depth by stamp, read the intrinsics and the ground truth."""
    bag = BagFile(path)
    try:
        topics = pick_topics(path, bag.types, config)
        t_rgb, rgb_refs, rgb_frame = _index_images(bag, topics.rgb)
        t_dep, dep_refs, _ = _index_images(bag, topics.depth)
        pairs = associate_by_time(t_rgb, t_dep)
        if not pairs:
            raise DatasetError(f"{path}: no colour/depth pairs within {MAX_ASSOCIATION_DT * 1000:.0f} ms between "
                               f"{topics.rgb} and {topics.depth}")
        stamp_of = (lambda i, j: t_dep[j]) if config.timestamp == "depth" else (lambda i, j: t_rgb[i])
        pairs.sort(key=lambda p: stamp_of(*p))
        stamps = np.array([stamp_of(i, j) for i, j in pairs])
        intr, file_scale, source = _camera(bag, topics, config)
        rs_scale, registration = _realsense(bag, topics, intr)
        depth_scale = file_scale or rs_scale or ROS_DEPTH_SCALE
        poses = _ground_truth(bag, topics, stamps, rgb_frame, config)
    except BaseException:
        bag.close()
        raise
    sources = [FrameSource(timestamp=float(t), gt_pose=T, key=(rgb_refs[i], dep_refs[j]))
               for t, (i, j), T in zip(stamps, pairs, poses)]
    return BagDataset(sources, intr, depth_scale, source, topics, bag, registration)
