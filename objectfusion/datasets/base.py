"""The one reader interface: a lazy, indexable sequence of ``RGBDFrame``.

A reader lists its frames up front (timestamps, file paths, ground-truth poses) but reads pixels only
when a frame is asked for, so a sequence of any length costs a few bytes per frame in memory.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator, Literal, Optional

import numpy as np

from surfels.camera import Intrinsics, RGBDFrame

from objectfusion.datasets.errors import DatasetError

log = logging.getLogger(__name__)


@dataclass
class DatasetConfig:
    """How to read a dataset (the ``dataset`` section of a run config)."""

    # First source frame to read (0-based, before striding).
    start: int = 0
    # Source frame to stop before (exclusive); null reads to the end.
    stop: Optional[int] = None
    # Read every n-th source frame.
    stride: int = 1
    # Read at most this many frames after start/stop/stride; null = no limit.
    max_frames: Optional[int] = None
    # Depth below this (metres) is treated as missing (0).
    depth_min: float = 0.0
    # Depth beyond this (metres) is treated as missing; 0 = no upper limit.
    depth_max: float = 0.0
    # What to do with a frame whose files are missing or malformed: stop the run ("error") or
    # skip it with a warning ("skip").
    on_bad_frame: Literal["error", "skip"] = "error"
    # Path of a JSON intrinsics file (width, height, fx, fy, cx, cy, depth_scale) that overrides the
    # dataset's own camera.json and any preset; null = use the dataset's.
    intrinsics: Optional[str] = None
    # Which capture time stamps a frame (its trajectory line and its ground-truth pose) where the
    # colour and depth images carry their own timestamps (TUM: up to ~20 ms apart): "depth"
    # (the tracker's pose comes mostly from the depth image, ICP being weighted 10:1 over colour;
    # on tum_fr1_xyz_250 the ATE is 14.1 mm stamped by depth against 16.6 mm stamped by colour) or
    # "color" (the image the detector sees; what most TUM tools write).
    timestamp: Literal["depth", "color"] = "depth"
    # Undistort colour (bilinear) and depth (nearest neighbour) with the camera's lens distortion
    # when its intrinsics give one (camera.json's "dist", the TUM fr1/fr2 presets), so that the
    # pinhole tracker and fusion see pinhole images (objectfusion.datasets.undistort). TUM fr1's
    # distortion makes the scene and the trajectory a few per cent too large otherwise: on
    # tum_fr1_xyz_250 the ATE is 12.3 mm undistorted against 14.0 mm as recorded. false = use
    # the images as recorded (what most TUM evaluations do).
    undistort: bool = True
    # ROS bags: the colour image topic (sensor_msgs/Image or CompressedImage); null = auto-detect
    # (an image topic named like rgb/color, not like depth/infrared; raw preferred over compressed).
    rgb_topic: Optional[str] = None
    # ROS bags: the depth image topic (16UC1 millimetres or 32FC1 metres, raw or compressedDepth);
    # null = auto-detect (an image topic named like depth). Depth must be registered to colour.
    depth_topic: Optional[str] = None
    # ROS bags: the sensor_msgs/CameraInfo topic for the intrinsics; null = the one sharing the
    # longest name prefix with the colour topic. dataset.intrinsics (a JSON file) overrides it.
    camera_info_topic: Optional[str] = None
    # ROS bags: ground truth from /tf (the tf tree down to the images' frame), or a PoseStamped,
    # PoseWithCovarianceStamped, TransformStamped or Odometry topic whose poses are the camera's
    # T_wc; null = /tf when the bag has it, else one pose topic named like groundtruth/mocap;
    # "none" = no ground truth. A robot's odometry is no ground truth: name such topics explicitly.
    pose_topic: Optional[str] = None
    # ROS bags with /tf: the frame whose pose is the camera's; null = the colour images' frame_id.
    camera_frame: Optional[str] = None
    # ROS bags with /tf: the world frame of the ground truth; null = the root of the camera's tf chain.
    world_frame: Optional[str] = None
    # Seed of generated (synthetic:NAME) sequences.
    seed: int = 0
    # Generated sequences: render with the depth noise model.
    noise: bool = True

    def __post_init__(self) -> None:
        if self.start < 0:
            raise ValueError(f"dataset.start must be >= 0, got {self.start}")
        if self.stride < 1:
            raise ValueError(f"dataset.stride must be >= 1, got {self.stride}")
        if self.timestamp not in ("depth", "color"):
            raise ValueError(f"dataset.timestamp must be 'depth' or 'color', got {self.timestamp!r}")
        if self.max_frames is not None and self.max_frames < 1:
            raise ValueError(f"dataset.max_frames must be >= 1 or null, got {self.max_frames}")


@dataclass
class FrameSource:
    """What a reader knows about one frame before reading its pixels."""

    timestamp: float
    color_path: Optional[Path] = None
    depth_path: Optional[Path] = None
    gt_pose: Optional[np.ndarray] = None
    key: object = None  # reader-specific handle (e.g. index into a generator)
    # Capture times (seconds) of the colour and the depth image where the layout gives each its
    # own (TUM: rgb.txt / depth.txt); None = both at ``timestamp``. They reach the frame as
    # extras "color_timestamp" / "depth_timestamp" (the tracker reads the gap between them).
    color_timestamp: Optional[float] = None
    depth_timestamp: Optional[float] = None


@dataclass
class Dataset:
    """A lazy sequence of frames with its camera.

    ``frames[i]`` reads frame i (0-based after start/stop/stride/max_frames) from disk or a generator.
    Iteration honours ``config.on_bad_frame``: with "skip", a frame that fails to load is logged as
    a warning, recorded in ``skipped`` (index, message) and left out.
    """

    layout: str
    path: str
    intrinsics: Intrinsics
    depth_scale: float
    sources: list[FrameSource]
    load_pixels: Callable[[FrameSource], tuple[np.ndarray, np.ndarray, dict]]
    config: DatasetConfig = field(default_factory=DatasetConfig)
    intrinsics_source: str = ""
    skipped: list[tuple[int, str]] = field(default_factory=list)
    # Layout-specific facts for ``describe()`` (a bag's topics), JSON-safe.
    details: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        c = self.config
        selected = self.sources[c.start : c.stop : c.stride]
        if c.max_frames is not None:
            selected = selected[: c.max_frames]
        self._selected = selected
        self._source_index = list(range(len(self.sources)))[c.start : c.stop : c.stride][: len(selected)]

    def __len__(self) -> int:
        return len(self._selected)

    @property
    def timestamps(self) -> np.ndarray:
        """(N,) seconds of the selected frames."""
        return np.array([s.timestamp for s in self._selected], dtype=np.float64)

    @property
    def has_ground_truth(self) -> bool:
        """True when at least one selected frame has a ground-truth pose."""
        return any(s.gt_pose is not None for s in self._selected)

    def ground_truth(self) -> tuple[np.ndarray, np.ndarray]:
        """(timestamps, T_wc poses) of the selected frames that have a ground-truth pose."""
        pairs = [(s.timestamp, s.gt_pose) for s in self._selected if s.gt_pose is not None]
        if not pairs:
            return np.zeros(0), np.zeros((0, 4, 4))
        return np.array([p[0] for p in pairs]), np.stack([p[1] for p in pairs])

    def __getitem__(self, i: int) -> RGBDFrame:
        if not -len(self) <= i < len(self):
            raise IndexError(f"frame {i} out of range: {self.path} has {len(self)} selected frames")
        i %= len(self)
        src = self._selected[i]
        color, depth, extras = self.load_pixels(src)
        if color.shape[:2] != (self.intrinsics.height, self.intrinsics.width):
            where = src.color_path or self.path
            raise DatasetError(
                f"{where}: image is {color.shape[1]}x{color.shape[0]} but the intrinsics "
                f"({self.intrinsics_source}) are {self.intrinsics.width}x{self.intrinsics.height}"
            )
        c = self.config
        if c.depth_min > 0 or c.depth_max > 0:
            far = depth > c.depth_max if c.depth_max > 0 else False
            depth = np.where((depth < c.depth_min) | far, np.float32(0), depth).astype(np.float32)
        extras = dict(extras)
        extras["source_index"] = self._source_index[i]
        if src.color_timestamp is not None and src.depth_timestamp is not None:
            extras["color_timestamp"] = float(src.color_timestamp)
            extras["depth_timestamp"] = float(src.depth_timestamp)
        pose = None if src.gt_pose is None else np.array(src.gt_pose, dtype=np.float64)
        return RGBDFrame(color=color, depth=depth, timestamp=float(src.timestamp), index=i, gt_pose=pose, extras=extras)

    def __iter__(self) -> Iterator[RGBDFrame]:
        for i in range(len(self)):
            try:
                yield self[i]
            except DatasetError as exc:
                if self.config.on_bad_frame != "skip":
                    raise
                log.warning("skipping frame %d: %s", i, exc)
                self.skipped.append((i, str(exc)))

    def describe(self) -> dict:
        """A summary for ``objectfusion info`` (JSON-safe)."""
        intr = self.intrinsics
        return {
            "path": self.path,
            "layout": self.layout,
            "frames": len(self),
            "frames_total": len(self.sources),
            "resolution": f"{intr.width}x{intr.height}",
            "intrinsics": intr.to_dict(),
            "intrinsics_source": self.intrinsics_source,
            "depth_scale": self.depth_scale,
            "ground_truth_poses": sum(s.gt_pose is not None for s in self._selected),
            "duration_s": float(self.timestamps[-1] - self.timestamps[0]) if len(self) > 1 else 0.0,
            **self.details,
        }
