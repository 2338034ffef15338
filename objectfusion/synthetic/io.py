"""Writing synthetic sequences to disk (TUM layout plus label folders) and reading the labels back.

Layout of OUT (fixed; the dataset readers and the simulated detector rely on it):
    rgb/000000.png              RGB 8-bit PNG
    depth/000000.png            uint16 PNG, depth_m * 5000 (0 = missing)
    rgb.txt, depth.txt          TUM lists: '# ...' header lines, then 'timestamp rgb/000000.png'
    associations.txt            'timestamp rgb/000000.png timestamp depth/000000.png'
    groundtruth.txt             TUM trajectory, T_wc
    camera.json                 {"width", "height", "fx", "fy", "cx", "cy", "depth_scale": 5000.0}
    labels/class/000000.png     uint8, class_id + 1 (0 = background)
    labels/instance/000000.png  uint16, instance id (0 = none)
    gt/boxes.jsonl              one JSON line per frame: {"index", "timestamp", "boxes": [...]}
    gt/object_poses.txt         moving objects only: 'timestamp instance_id tx ty tz qx qy qz qw' (T_wo)
    scene.json                  preset, seed, frames, noise, intrinsics, objects
    meshes/<class>_<id>.ply     object meshes, world frame (a moving one at frame 0)
Timestamps are index / fps seconds; file names use the 6-digit index.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from surfels.trajectory import atomic_write_text, pose_to_tum, write_tum_trajectory
from objectfusion.synthetic.scene import SceneObject

DEPTH_SCALE = 5000.0  # PNG units per metre (TUM convention)
_PNG = [cv2.IMWRITE_PNG_COMPRESSION, 1]  # fast compression; files are a little larger


def frame_name(index: int) -> str:
    return f"{index:06d}.png"


def depth_to_png16(depth: np.ndarray) -> np.ndarray:
    """float32 metres -> uint16 in 1/5000 m (rounded; 0 stays 0; values above 13.1 m clip)."""
    return np.clip(np.round(depth.astype(np.float64) * DEPTH_SCALE), 0, 65535).astype(np.uint16)


def _imwrite(path: Path, image: np.ndarray) -> None:
    if not cv2.imwrite(str(path), image, _PNG):
        raise OSError(f"could not write image {path}")


def write_sequence(seq, out_dir: str | Path, progress: bool = False) -> Path:
    """Render every frame of ``seq`` (a SyntheticSequence) and write the layout above; returns OUT.

    Frames are rendered one at a time (memory stays at one frame). The list files, trajectory and
    scene description are written atomically once all images are on disk.
    """
    out = Path(out_dir)
    for sub in ("rgb", "depth", "labels/class", "labels/instance", "gt", "meshes"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    frames = iter(seq)
    if progress:
        from tqdm import tqdm

        frames = tqdm(frames, total=len(seq), desc=f"synth {seq.preset.name}", unit="frame")
    box_lines, stamps, object_pose_lines = [], [], []
    for frame in frames:
        name = frame_name(frame.index)
        _imwrite(out / "rgb" / name, cv2.cvtColor(frame.color, cv2.COLOR_RGB2BGR))
        _imwrite(out / "depth" / name, depth_to_png16(frame.depth))
        _imwrite(out / "labels" / "class" / name, frame.extras["class_mask"])
        _imwrite(out / "labels" / "instance" / name, frame.extras["instance_mask"])
        box_lines.append(json.dumps({"index": frame.index, "timestamp": frame.timestamp, "boxes": frame.extras["boxes"]}))
        stamps.append(frame.timestamp)
        for iid, T in sorted(frame.extras.get("object_poses", {}).items()):
            object_pose_lines.append(f"{frame.timestamp:.6f} {iid} " + " ".join(f"{x:.9f}" for x in pose_to_tum(T)))
    names = [frame_name(i) for i in range(len(stamps))]
    header = f"# objectfusion synthetic preset={seq.preset.name} seed={seq.seed} noise={seq.noise}\n# timestamp filename\n"
    atomic_write_text(out / "rgb.txt", header + "".join(f"{t:.6f} rgb/{n}\n" for t, n in zip(stamps, names)))
    atomic_write_text(out / "depth.txt", header + "".join(f"{t:.6f} depth/{n}\n" for t, n in zip(stamps, names)))
    atomic_write_text(out / "associations.txt", "".join(f"{t:.6f} rgb/{n} {t:.6f} depth/{n}\n" for t, n in zip(stamps, names)))
    write_tum_trajectory(out / "groundtruth.txt", np.asarray(stamps), seq.poses[: len(stamps)])
    K = seq.intrinsics
    camera = {"width": K.width, "height": K.height, "fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy, "depth_scale": DEPTH_SCALE}
    atomic_write_text(out / "camera.json", json.dumps(camera, indent=2) + "\n")
    atomic_write_text(out / "gt" / "boxes.jsonl", "\n".join(box_lines) + "\n")
    if object_pose_lines:
        atomic_write_text(out / "gt" / "object_poses.txt",
                          "# timestamp instance_id tx ty tz qx qy qz qw (T_wo, metres)\n" + "\n".join(object_pose_lines) + "\n")
    import open3d as o3d

    for obj in seq.objects:
        path = out / "meshes" / f"{obj.class_name.replace(' ', '_')}_{obj.instance_id}.ply"
        if not o3d.io.write_triangle_mesh(str(path), seq.object_mesh(obj.instance_id)):
            raise OSError(f"could not write mesh {path}")
    atomic_write_text(out / "scene.json", json.dumps(seq.scene_dict(), indent=2) + "\n")
    return out


class GroundTruthLabels:
    """Ground-truth labels of a sequence written by ``write_sequence``.

    ``class_mask(i)`` HxW uint8 (class_id + 1), ``instance_mask(i)`` HxW uint16, ``boxes(i)`` list of
    box dicts, ``objects`` list of SceneObject, ``timestamps`` (N,) seconds, ``len(gt)`` frames,
    ``object_poses(instance_id)`` -> (timestamps, (N, 4, 4) T_wo) of a moving object.
    """

    def __init__(self, root: str | Path):
        self.root = Path(root)
        scene_path = self.root / "scene.json"
        boxes_path = self.root / "gt" / "boxes.jsonl"
        for p in (scene_path, boxes_path):
            if not p.is_file():
                raise FileNotFoundError(f"{p}: missing; not a sequence written by objectfusion synthetic write_sequence")
        try:
            self.scene = json.loads(scene_path.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{scene_path}: not valid JSON ({e})") from None
        if self.scene.get("format") != "objectfusion-synthetic":
            raise ValueError(f"{scene_path}: field 'format' must be 'objectfusion-synthetic', got {self.scene.get('format')!r}")
        self.objects = [SceneObject.from_dict(d, str(scene_path)) for d in self.scene.get("objects", [])]
        self._boxes: list[list[dict]] = []
        stamps = []
        for lineno, line in enumerate(boxes_path.read_text().splitlines(), start=1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
                index, t, boxes = int(rec["index"]), float(rec["timestamp"]), list(rec["boxes"])
            except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
                raise ValueError(f"{boxes_path}:{lineno}: expected {{'index', 'timestamp', 'boxes'}} ({e})") from None
            if index != len(self._boxes):
                raise ValueError(f"{boxes_path}:{lineno}: expected frame index {len(self._boxes)}, got {index}")
            self._boxes.append(boxes)
            stamps.append(t)
        self.timestamps = np.asarray(stamps, dtype=np.float64)

    def __len__(self) -> int:
        return len(self._boxes)

    def _check(self, index: int) -> int:
        if not 0 <= int(index) < len(self):
            raise IndexError(f"{self.root}: frame index {index} out of range 0..{len(self) - 1}")
        return int(index)

    def _read(self, sub: str, index: int, dtype) -> np.ndarray:
        path = self.root / "labels" / sub / frame_name(self._check(index))
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise FileNotFoundError(f"{path}: missing or unreadable label image")
        if image.ndim != 2 or image.dtype != dtype:
            raise ValueError(f"{path}: expected a single-channel {np.dtype(dtype).name} PNG, got {image.dtype} shape {image.shape}")
        return image

    def class_mask(self, index: int) -> np.ndarray:
        """HxW uint8 class_id + 1 (0 = background) of frame ``index``."""
        return self._read("class", index, np.uint8)

    def instance_mask(self, index: int) -> np.ndarray:
        """HxW uint16 instance id (0 = none) of frame ``index``."""
        return self._read("instance", index, np.uint16)

    def boxes(self, index: int) -> list[dict]:
        """Ground-truth boxes of frame ``index`` (dicts as in gt/boxes.jsonl)."""
        return [dict(b) for b in self._boxes[self._check(index)]]

    def object_poses(self, instance_id: int) -> tuple[np.ndarray, np.ndarray]:
        """(timestamps (N,), poses (N, 4, 4) T_wo) of a moving object from gt/object_poses.txt."""
        from surfels.trajectory import pose_from_tum

        path = self.root / "gt" / "object_poses.txt"
        if not path.is_file():
            raise FileNotFoundError(f"{path}: missing; the sequence has no moving objects")
        stamps, poses = [], []
        for lineno, line in enumerate(path.read_text().splitlines(), start=1):
            if not line.strip() or line.startswith("#"):
                continue
            f = line.split()
            if len(f) != 9:
                raise ValueError(f"{path}:{lineno}: expected 9 fields 't id tx ty tz qx qy qz qw', got {len(f)}")
            if int(f[1]) == instance_id:
                stamps.append(float(f[0]))
                poses.append(pose_from_tum(np.array([float(x) for x in f[2:]])))
        return np.asarray(stamps), np.asarray(poses).reshape(-1, 4, 4)
