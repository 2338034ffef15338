"""The plain layout for a user's own camera.

```
FOLDER/color/   colour images (PNG or JPEG), any names; sorted by name
FOLDER/depth/   16-bit depth PNGs, same count and sort order as color/ (same stems recommended)
FOLDER/camera.json   width, height, fx, fy, cx, cy, depth_scale (stored units per metre)
FOLDER/poses.txt     optional: one T_wc per frame, either TUM lines 't tx ty tz qx qy qz qw'
                     or 16 numbers (a row-major 4x4 matrix) per line
```
Timestamps are the poses.txt timestamps when given in TUM form, else frame number / 30 Hz.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from surfels.trajectory import pose_from_tum

from objectfusion.datasets.base import FrameSource
from objectfusion.datasets.errors import DatasetError, read_text_lines

FRAME_RATE_HZ = 30.0
IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg"}


def is_plain(folder: Path) -> bool:
    return (folder / "color").is_dir() and (folder / "depth").is_dir()


def read_pose_lines(path: Path) -> list[tuple[float | None, np.ndarray]]:
    """poses.txt rows as (timestamp or None, T_wc)."""
    out = []
    for lineno, line in enumerate(read_text_lines(path, "pose file (12 or 16 numbers a line)"), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        f = line.split()
        if len(f) not in (8, 16):
            raise DatasetError(
                f"{path}:{lineno}: expected 8 fields 't tx ty tz qx qy qz qw' or 16 numbers of a 4x4 matrix, got {len(f)}"
            )
        try:
            v = np.array([float(x) for x in f])
        except ValueError:
            raise DatasetError(f"{path}:{lineno}: expected numbers, got {line!r}") from None
        out.append((v[0], pose_from_tum(v[1:])) if len(f) == 8 else (None, v.reshape(4, 4)))
    return out


def list_plain_frames(folder: Path) -> list[FrameSource]:
    colors = sorted(p for p in (folder / "color").iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    depths = sorted(p for p in (folder / "depth").iterdir() if p.suffix.lower() == ".png")
    if not colors:
        raise DatasetError(f"{folder / 'color'}: no colour images (.png/.jpg)")
    if len(colors) != len(depths):
        raise DatasetError(f"{folder}: color/ has {len(colors)} images but depth/ has {len(depths)}; expected one depth PNG per colour image")
    poses: list = [(None, None)] * len(colors)
    pose_file = folder / "poses.txt"
    if pose_file.is_file():
        poses = read_pose_lines(pose_file)
        if len(poses) != len(colors):
            raise DatasetError(f"{pose_file}: {len(poses)} poses for {len(colors)} frames; expected one pose line per frame")
    return [
        FrameSource(timestamp=float(t) if t is not None else i / FRAME_RATE_HZ, color_path=c, depth_path=d, gt_pose=T)
        for i, (c, d, (t, T)) in enumerate(zip(colors, depths, poses))
    ]
