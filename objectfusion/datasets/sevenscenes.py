"""Microsoft 7-Scenes layout: ``frame-XXXXXX.color.png``, ``.depth.png`` (millimetres, 65535 = none)
and ``.pose.txt`` (a 4x4 camera-to-world matrix, four rows of four numbers) in one sequence folder.

7-Scenes' depth is not registered to its colour camera; frames are used as stored, which is the
common practice for this dataset. Timestamps are frame number / 30 Hz.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from objectfusion.datasets.base import FrameSource
from objectfusion.datasets.errors import DatasetError

FRAME_RATE_HZ = 30.0
DEPTH_SCALE = 1000.0
INVALID_DEPTH = 65535


def is_sevenscenes(folder: Path) -> bool:
    return any(folder.glob("frame-*.color.png"))


def read_pose_matrix(path: Path) -> np.ndarray:
    """A 4x4 pose from a text file of 4 rows x 4 numbers; errors name the file and line."""
    try:
        lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read pose file ({exc.strerror})") from None
    if len(lines) != 4:
        raise DatasetError(f"{path}: expected 4 lines of 4 numbers (a 4x4 matrix), got {len(lines)} lines")
    rows = []
    for lineno, ln in enumerate(lines, start=1):
        f = ln.split()
        if len(f) != 4:
            raise DatasetError(f"{path}:{lineno}: expected 4 numbers, got {len(f)}")
        try:
            rows.append([float(x) for x in f])
        except ValueError:
            raise DatasetError(f"{path}:{lineno}: expected numbers, got {ln!r}") from None
    return np.array(rows)


def list_sevenscenes_frames(folder: Path) -> list[FrameSource]:
    colors = sorted(folder.glob("frame-*.color.png"))
    if not colors:
        raise DatasetError(f"{folder}: no frame-XXXXXX.color.png files")
    out = []
    for c in colors:
        stem = c.name[: -len(".color.png")]
        number = int(stem.split("-")[1])
        pose_path = folder / f"{stem}.pose.txt"
        pose = read_pose_matrix(pose_path) if pose_path.is_file() else None
        out.append(FrameSource(timestamp=number / FRAME_RATE_HZ, color_path=c,
                               depth_path=folder / f"{stem}.depth.png", gt_pose=pose))
    return out
