"""Fast-rotation camera paths: a synthetic path with a fast yaw sweep added (issue 11's
"90 deg/s yaw" case), to measure tracking under rotation faster than the generator's smooth
look-at paths (which hold TrajectoryConfig.max_angular_speed_deg, 30 deg/s by default).

The yaw turns about the world's vertical axis (z up) through the camera centre, so the camera
position of the base path is kept and only the viewing direction swings:
``yaw(t) = amplitude * sin(2 pi t / period)`` with ``period = 2 pi amplitude / peak_rate`` (the
peak angular rate is reached at every zero crossing of the sweep).
"""

from __future__ import annotations

import numpy as np


def yaw_sweep_poses(base_poses: np.ndarray, fps: float, peak_rate_deg_s: float = 90.0,
                    amplitude_deg: float = 30.0) -> np.ndarray:
    """(N, 4, 4) T_wc: ``base_poses`` (N, 4, 4, camera-to-world, world z up) with a sinusoidal
    yaw sweep about world z through each camera centre, peaking at ``peak_rate_deg_s`` (deg/s),
    ``amplitude_deg`` either side. fps: frames per second of the path."""
    base = np.asarray(base_poses, dtype=np.float64)
    if base.ndim != 3 or base.shape[1:] != (4, 4):
        raise ValueError(f"yaw_sweep_poses: base_poses must be (N, 4, 4), got {base.shape}")
    if fps <= 0 or peak_rate_deg_s <= 0 or amplitude_deg <= 0:
        raise ValueError(f"yaw_sweep_poses: fps, peak_rate_deg_s and amplitude_deg must be > 0, "
                         f"got {fps}, {peak_rate_deg_s}, {amplitude_deg}")
    period = 2.0 * np.pi * amplitude_deg / peak_rate_deg_s
    t = np.arange(len(base)) / fps
    yaw = np.radians(amplitude_deg) * np.sin(2.0 * np.pi * t / period)
    c, s = np.cos(yaw), np.sin(yaw)
    Rz = np.zeros((len(base), 3, 3))
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = c, -s, s, c, 1.0
    out = base.copy()
    out[:, :3, :3] = Rz @ base[:, :3, :3]
    return out
