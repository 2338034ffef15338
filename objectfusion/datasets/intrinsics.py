"""Camera intrinsics: files (camera.json / intrinsics.json) and known presets by folder name.

Presets (pinhole, 640x480):
- TUM RGB-D fr1/fr2/fr3 calibrated RGB intrinsics and lens distortion (Sturm et al. 2012, the
  benchmark's web page; fr3's images are already undistorted);
- ICL-NUIM's standard calibration, fx = 481.20, fy = -480.0 (Handa et al. 2014): the negative fy
  flips the image's y axis relative to the renderer's camera;
- Microsoft 7-Scenes' nominal Kinect intrinsics fx = fy = 585, (320, 240).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from surfels.camera import Intrinsics

from objectfusion.datasets.errors import DatasetError, read_text_lines


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics plus the factor that converts stored depth values to metres (value / depth_scale).

    distortion: OpenCV lens distortion coefficients (k1, k2, p1, p2[, k3]) of the images, or None
    (a pinhole camera, or images already undistorted)."""

    intrinsics: Intrinsics
    depth_scale: float
    source: str
    distortion: tuple[float, ...] | None = None


TUM_PRESETS = {
    "fr1": (517.3, 516.5, 318.6, 255.3),
    "fr2": (520.9, 521.0, 325.1, 249.7),
    "fr3": (535.4, 539.2, 320.1, 247.6),
}
# Calibrated colour-camera distortion (k1, k2, p1, p2, k3) of the TUM presets; the registered
# depth images share it (they are reprojected into the colour image).
TUM_DISTORTION = {
    "fr1": (0.2624, -0.9531, -0.0054, 0.0026, 1.1633),
    "fr2": (0.2312, -0.7849, -0.0033, -0.0001, 0.9172),
    "fr3": None,
}
ICL_NUIM = (481.20, -480.0, 319.5, 239.5)
SEVEN_SCENES = (585.0, 585.0, 320.0, 240.0)

_REQUIRED = ("width", "height", "fx", "fy", "cx", "cy")


def read_intrinsics_file(path: Path, default_depth_scale: float | None = None) -> CameraModel:
    """Read a JSON intrinsics file with keys width, height, fx, fy, cx, cy[, depth_scale][, dist]
    (``dist``: OpenCV distortion coefficients k1, k2, p1, p2[, k3[, k4, k5, k6]])."""
    try:
        data = json.loads("".join(read_text_lines(path, "JSON intrinsics file")))
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read intrinsics file ({exc.strerror})") from None
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{path}:{exc.lineno}: invalid JSON ({exc.msg})") from None
    if not isinstance(data, dict):
        raise DatasetError(f"{path}: expected a JSON object with keys {', '.join(_REQUIRED)}, depth_scale")
    missing = [k for k in _REQUIRED if k not in data]
    if missing:
        raise DatasetError(f"{path}: missing key(s) {', '.join(missing)}; expected {', '.join(_REQUIRED)}, depth_scale")
    for key in _REQUIRED + ("depth_scale",):
        if key in data and (isinstance(data[key], bool) or not isinstance(data[key], (int, float))
                            or not math.isfinite(data[key])):
            raise DatasetError(f"{path}: field {key!r} must be a finite number, got {data[key]!r}")
    scale = data.get("depth_scale", default_depth_scale)
    if scale is None:
        raise DatasetError(f"{path}: missing key depth_scale (stored depth units per metre, e.g. 5000 or 1000)")
    if scale <= 0:
        raise DatasetError(f"{path}: depth_scale must be positive, got {scale}")
    try:
        intr = Intrinsics(int(data["width"]), int(data["height"]), float(data["fx"]), float(data["fy"]),
                          float(data["cx"]), float(data["cy"]))
    except ValueError as exc:
        raise DatasetError(f"{path}: {exc}") from None
    dist = data.get("dist", data.get("distortion"))
    if dist is not None:
        if (not isinstance(dist, list) or len(dist) not in (4, 5, 8)
                or not all(isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) for c in dist)):
            raise DatasetError(f"{path}: field 'dist' must be a list of 4, 5 or 8 finite numbers "
                               f"(k1 k2 p1 p2 [k3 [k4 k5 k6]]), got {dist!r}")
        dist = tuple(float(c) for c in dist) if any(c != 0 for c in dist) else None
    return CameraModel(intr, float(scale), str(path), dist)


def find_intrinsics_file(folder: Path) -> Path | None:
    for name in ("camera.json", "intrinsics.json"):
        if (folder / name).is_file():
            return folder / name
    return None


def tum_preset_for(folder: Path) -> tuple[str, tuple[float, float, float, float]] | None:
    """The TUM calibration matching a folder name such as rgbd_dataset_freiburg1_xyz (fr1)."""
    name = folder.resolve().name.lower()
    for key, num in (("fr1", "1"), ("fr2", "2"), ("fr3", "3")):
        if key in name or f"freiburg{num}" in name:
            return key, TUM_PRESETS[key]
    return None


def preset_model(values: tuple[float, float, float, float], depth_scale: float, source: str,
                 width: int = 640, height: int = 480, distortion: tuple[float, ...] | None = None) -> CameraModel:
    fx, fy, cx, cy = values
    return CameraModel(Intrinsics(width, height, fx, fy, cx, cy), depth_scale, source, distortion)
