"""TUM RGB-D layout (also ICL-NUIM's TUM-compatible release).

Files: ``rgb.txt`` and ``depth.txt`` ("timestamp path" lines), optional ``associations.txt``,
optional ``groundtruth.txt`` (TUM trajectory), 16-bit depth PNGs scaled by 5000 per metre.

- Associations: TUM writes ``t rgb/x.png t depth/x.png``; ICL-NUIM releases write depth first
  (``t depth/x.png t rgb/x.png``). Which column is which is decided from the paths, never from
  the column position.
- Without associations.txt, colour and depth are paired by nearest timestamp within 20 ms, each
  depth image used at most once (the rule of the benchmark's associate.py).
- A frame's timestamp is its depth image's or its colour image's (``DatasetConfig.timestamp``;
  depth by default); both images' own stamps travel with it (``FrameSource.color_timestamp`` /
  ``depth_timestamp``), so the tracker can allow for the gap between them.
- Ground truth: the pose at a frame's timestamp is interpolated between the bracketing
  samples (translation linearly, rotation by slerp) when both lie within ``max_gap`` seconds of
  each other, else the nearest sample within 20 ms is taken, else the frame has none. ICL-NUIM's
  ground-truth timestamps are frame indices, which its association timestamps match.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from surfels.trajectory import matrix_to_quaternion, quaternion_to_matrix, read_tum_trajectory

from objectfusion.datasets.base import FrameSource
from objectfusion.datasets.errors import DatasetError, read_text_lines

MAX_ASSOCIATION_DT = 0.02


def read_list_file(path: Path) -> tuple[np.ndarray, list[str]]:
    """Parse a TUM list file: (timestamps, relative paths). Errors name the file and line."""
    if not path.is_file():
        raise DatasetError(f"{path}: list file not found")
    stamps, files = [], []
    for lineno, line in enumerate(read_text_lines(path, "TUM list file ('timestamp filename' lines)"), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.split()
        if len(fields) < 2:
            raise DatasetError(f"{path}:{lineno}: expected 'timestamp filename', got {line!r}")
        try:
            stamps.append(float(fields[0]))
        except ValueError:
            raise DatasetError(f"{path}:{lineno}: timestamp {fields[0]!r} is not a number") from None
        files.append(fields[1])
    if not files:
        raise DatasetError(f"{path}: no entries (expected lines 'timestamp filename')")
    return np.array(stamps), files


def _is_depth_path(p: str) -> bool:
    return "depth" in Path(p).parts[0].lower() if len(Path(p).parts) > 1 else "depth" in p.lower()


def read_associations(path: Path) -> list[tuple[float, str, float, str]]:
    """Parse associations.txt into (t_rgb, rgb_path, t_depth, depth_path), whatever the column order."""
    rows = []
    for lineno, line in enumerate(read_text_lines(path, "associations file ('t rgb t depth' lines)"), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        f = line.split()
        if len(f) < 4:
            raise DatasetError(f"{path}:{lineno}: expected 't path t path' (4 fields), got {len(f)}")
        try:
            t1, t2 = float(f[0]), float(f[2])
        except ValueError:
            raise DatasetError(f"{path}:{lineno}: timestamps must be numbers, got {f[0]!r} and {f[2]!r}") from None
        first_depth, second_depth = _is_depth_path(f[1]), _is_depth_path(f[3])
        if first_depth and not second_depth:
            rows.append((t2, f[3], t1, f[1]))
        elif second_depth and not first_depth:
            rows.append((t1, f[1], t2, f[3]))
        else:
            raise DatasetError(
                f"{path}:{lineno}: cannot tell the colour from the depth path in {f[1]!r} and {f[3]!r} "
                "(expected one path under a folder named like 'depth')"
            )
    if not rows:
        raise DatasetError(f"{path}: no entries (expected lines 't rgb/x.png t depth/x.png')")
    return rows


def associate_by_time(t_a: np.ndarray, t_b: np.ndarray, max_dt: float = MAX_ASSOCIATION_DT) -> list[tuple[int, int]]:
    """One-to-one pairs (i, j) with |t_a[i] - t_b[j]| <= max_dt, closest pairs first."""
    order = np.argsort(t_b)
    tb = t_b[order]
    pos = np.clip(np.searchsorted(tb, t_a), 1, max(len(tb) - 1, 1))
    cand = []
    for offset in (-1, 0):
        j = np.clip(pos + offset, 0, len(tb) - 1)
        cand.append((np.abs(tb[j] - t_a), j))
    dt = np.minimum(cand[0][0], cand[1][0])
    j = np.where(cand[0][0] <= cand[1][0], cand[0][1], cand[1][1])
    pairs, used = [], set()
    for i in np.argsort(dt, kind="stable"):
        if dt[i] <= max_dt and j[i] not in used:
            used.add(int(j[i]))
            pairs.append((int(i), int(order[j[i]])))
    return sorted(pairs)


def _slerp(q0: np.ndarray, q1: np.ndarray, w: float) -> np.ndarray:
    d = float(np.dot(q0, q1))
    if d < 0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + w * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(d)
    return (np.sin((1 - w) * theta) * q0 + np.sin(w * theta) * q1) / np.sin(theta)


def poses_at(stamps: np.ndarray, gt_t: np.ndarray, gt_T: np.ndarray, max_gap: float = 0.1,
             max_dt: float = MAX_ASSOCIATION_DT) -> list[np.ndarray | None]:
    """Ground-truth pose at each timestamp: interpolated, else nearest within max_dt, else None."""
    out: list[np.ndarray | None] = []
    if len(gt_t) == 0:
        return [None] * len(stamps)
    order = np.argsort(gt_t)
    gt_t, gt_T = gt_t[order], gt_T[order]
    for t in stamps:
        k = int(np.searchsorted(gt_t, t))
        if k < len(gt_t) and abs(gt_t[k] - t) < 1e-9:
            out.append(gt_T[k].copy())
            continue
        if 0 < k < len(gt_t) and gt_t[k] - gt_t[k - 1] <= max_gap:
            w = (t - gt_t[k - 1]) / (gt_t[k] - gt_t[k - 1])
            T = np.eye(4)
            T[:3, 3] = (1 - w) * gt_T[k - 1][:3, 3] + w * gt_T[k][:3, 3]
            q = _slerp(matrix_to_quaternion(gt_T[k - 1][:3, :3]), matrix_to_quaternion(gt_T[k][:3, :3]), w)
            T[:3, :3] = quaternion_to_matrix(q)
            out.append(T)
            continue
        near = [n for n in (k - 1, k) if 0 <= n < len(gt_t)]
        best = min(near, key=lambda n: abs(gt_t[n] - t))
        out.append(gt_T[best].copy() if abs(gt_t[best] - t) <= max_dt else None)
    return out


def list_tum_frames(folder: Path, stamp: str = "depth") -> list[FrameSource]:
    """All frames of a TUM-layout folder, in time order, with ground truth where available.

    stamp: "depth" or "color", which image's timestamp is the frame's (see DatasetConfig.timestamp).
    """
    if stamp not in ("depth", "color"):
        raise ValueError(f"list_tum_frames: stamp must be 'depth' or 'color', got {stamp!r}")
    assoc = folder / "associations.txt"
    if assoc.is_file():
        rows = read_associations(assoc)
    else:
        t_rgb, rgb = read_list_file(folder / "rgb.txt")
        t_dep, dep = read_list_file(folder / "depth.txt")
        pairs = associate_by_time(t_rgb, t_dep)
        if not pairs:
            raise DatasetError(
                f"{folder}: no colour/depth pairs within {MAX_ASSOCIATION_DT * 1000:.0f} ms between rgb.txt and depth.txt"
            )
        rows = [(t_rgb[i], rgb[i], t_dep[j], dep[j]) for i, j in pairs]
    col = 2 if stamp == "depth" else 0
    rows.sort(key=lambda r: r[col])
    stamps = np.array([r[col] for r in rows])
    gt_path = folder / "groundtruth.txt"
    if gt_path.is_file():
        try:
            gt_t, gt_T = read_tum_trajectory(gt_path)
        except (ValueError, OSError) as exc:
            msg = str(exc)
            raise DatasetError(msg if str(gt_path) in msg else f"{gt_path}: expected a TUM trajectory "
                               f"'t tx ty tz qx qy qz qw' as UTF-8 text ({msg})") from None
        poses = poses_at(stamps, gt_t, gt_T)
    else:
        poses = [None] * len(rows)
    return [
        FrameSource(timestamp=float(r[col]), color_path=folder / r[1], depth_path=folder / r[3], gt_pose=p,
                    color_timestamp=float(r[0]), depth_timestamp=float(r[2]))
        for r, p in zip(rows, poses)
    ]


def associations_are_depth_first(folder: Path) -> bool:
    """True when associations.txt lists the depth path first (ICL-NUIM's releases)."""
    assoc = folder / "associations.txt"
    if not assoc.is_file():
        return False
    for line in read_text_lines(assoc, "associations file ('t rgb t depth' lines)"):
        f = line.split()
        if len(f) >= 4 and not line.startswith("#"):
            return _is_depth_path(f[1]) and not _is_depth_path(f[3])
    return False
