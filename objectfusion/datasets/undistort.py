"""Lens undistortion of registered RGB-D frames (OpenCV's radial-tangential model).

A camera calibrated with distortion coefficients ``(k1, k2, p1, p2[, k3])`` maps a ray to a pixel
farther from (or nearer to) the principal point than the pinhole model does; the tracker and
fusion assume a pinhole camera. TUM RGB-D's registered depth images are reprojected into the
colour camera's (distorted) image, pixel for pixel, so the same per-pixel map undistorts both:
colour is resampled bilinearly, depth by nearest neighbour (averaging depths across an
occlusion edge would create points in mid-air; a missing depth stays missing). The undistorted
images keep the camera matrix (``Intrinsics``) unchanged.

Why it matters (TUM fr1, whose calibrated colour distortion is k1 0.2624, k2 -0.9531, p1 -0.0054,
p2 0.0026, k3 1.1633, Sturm et al. 2012): the radius is 2 % too large halfway to the corner and
6.5 % at the corner, so the undistorted-pinhole reading makes the scene and the trajectory a few
per cent too large. Measured on tum_fr1_xyz_250 (SurfelSLAM, default config): ATE 14.0 mm without
undistortion (the best similarity alignment rescales the trajectory by 0.968), 12.3 mm with it
(scale 0.990). TUM's own page recommends the uncorrected ROS defaults because undistorting
the pre-registered depth "is not trivial"; nearest-neighbour resampling of depth with the colour
camera's map is the simple reading of that registration, and it is the one measured here.
Published TUM figures are mostly without undistortion: compare them with ``dataset.undistort:
false``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from surfels.camera import Intrinsics


def has_distortion(coeffs) -> bool:
    """Whether distortion coefficients are given and not all zero."""
    return coeffs is not None and len(coeffs) > 0 and any(float(c) != 0.0 for c in coeffs)


@dataclass
class Undistorter:
    """Per-pixel maps, built once per camera, that undistort a frame's colour and depth.

    intrinsics: the camera matrix (kept for the undistorted images); coeffs: OpenCV distortion
    coefficients (k1, k2, p1, p2[, k3[, k4, k5, k6]]).
    """

    intrinsics: Intrinsics
    coeffs: tuple[float, ...]

    def __post_init__(self) -> None:
        K = self.intrinsics
        if len(self.coeffs) not in (4, 5, 8):
            raise ValueError(f"distortion needs 4, 5 or 8 coefficients (k1 k2 p1 p2 [k3 [k4 k5 k6]]), got {len(self.coeffs)}")
        M = np.array([[K.fx, 0.0, K.cx], [0.0, K.fy, K.cy], [0.0, 0.0, 1.0]])
        d = np.asarray(self.coeffs, dtype=np.float64)
        m1, m2 = cv2.initUndistortRectifyMap(M, d, None, M, (K.width, K.height), cv2.CV_32FC1)
        # Fixed-point maps (about 2x faster remaps than float maps): bilinear ones for colour,
        # and for depth ones rounded to the nearest source pixel (nninterpolation; plain
        # fixed-point maps would take the integer part, a half-pixel shift of the depth).
        self._color_maps = cv2.convertMaps(m1, m2, cv2.CV_16SC2)
        self._depth_map = cv2.convertMaps(m1, m2, cv2.CV_16SC2, nninterpolation=True)[0]

    def __call__(self, color: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(colour HxWx3 uint8, depth HxW float32 metres, 0 = none) undistorted; pixels that map
        outside the image are black / missing."""
        K = self.intrinsics
        if depth.shape != (K.height, K.width) or color.shape[:2] != depth.shape:
            raise ValueError(f"Undistorter: frames must be {K.width}x{K.height}, got colour {color.shape} and depth {depth.shape}")
        c = cv2.remap(color, *self._color_maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        d = cv2.remap(depth, self._depth_map, None, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return c, d
