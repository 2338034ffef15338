"""Write a list of frames in each dataset layout, so every reader is tested on known data."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from surfels.camera import Intrinsics, RGBDFrame
from surfels.trajectory import pose_to_tum, write_tum_trajectory


def _write_images(frames, out: Path, color_dir: str, depth_dir: str, scale: float, names) -> tuple[list, list]:
    (out / color_dir).mkdir(parents=True, exist_ok=True)
    (out / depth_dir).mkdir(parents=True, exist_ok=True)
    cpaths, dpaths = [], []
    for f, (cn, dn) in zip(frames, names):
        cv2.imwrite(str(out / color_dir / cn), cv2.cvtColor(f.color, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(out / depth_dir / dn), np.round(f.depth * scale).astype(np.uint16))
        cpaths.append(f"{color_dir}/{cn}")
        dpaths.append(f"{depth_dir}/{dn}")
    return cpaths, dpaths


def camera_json(path: Path, intr: Intrinsics, depth_scale: float) -> None:
    path.write_text(json.dumps({**intr.to_dict(), "depth_scale": depth_scale}))


def write_tum(frames: list[RGBDFrame], intr: Intrinsics, out: Path, *, associations: str | None = "rgb_first",
              depth_time_offset: float = 0.0, with_camera_json: bool = True) -> Path:
    """TUM layout; associations 'rgb_first' (TUM), 'depth_first' (ICL-NUIM) or None (lists only)."""
    names = [(f"{f.timestamp:.6f}.png", f"{f.timestamp + depth_time_offset:.6f}.png") for f in frames]
    cpaths, dpaths = _write_images(frames, out, "rgb", "depth", 5000.0, names)
    ts = [f.timestamp for f in frames]
    (out / "rgb.txt").write_text("# color images\n# timestamp filename\n" + "".join(f"{t:.6f} {p}\n" for t, p in zip(ts, cpaths)))
    (out / "depth.txt").write_text("# depth maps\n# timestamp filename\n" + "".join(
        f"{t + depth_time_offset:.6f} {p}\n" for t, p in zip(ts, dpaths)))
    if associations == "rgb_first":
        (out / "associations.txt").write_text("".join(
            f"{t:.6f} {c} {t + depth_time_offset:.6f} {d}\n" for t, c, d in zip(ts, cpaths, dpaths)))
    elif associations == "depth_first":
        (out / "associations.txt").write_text("".join(
            f"{t + depth_time_offset:.6f} {d} {t:.6f} {c}\n" for t, c, d in zip(ts, cpaths, dpaths)))
    write_tum_trajectory(out / "groundtruth.txt", np.array(ts), np.stack([f.gt_pose for f in frames]))
    if with_camera_json:
        camera_json(out / "camera.json", intr, 5000.0)
    return out


def write_sevenscenes(frames: list[RGBDFrame], out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    for i, f in enumerate(frames):
        stem = f"frame-{i:06d}"
        cv2.imwrite(str(out / f"{stem}.color.png"), cv2.cvtColor(f.color, cv2.COLOR_RGB2BGR))
        raw = np.round(f.depth * 1000.0).astype(np.uint16)
        raw[f.depth == 0] = 65535
        cv2.imwrite(str(out / f"{stem}.depth.png"), raw)
        np.savetxt(out / f"{stem}.pose.txt", f.gt_pose, fmt="%.9f")
    return out


def write_plain(frames: list[RGBDFrame], intr: Intrinsics, out: Path, pose_format: str = "tum") -> Path:
    names = [(f"{i:05d}.png", f"{i:05d}.png") for i in range(len(frames))]
    _write_images(frames, out, "color", "depth", 1000.0, names)
    camera_json(out / "camera.json", intr, 1000.0)
    lines = []
    for f in frames:
        if pose_format == "tum":
            lines.append(f"{f.timestamp:.6f} " + " ".join(f"{x:.9f}" for x in pose_to_tum(f.gt_pose)))
        else:
            lines.append(" ".join(f"{x:.9f}" for x in f.gt_pose.reshape(-1)))
    (out / "poses.txt").write_text("\n".join(lines) + "\n")
    return out
