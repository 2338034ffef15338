"""Which frames go through the semantic stage (detection, target fusion, labelling).

``every_n``: frame_index % every_n == 0 (the paper's frame-selection study).
``keyframe`` (EnvSLAM's keyframes): a tracked frame is selected when its view differs enough from
the last *processed* frame's: camera translation >= ``keyframe_translation_m``, rotation >=
``keyframe_rotation_deg``, or less than ``keyframe_overlap`` of its depth points falling inside
the last processed frame's image; or when ``keyframe_max_gap`` frames passed (a static camera
still adds evidence now and then). ``every_n`` caps the rate: never two processed frames fewer
than every_n frames apart. A static camera is thus processed once per max_gap frames instead of
once per every_n; a fast-moving one every every_n frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from detection.config import DetectionConfig
from surfels.camera import Intrinsics

OVERLAP_STEP = 8
"""Pixel step of the depth sample the overlap is measured on (80x60 points at 640x480)."""


def view_overlap(depth: np.ndarray, T_wc: np.ndarray, T_wc_ref: np.ndarray, K: Intrinsics) -> float:
    """Fraction (0..1) of the valid depth points of a frame (HxW metres, pose ``T_wc``) that project
    in front of and inside the image of a camera at ``T_wc_ref`` with the same intrinsics; 1 when
    the frame has no valid depth (nothing to compare)."""
    d = depth[::OVERLAP_STEP, ::OVERLAP_STEP]
    v, u = np.nonzero(d > 0)
    if len(v) == 0:
        return 1.0
    z = d[v, u].astype(np.float64)
    u = u * OVERLAP_STEP
    v = v * OVERLAP_STEP
    p_c = np.stack([(u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z], axis=1)
    T = np.linalg.inv(T_wc_ref) @ T_wc  # this camera -> reference camera
    q = p_c @ T[:3, :3].T + T[:3, 3]
    front = q[:, 2] > 1e-6
    zq = np.where(front, q[:, 2], 1.0)
    uq = K.fx * q[:, 0] / zq + K.cx
    vq = K.fy * q[:, 1] / zq + K.cy
    inside = front & (uq >= 0) & (uq <= K.width - 1) & (vq >= 0) & (vq <= K.height - 1)
    return float(inside.mean())


def pose_change(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(translation in metres, rotation in degrees) between two T_wc poses."""
    dT = np.linalg.inv(T_a) @ T_b
    cos = (np.trace(dT[:3, :3]) - 1.0) / 2.0
    return float(np.linalg.norm(dT[:3, 3])), math.degrees(math.acos(max(-1.0, min(1.0, cos))))


@dataclass
class _Processed:
    index: int
    pose: np.ndarray


class FrameSelector:
    """Decides per tracked frame whether the semantic stage should take it; :meth:`accept` records
    the frames it actually took (a selected frame dropped by a busy worker is not recorded, so the
    next frame is considered against the same reference)."""

    def __init__(self, config: DetectionConfig, intrinsics: Intrinsics) -> None:
        if config.selection not in ("every_n", "keyframe"):
            raise ValueError(f"detection.selection must be 'every_n' or 'keyframe', got {config.selection!r}")
        if int(config.every_n) < 1:
            raise ValueError(f"detection.every_n must be >= 1, got {config.every_n}")
        self.config = config
        self.intrinsics = intrinsics
        self._last: Optional[_Processed] = None

    def is_due(self, frame_index: int, T_wc: np.ndarray, depth: np.ndarray) -> bool:
        """Whether frame ``frame_index`` (pose T_wc, depth HxW metres) should be processed."""
        c = self.config
        if c.selection == "every_n":
            return int(frame_index) % c.every_n == 0
        if self._last is None:
            return True
        gap = int(frame_index) - self._last.index
        if gap < c.every_n:
            return False
        if c.keyframe_max_gap > 0 and gap >= c.keyframe_max_gap:
            return True
        dt, dr = pose_change(self._last.pose, T_wc)
        if dt >= c.keyframe_translation_m or dr >= c.keyframe_rotation_deg:
            return True
        return view_overlap(depth, T_wc, self._last.pose, self.intrinsics) < c.keyframe_overlap

    @property
    def last(self) -> Optional[_Processed]:
        """The last frame taken (index, 4x4 T_wc), or None before the first."""
        return self._last

    def accept(self, frame_index: int, T_wc: np.ndarray) -> None:
        """Record that frame ``frame_index`` went to the semantic stage."""
        self._last = _Processed(int(frame_index), np.array(T_wc, dtype=np.float64))
