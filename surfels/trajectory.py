"""Rigid-transform helpers and TUM trajectory files.

TUM format: one pose a line, ``timestamp tx ty tz qx qy qz qw``, the pose being camera-to-world
(``T_wc``), translation in metres, unit quaternion in Hamilton convention with w last.
Lines starting with '#' and blank lines are comments.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation


def quaternion_to_matrix(q_xyzw: np.ndarray) -> np.ndarray:
    """3x3 rotation from a quaternion (x, y, z, w); the quaternion is normalised first."""
    x, y, z, w = np.asarray(q_xyzw, dtype=np.float64) / np.linalg.norm(q_xyzw)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Quaternion (x, y, z, w) with w >= 0 from a 3x3 rotation (Shepperd's method, stable near 180 degrees)."""
    R = np.asarray(R, dtype=np.float64)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s])
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        q = np.zeros(4)
        q[i] = 0.25 * s
        q[j] = (R[j, i] + R[i, j]) / s
        q[k] = (R[k, i] + R[i, k]) / s
        q[3] = (R[k, j] - R[j, k]) / s
    q /= np.linalg.norm(q)
    return q if q[3] >= 0 else -q


def pose_from_tum(values: np.ndarray) -> np.ndarray:
    """4x4 T_wc from ``tx ty tz qx qy qz qw``."""
    T = np.eye(4)
    T[:3, :3] = quaternion_to_matrix(values[3:7])
    T[:3, 3] = values[:3]
    return T


def pose_to_tum(T: np.ndarray) -> np.ndarray:
    """``tx ty tz qx qy qz qw`` from a 4x4 T_wc."""
    return np.concatenate([T[:3, 3], matrix_to_quaternion(T[:3, :3])])


def rotation_angle_deg(R: np.ndarray) -> float:
    """Angle of a rotation matrix in degrees."""
    c = (np.trace(R) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def scaled_motion(T: np.ndarray, s) -> np.ndarray:
    """The rigid motion ``T`` (4x4) scaled by ``s`` (a number, or an array of them): rotation
    vector and translation multiplied by s, so 0 is no motion and 1 is ``T``. Returns 4x4, or
    (N, 4, 4) for N factors. (Exact on a screw motion's rotation; on its translation to first
    order, which is all a fraction of a frame's motion needs.)"""
    s_arr = np.atleast_1d(np.asarray(s, dtype=np.float64))
    W = np.repeat(np.eye(4)[None], len(s_arr), axis=0)
    W[:, :3, :3] = Rotation.from_rotvec(s_arr[:, None] * Rotation.from_matrix(T[:3, :3]).as_rotvec()[None]).as_matrix()
    W[:, :3, 3] = s_arr[:, None] * np.asarray(T, dtype=np.float64)[:3, 3][None]
    return W[0] if np.ndim(s) == 0 else W


def read_tum_trajectory(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM trajectory file.

    Returns (timestamps (N,) float64 seconds, poses (N, 4, 4) T_wc). Raises ValueError naming the
    file and line when a line does not have 8 numeric fields.
    """
    path = Path(path)
    stamps, poses = [], []
    with open(path) as fh:
        for lineno, line in enumerate(fh, start=1):
            line = line.strip()
            if not line or line.startswith("#"):
                continue
            fields = line.replace(",", " ").split()
            if len(fields) != 8:
                raise ValueError(f"{path}:{lineno}: expected 8 fields 't tx ty tz qx qy qz qw', got {len(fields)}")
            try:
                values = np.array([float(f) for f in fields])
            except ValueError:
                raise ValueError(f"{path}:{lineno}: expected 8 numbers 't tx ty tz qx qy qz qw', got {line!r}") from None
            if not np.all(np.isfinite(values)) or np.linalg.norm(values[4:8]) < 1e-9:
                raise ValueError(f"{path}:{lineno}: pose must be finite with a non-zero quaternion, got {line!r}")
            stamps.append(values[0])
            poses.append(pose_from_tum(values[1:]))
    return np.array(stamps, dtype=np.float64), np.array(poses).reshape(-1, 4, 4)


def format_tum_trajectory(timestamps: np.ndarray, poses: np.ndarray) -> str:
    """TUM trajectory text for (N,) timestamps in seconds and (N, 4, 4) T_wc poses."""
    lines = ["# timestamp tx ty tz qx qy qz qw (T_wc, metres)"]
    for t, T in zip(timestamps, poses):
        v = pose_to_tum(np.asarray(T, dtype=np.float64))
        lines.append(f"{t:.6f} " + " ".join(f"{x:.9f}" for x in v))
    return "\n".join(lines) + "\n"


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` via a temporary file in the same folder and a rename."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())  # the rename must not land before the data (power loss)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_tum_trajectory(path: str | Path, timestamps: np.ndarray, poses: np.ndarray) -> None:
    """Write a TUM trajectory file atomically."""
    atomic_write_text(path, format_tum_trajectory(timestamps, poses))
