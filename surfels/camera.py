"""Camera records shared by every package: pinhole intrinsics and one RGB-D frame.

Conventions (project-wide):
- OpenCV camera axes: x right, y down, z forward; units are metres.
- Poses are 4x4 camera-to-world matrices ``T_wc``.
- Pixel (u, v) = (column, row); pixel centres are at integer coordinates.
- ``fx`` or ``fy`` may be negative (ICL-NUIM's standard calibration has fy = -480): nothing here
  takes an absolute value, so projection and back-projection stay exact inverses.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of an undistorted camera, in pixels.

    ``width`` and ``height`` are the image size in pixels; ``fx, fy`` the focal lengths in pixels
    (either may be negative); ``cx, cy`` the principal point in pixels.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"Intrinsics: width and height must be positive, got {self.width}x{self.height}")
        if self.fx == 0 or self.fy == 0:
            raise ValueError(f"Intrinsics: focal lengths must be non-zero, got fx={self.fx}, fy={self.fy}")

    @property
    def K(self) -> np.ndarray:
        """3x3 camera matrix (float64)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def shape(self) -> tuple[int, int]:
        """Image shape as (height, width)."""
        return (self.height, self.width)

    def scaled(self, factor: float) -> "Intrinsics":
        """Intrinsics of the image resized by ``factor`` (e.g. 0.5 for one pyramid level down).

        Uses the pixel-centre convention: a pixel centre u maps to (u + 0.5) * factor - 0.5.
        """
        return Intrinsics(
            width=int(round(self.width * factor)),
            height=int(round(self.height * factor)),
            fx=self.fx * factor,
            fy=self.fy * factor,
            cx=(self.cx + 0.5) * factor - 0.5,
            cy=(self.cy + 0.5) * factor - 0.5,
        )

    def to_dict(self) -> dict:
        return {"width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy}


@dataclass
class RGBDFrame:
    """One registered RGB-D measurement.

    color: HxWx3 uint8, RGB order.
    depth: HxW float32, metres along the optical axis (z), 0 = no measurement.
    timestamp: seconds (dataset clock).
    index: position of the frame in the sequence as read (0-based, after start/stride).
    gt_pose: 4x4 float64 ground-truth ``T_wc`` (camera-to-world) or None.
    """

    color: np.ndarray
    depth: np.ndarray
    timestamp: float
    index: int
    gt_pose: np.ndarray | None = None
    extras: dict = field(default_factory=dict)
    """Optional per-frame data a reader knows about (e.g. ground-truth masks of synthetic scenes)."""

    def __post_init__(self) -> None:
        if self.color.ndim != 3 or self.color.shape[2] != 3 or self.color.dtype != np.uint8:
            raise ValueError(f"RGBDFrame {self.index}: colour must be HxWx3 uint8, got {self.color.shape} {self.color.dtype}")
        if self.depth.ndim != 2 or self.depth.dtype != np.float32:
            raise ValueError(f"RGBDFrame {self.index}: depth must be HxW float32 metres, got {self.depth.shape} {self.depth.dtype}")
        if self.depth.shape != self.color.shape[:2]:
            raise ValueError(
                f"RGBDFrame {self.index}: colour {self.color.shape[1]}x{self.color.shape[0]} and depth "
                f"{self.depth.shape[1]}x{self.depth.shape[0]} differ in size"
            )


def pixel_grid(intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (u, v) as two HxW float32 arrays."""
    v, u = np.mgrid[0 : intrinsics.height, 0 : intrinsics.width].astype(np.float32)
    return u, v


def backproject(depth: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Vertex map in the camera frame: HxWx3 float32 metres; pixels with depth 0 give (0, 0, 0)."""
    u, v = pixel_grid(intrinsics)
    z = depth.astype(np.float32)
    x = (u - intrinsics.cx) * z / intrinsics.fx
    y = (v - intrinsics.cy) * z / intrinsics.fy
    return np.stack([x, y, z], axis=-1)


def project(points_c: np.ndarray, intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Project Nx3 camera-frame points (metres) to pixel coordinates.

    Returns (u, v, z) as float arrays; points with z <= 0 get u = v = nan.
    """
    z = points_c[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        safe = np.where(z > 0, z, np.nan)
        u = intrinsics.fx * points_c[..., 0] / safe + intrinsics.cx
        v = intrinsics.fy * points_c[..., 1] / safe + intrinsics.cy
    return u, v, z


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 rigid transform to ...x3 points."""
    return points @ T[:3, :3].T + T[:3, 3]
