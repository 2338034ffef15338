"""Ground-truth camera poses from ROS messages: a pose topic or the /tf tree.

Poses are 4x4 ``T_wc`` (camera-to-world, metres). A ROS transform with parent frame P and child
frame C is ``T_PC`` (C's pose in P), so the camera's pose in the world frame is the product of the
transforms along the tree from the world frame down to the camera's frame (the image messages'
``header.frame_id``, an optical frame with OpenCV axes by ROS convention, REP 103).

Each edge of the tree is a time series: sampled where the frames need it as the TUM reader samples
groundtruth.txt (interpolated between samples up to 0.1 s apart, else the nearest within 20 ms).
Edges from /tf_static, and edges whose every sample is the same transform (TUM's bags republish
their fixed camera mounts on /tf), are constant.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from surfels.trajectory import pose_from_tum

from objectfusion.datasets.errors import DatasetError
from objectfusion.datasets.tum import poses_at

POSE_TYPES = (
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
    "geometry_msgs/msg/TransformStamped",
    "nav_msgs/msg/Odometry",
)
# tf2 messages, and ROS1 tf's older type of the same layout (TUM's 2011 bags).
TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")


def stamp_seconds(stamp) -> float:
    """A ROS time (sec, nanosec) in seconds."""
    return float(stamp.sec) + float(stamp.nanosec) * 1e-9


def frame_name(name: str) -> str:
    """A tf frame name without ROS1's leading slash ('/world' and 'world' are one frame)."""
    return name.lstrip("/")


def _matrix(position, orientation) -> np.ndarray:
    return pose_from_tum(np.array([position.x, position.y, position.z,
                                   orientation.x, orientation.y, orientation.z, orientation.w], dtype=np.float64))


def transform_matrix(transform) -> np.ndarray:
    """4x4 from a geometry_msgs/Transform."""
    return _matrix(transform.translation, transform.rotation)


def pose_message(msg, msgtype: str) -> tuple[float, np.ndarray]:
    """(seconds, T_wc) of a PoseStamped, PoseWithCovarianceStamped, TransformStamped or Odometry."""
    t = stamp_seconds(msg.header.stamp)
    if msgtype == "geometry_msgs/msg/PoseStamped":
        return t, _matrix(msg.pose.position, msg.pose.orientation)
    if msgtype in ("geometry_msgs/msg/PoseWithCovarianceStamped", "nav_msgs/msg/Odometry"):
        return t, _matrix(msg.pose.pose.position, msg.pose.pose.orientation)
    if msgtype == "geometry_msgs/msg/TransformStamped":
        return t, transform_matrix(msg.transform)
    raise DatasetError(f"pose message type {msgtype} is not supported; expected one of {', '.join(POSE_TYPES)}")


@dataclass
class _Edge:
    stamps: list = field(default_factory=list)
    poses: list = field(default_factory=list)
    static: bool = False


@dataclass
class TfTree:
    """The transforms of /tf and /tf_static, by child frame (a tf tree gives each child one parent)."""

    parents: dict[str, str] = field(default_factory=dict)
    edges: dict[str, _Edge] = field(default_factory=dict)

    def add_message(self, msg, static: bool) -> None:
        """Add every transform of a tf2_msgs/TFMessage (or tf/tfMessage)."""
        for tr in msg.transforms:
            parent, child = frame_name(tr.header.frame_id), frame_name(tr.child_frame_id)
            self.parents[child] = parent
            edge = self.edges.setdefault(child, _Edge())
            edge.static |= static
            edge.stamps.append(stamp_seconds(tr.header.stamp))
            edge.poses.append(transform_matrix(tr.transform))

    def chain(self, camera: str, world: str | None) -> list[str]:
        """Child frames from just below ``world`` down to ``camera``; world None = the tree's root."""
        path, frame = [], frame_name(camera)
        while frame in self.parents and frame != world:
            path.append(frame)
            frame = self.parents[frame]
            if len(path) > len(self.parents):
                raise DatasetError(f"/tf: the frames above {camera!r} form a cycle")
        if world is not None and frame != frame_name(world):
            raise DatasetError(f"/tf: no transform chain from frame {world!r} to the camera frame {camera!r} "
                               f"(its chain ends at {frame!r})")
        return path[::-1]

    def is_constant(self, child: str) -> bool:
        e = self.edges[child]
        return e.static or all(np.allclose(p, e.poses[0], atol=1e-12) for p in e.poses)

    def poses_at(self, stamps: np.ndarray, camera: str, world: str | None) -> list[np.ndarray | None]:
        """T_world_camera at each time, or None where a moving edge has no sample near it; all None
        when the chain has no moving edge (fixed transforms alone are no trajectory)."""
        chain = self.chain(camera, world)
        if not any(not self.is_constant(c) for c in chain):
            return [None] * len(stamps)
        out: list[np.ndarray | None] = [np.eye(4) for _ in stamps]
        for child in chain:
            e = self.edges[child]
            if self.is_constant(child):
                values = [e.poses[0]] * len(stamps)
            else:
                values = poses_at(np.asarray(stamps), np.array(e.stamps), np.stack(e.poses))
            out = [None if a is None or b is None else a @ b for a, b in zip(out, values)]
        return out
