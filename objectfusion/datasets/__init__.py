"""Dataset readers behind one interface: ``open_dataset(spec, config) -> Dataset``.

Layouts, detected from the folder (see the README for each):
- ``tum``: TUM RGB-D (rgb.txt / depth.txt / associations.txt / groundtruth.txt, depth x5000);
- ``icl``: ICL-NUIM in TUM layout (depth-first associations, fy = -480 calibration);
- ``7scenes``: Microsoft 7-Scenes sequence folder (frame-XXXXXX.color/.depth/.pose);
- ``plain``: color/ + depth/ + camera.json [+ poses.txt];
- ``rosbag``: a ROS1 ``.bag``, a ROS2 bag folder, ``.db3`` or ``.mcap`` (colour, depth and
  CameraInfo topics, ground truth from /tf or a pose topic; see :mod:`objectfusion.datasets.rosbag`);
- ``realsense:[SERIAL|FILE]``: a RealSense camera live, or a recording played back, through
  pyrealsense2 (see :mod:`objectfusion.datasets.realsense_live`);
- ``synthetic:NAME``: a generated scene (single, multi, occlusion, moving, walking), rendered on the fly.

Intrinsics, first match wins: ``config.intrinsics`` (a JSON file) > ``camera.json`` or
``intrinsics.json`` in the folder (a bag's CameraInfo) > a preset from the layout or folder name
(TUM fr1/fr2/fr3, ICL-NUIM, 7-Scenes). No match is an error.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from objectfusion.datasets import intrinsics as intr_mod
from objectfusion.datasets.base import Dataset, DatasetConfig, FrameSource
from objectfusion.datasets.errors import DatasetError
from objectfusion.datasets.images import check_same_size, read_color, read_depth
from objectfusion.datasets.plain import is_plain, list_plain_frames
from objectfusion.datasets.realsense_live import REALSENSE_PREFIX, open_realsense
from objectfusion.datasets.rosbag import is_bag, open_bag
from objectfusion.datasets.sevenscenes import DEPTH_SCALE as SEVEN_SCENES_DEPTH_SCALE
from objectfusion.datasets.sevenscenes import INVALID_DEPTH as SEVEN_SCENES_INVALID
from objectfusion.datasets.sevenscenes import is_sevenscenes, list_sevenscenes_frames
from objectfusion.datasets.tum import associations_are_depth_first, list_tum_frames
from objectfusion.datasets.undistort import Undistorter, has_distortion

__all__ = ["Dataset", "DatasetConfig", "DatasetError", "FrameSource", "open_dataset", "detect_layout", "LAYOUTS"]

LAYOUTS = ("tum", "icl", "7scenes", "plain", "rosbag", "realsense", "synthetic")
SYNTHETIC_PREFIX = "synthetic:"
TUM_DEPTH_SCALE = 5000.0
_ICL_NAME_HINTS = ("icl", "living_room", "livingroom", "office_room", "_frei_png")


def detect_layout(path: Path) -> str:
    """Name of the layout of a dataset folder; raises DatasetError listing what was looked for."""
    if not path.exists():
        raise DatasetError(f"{path}: dataset not found (expected a folder, a ROS bag, or synthetic:NAME)")
    if is_bag(path):
        return "rosbag"
    if not path.is_dir():
        raise DatasetError(f"{path}: expected a dataset folder or a ROS bag (.bag, .db3, .mcap), got a file")
    if (path / "associations.txt").is_file() or (path / "rgb.txt").is_file():
        name = path.resolve().name.lower()
        if associations_are_depth_first(path) or any(h in name for h in _ICL_NAME_HINTS):
            return "icl"
        return "tum"
    if is_sevenscenes(path):
        return "7scenes"
    if is_plain(path):
        return "plain"
    raise DatasetError(
        f"{path}: unknown dataset layout; expected TUM/ICL-NUIM (rgb.txt or associations.txt), "
        "7-Scenes (frame-XXXXXX.color.png), plain (color/ and depth/ folders) or synthetic:NAME"
    )


def _camera_for(path: Path, layout: str, config: DatasetConfig) -> intr_mod.CameraModel:
    default_scale = {"tum": TUM_DEPTH_SCALE, "icl": TUM_DEPTH_SCALE, "7scenes": SEVEN_SCENES_DEPTH_SCALE}.get(layout)
    if config.intrinsics:
        return intr_mod.read_intrinsics_file(Path(config.intrinsics), default_scale)
    found = intr_mod.find_intrinsics_file(path)
    if found is not None:
        return intr_mod.read_intrinsics_file(found, default_scale)
    if layout == "icl":
        return intr_mod.preset_model(intr_mod.ICL_NUIM, TUM_DEPTH_SCALE, "preset ICL-NUIM")
    if layout == "7scenes":
        return intr_mod.preset_model(intr_mod.SEVEN_SCENES, SEVEN_SCENES_DEPTH_SCALE, "preset 7-Scenes")
    if layout == "tum":
        preset = intr_mod.tum_preset_for(path)
        if preset is not None:
            return intr_mod.preset_model(preset[1], TUM_DEPTH_SCALE, f"preset TUM {preset[0]}",
                                         distortion=intr_mod.TUM_DISTORTION[preset[0]])
    raise DatasetError(
        f"{path}: unknown intrinsics; add a camera.json (width, height, fx, fy, cx, cy, depth_scale) "
        "or pass --intrinsics FILE (TUM folders named freiburg1/2/3 and ICL-NUIM get presets)"
    )


def _disk_loader(depth_scale: float, invalid: int | None, undistort: Undistorter | None = None):
    def load(src: FrameSource):
        color = read_color(src.color_path)
        depth = read_depth(src.depth_path, depth_scale, invalid)
        check_same_size(color, depth, src.color_path, src.depth_path)
        if undistort is not None:
            color, depth = undistort(color, depth)
        return color, depth, {}

    return load


def _open_synthetic(spec: str, config: DatasetConfig) -> Dataset:
    from objectfusion.synthetic import PRESETS, SyntheticSequence

    name = spec[len(SYNTHETIC_PREFIX):]
    if name not in PRESETS:
        raise DatasetError(f"{spec}: unknown synthetic scene {name!r}; known: {', '.join(sorted(PRESETS))}")
    frames = None
    if config.max_frames is not None:
        # Generate only what the selection can reach.
        frames = config.start + config.max_frames * config.stride
        if config.stop is not None:
            frames = min(frames, config.stop)
    kwargs = {"preset": name, "seed": config.seed, "noise": config.noise}
    if frames is not None:
        kwargs["frames"] = frames
    seq = SyntheticSequence(**kwargs)
    sources = [FrameSource(timestamp=i / 30.0, key=i) for i in range(len(seq))]

    def load(src: FrameSource):
        f = seq[src.key]
        return f.color, f.depth, dict(f.extras)

    # Ground-truth poses are known up front for generated scenes.
    for src in sources:
        src.gt_pose = seq.pose(src.key) if hasattr(seq, "pose") else None
        if hasattr(seq, "timestamp"):
            src.timestamp = float(seq.timestamp(src.key))
    ds = Dataset(layout="synthetic", path=spec, intrinsics=seq.intrinsics, depth_scale=1.0, sources=sources,
                 load_pixels=load, config=config, intrinsics_source="generator")
    ds.sequence = seq  # type: ignore[attr-defined]  # the generator, for ground-truth labels
    return ds


def _open_rosbag(path: Path, config: DatasetConfig) -> Dataset:
    bag = open_bag(path, config)
    ds = Dataset(layout="rosbag", path=str(path), intrinsics=bag.intrinsics, depth_scale=bag.depth_scale,
                 sources=bag.sources, load_pixels=bag.load, config=config, intrinsics_source=bag.intrinsics_source,
                 details={"topics": dataclasses.asdict(bag.topics)})
    return ds


def open_dataset(spec: str | Path, config: DatasetConfig | None = None) -> Dataset:
    """Open a dataset folder or ROS bag (layout auto-detected), ``realsense:[SERIAL|FILE]`` or ``synthetic:NAME``."""
    config = config or DatasetConfig()
    if isinstance(spec, str) and spec.startswith(SYNTHETIC_PREFIX):
        return _open_synthetic(spec, config)
    if isinstance(spec, str) and spec.startswith(REALSENSE_PREFIX):
        return open_realsense(spec, config)
    path = Path(spec)
    layout = detect_layout(path)
    if layout == "rosbag":
        return _open_rosbag(path, config)
    camera = _camera_for(path, layout, config)
    if layout in ("tum", "icl"):
        sources = list_tum_frames(path, config.timestamp)
        invalid = None
    elif layout == "7scenes":
        sources = list_sevenscenes_frames(path)
        invalid = SEVEN_SCENES_INVALID
    else:
        sources = list_plain_frames(path)
        invalid = None
        if config.intrinsics is None and intr_mod.find_intrinsics_file(path) is None:
            raise DatasetError(f"{path}: plain layout needs camera.json (width, height, fx, fy, cx, cy, depth_scale)")
    undistort = None
    if config.undistort and has_distortion(camera.distortion):
        undistort = Undistorter(camera.intrinsics, tuple(camera.distortion))
    return Dataset(layout=layout, path=str(path), intrinsics=camera.intrinsics, depth_scale=camera.depth_scale,
                   sources=sources, load_pixels=_disk_loader(camera.depth_scale, invalid, undistort), config=config,
                   intrinsics_source=camera.source + (" (undistorted)" if undistort is not None else ""))
