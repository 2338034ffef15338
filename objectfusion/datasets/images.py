"""Reading colour and depth images with checks that name the file and what was expected."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from objectfusion.datasets.errors import DatasetError


def read_color(path: Path) -> np.ndarray:
    """HxWx3 uint8 RGB from an 8-bit colour image file (grey images are expanded to 3 channels)."""
    if not path.is_file():
        raise DatasetError(f"{path}: colour image not found")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DatasetError(f"{path}: cannot decode colour image")
    if img.dtype != np.uint8:
        raise DatasetError(f"{path}: expected an 8-bit colour image, got {img.dtype}")
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    else:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return img


def read_depth(path: Path, depth_scale: float, invalid_value: int | None = None) -> np.ndarray:
    """HxW float32 metres from a 16-bit depth PNG storing ``depth_m * depth_scale``; 0 = missing.

    ``invalid_value`` (e.g. 65535 in 7-Scenes) is mapped to 0 as well.
    """
    if not path.is_file():
        raise DatasetError(f"{path}: depth image not found")
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise DatasetError(f"{path}: cannot decode depth image")
    if raw.dtype != np.uint16 or raw.ndim != 2:
        shape = "x".join(str(s) for s in raw.shape)
        raise DatasetError(f"{path}: expected a single-channel 16-bit depth PNG, got {raw.dtype} {shape}")
    depth = raw.astype(np.float32) / np.float32(depth_scale)
    if invalid_value is not None:
        depth[raw == invalid_value] = 0.0
    return depth


def check_same_size(color: np.ndarray, depth: np.ndarray, color_path: Path, depth_path: Path) -> None:
    if color.shape[:2] != depth.shape:
        raise DatasetError(
            f"{depth_path}: depth is {depth.shape[1]}x{depth.shape[0]} but colour {color_path.name} is "
            f"{color.shape[1]}x{color.shape[0]}; expected registered images of one size"
        )
