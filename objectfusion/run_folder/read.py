"""Read a run folder (layout in :mod:`objectfusion.run_folder.layout`).

Every reader raises :class:`RunFolderError` naming the missing or malformed file. Nothing here
writes; viewer, export and eval read through this module only.
"""

from __future__ import annotations

import json
import logging
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Optional

import numpy as np

from detection.types import Detection

from objectfusion.run_folder.layout import (
    DETECTIONS_FILE, MAP_FILE, OBJECTS_FILE, RUN_MARKERS, SEGMENTATION_DIR, SEMANTIC_CLASS_CHANNEL,
    SEMANTIC_INSTANCE_CHANNEL, SUMMARY_FILE, THUMBNAILS_DIR, TRAJECTORY_FILE,
)


log = logging.getLogger(__name__)

_FRAME_PNG = re.compile(r"^(\d+)\.png$")
_FRAME_JPG = re.compile(r"^(\d+)\.(jpg|jpeg|png)$")


class RunFolderError(Exception):
    """A run folder is missing a file or holds a malformed one (the message names it)."""


@dataclass
class OrientedBox:
    """An oriented 3D box in the world frame: centre (3,) m, full side lengths extent (3,) m, and
    rotation (3, 3) whose columns are the box axes in world coordinates."""

    center: np.ndarray
    extent: np.ndarray
    rotation: np.ndarray

    def corners(self) -> np.ndarray:
        """(8, 3) world-frame corners; corner k has local signs ((k>>0)&1, (k>>1)&1, (k>>2)&1)."""
        signs = np.array([[(k >> 0) & 1, (k >> 1) & 1, (k >> 2) & 1] for k in range(8)], dtype=np.float64) * 2 - 1
        return self.center + (signs * (self.extent / 2.0)) @ self.rotation.T


@dataclass
class ObjectRecord:
    """One labelled object of the map (a row of objects.json). Positions are world frame, metres."""

    id: int
    class_name: str
    class_id: int
    score: float
    n_surfels: int
    center: np.ndarray
    aabb_min: np.ndarray
    aabb_max: np.ndarray
    obb: Optional[OrientedBox] = None
    extras: dict = field(default_factory=dict)

    @property
    def name(self) -> str:
        """``<class>_<id>`` with non-alphanumerics of the class replaced by ``_`` (e.g. ``dining_table_3``)."""
        return object_name(self.class_name, self.id)

    def box(self) -> OrientedBox:
        """The oriented box, or the axis-aligned one when objects.json has no ``obb``."""
        if self.obb is not None:
            return self.obb
        return OrientedBox((self.aabb_min + self.aabb_max) / 2.0, self.aabb_max - self.aabb_min, np.eye(3))

    def to_dict(self) -> dict:
        d = {
            "id": self.id, "class_name": self.class_name, "class_id": self.class_id, "score": self.score,
            "n_surfels": self.n_surfels, "center": self.center.tolist(),
            "aabb_min": self.aabb_min.tolist(), "aabb_max": self.aabb_max.tolist(),
        }
        if self.obb is not None:
            d["obb"] = {"center": self.obb.center.tolist(), "extent": self.obb.extent.tolist(),
                        "rotation": self.obb.rotation.tolist()}
        d.update(self.extras)
        return d


def object_name(class_name: str, object_id: int) -> str:
    """Scene / file name of an object: ``<class>_<id>``, class made filename-safe."""
    safe = re.sub(r"[^0-9A-Za-z]+", "_", class_name).strip("_") or "object"
    return f"{safe}_{int(object_id)}"


@dataclass
class FusedDetection:
    """A fused 2D box of a frame (the target map's output) with the target (object) id it belongs to."""

    detection: Detection
    target_id: int


def as_fused_detection(box: Any) -> FusedDetection:
    """A :class:`FusedDetection` from what the pipeline holds: a FusedDetection, a target-map box
    (``objectfusion.targets.boxes.Box``: ``label``, ``target_id``), a ``Detection`` with
    ``extras["target_id"]``, or a detections.jsonl dict."""
    if isinstance(box, FusedDetection):
        return box
    if isinstance(box, dict):
        return FusedDetection(_detection(box, "fused box"), int(box.get("target_id", 0)))
    if isinstance(box, Detection):
        return FusedDetection(box, int(box.extras.get("target_id", 0)))
    if hasattr(box, "label") and hasattr(box, "target_id"):
        det = Detection(float(box.x_left), float(box.y_top), float(box.width), float(box.height),
                        str(box.label), int(getattr(box, "class_id", -1)), float(box.score))
        return FusedDetection(det, int(box.target_id))
    raise TypeError(f"not a fused box: {type(box).__name__} (expected FusedDetection, Box, Detection or dict)")


@dataclass
class FrameDetections:
    """One line of detections.jsonl: the detector's raw boxes and the fused boxes of a processed frame."""

    frame: int
    timestamp: float
    raw: list[Detection]
    fused: list[FusedDetection]


@dataclass
class SurfelArrays:
    """The surfel map as numpy arrays (what viewer and export need). World frame, metres.

    position, normal (N, 3) float32; color (N, 3) float32 RGB in [0, 1]; radius, confidence (N,)
    float32; semantic_class (N,) int32 (-1 = none) and semantic_instance (N,) int32 (0 = none), or
    None for a geometry-only map.
    """

    position: np.ndarray
    normal: np.ndarray
    color: np.ndarray
    radius: np.ndarray
    confidence: np.ndarray
    semantic_class: Optional[np.ndarray] = None
    semantic_instance: Optional[np.ndarray] = None

    def __len__(self) -> int:
        return int(self.position.shape[0])

    @property
    def labelled(self) -> bool:
        return self.semantic_class is not None and self.semantic_instance is not None

    @classmethod
    def from_map(cls, surfel_map: Any, segmentation: Any = None) -> "SurfelArrays":
        """Copy the live rows of a ``surfels.map.SurfelMap`` (any device) into numpy arrays.

        Labels come from the ``semantic_class`` / ``semantic_instance`` channels; a map that has
        only the labeller's working channels (``label_top``, ``label_instance``, ... of
        ``objectfusion.labelling``, e.g. live during a run) gets them through the labeller's own
        per-surfel decision (``surfel_classes`` with ``segmentation``, a SegmentationConfig, or its
        defaults).
        """

        def np_(t):
            return t.detach().cpu().numpy().copy()

        sem_c = sem_i = None
        if surfel_map.has_channel(SEMANTIC_CLASS_CHANNEL):
            sem_c = np_(surfel_map.channel(SEMANTIC_CLASS_CHANNEL)).reshape(-1).astype(np.int32)
        if surfel_map.has_channel(SEMANTIC_INSTANCE_CHANNEL):
            sem_i = np_(surfel_map.channel(SEMANTIC_INSTANCE_CHANNEL)).reshape(-1).astype(np.int32)
        if sem_c is None and sem_i is None and _has_label_channels(surfel_map):
            sem_c, sem_i = _labeller_labels(surfel_map, segmentation)
        if (sem_c is None) != (sem_i is None):
            # Half a labelling is as good as none for display and export; keep what exists.
            n = len(surfel_map)
            sem_c = np.full(n, -1, np.int32) if sem_c is None else sem_c
            sem_i = np.zeros(n, np.int32) if sem_i is None else sem_i
        return cls(
            position=np_(surfel_map.position).astype(np.float32),
            normal=np_(surfel_map.normal).astype(np.float32),
            color=np_(surfel_map.color).astype(np.float32),
            radius=np_(surfel_map.radius).astype(np.float32),
            confidence=np_(surfel_map.confidence).astype(np.float32),
            semantic_class=sem_c,
            semantic_instance=sem_i,
        )

    def subset(self, index: np.ndarray) -> "SurfelArrays":
        """Rows ``index`` (int array or bool mask) of every field."""
        pick = lambda a: None if a is None else a[index]  # noqa: E731
        return SurfelArrays(pick(self.position), pick(self.normal), pick(self.color), pick(self.radius),
                            pick(self.confidence), pick(self.semantic_class), pick(self.semantic_instance))


def _has_label_channels(surfel_map: Any) -> bool:
    from objectfusion.labelling.map_channels import LABEL_CHANNELS

    return all(surfel_map.has_channel(name) for name in LABEL_CHANNELS)


def _labeller_labels(surfel_map: Any, segmentation: Any) -> tuple[np.ndarray, np.ndarray]:
    """(class (N,) int32, -1 = none; instance (N,) int32, 0 = none) from the labeller's channels."""
    import torch

    from objectfusion.labelling.config import SegmentationConfig
    from objectfusion.labelling.map_channels import label_state
    from objectfusion.labelling.segmentation import surfel_classes

    state = label_state(surfel_map)
    rows = torch.arange(len(surfel_map), device=state.top.device)
    cls1, inst = surfel_classes(state, rows, segmentation or SegmentationConfig())
    return (cls1.cpu().numpy().astype(np.int32) - 1), inst.cpu().numpy().astype(np.int32).reshape(-1)


def _vec3(value: Any, where: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise RunFolderError(f"{where}: expected 3 finite numbers, got {value!r}")
    return arr


def parse_object(d: dict, where: str) -> ObjectRecord:
    """An :class:`ObjectRecord` from one objects.json entry (``where`` names it in errors)."""
    if not isinstance(d, dict):
        raise RunFolderError(f"{where}: expected an object, got {type(d).__name__}")
    try:
        return _parse_object(d, where)
    except (TypeError, ValueError, AttributeError, OverflowError) as exc:
        raise RunFolderError(f"{where}: expected integer id and class_id, a class_name, numbers for score and "
                             f"n_surfels ({exc})") from None


def _parse_object(d: dict, where: str) -> ObjectRecord:
    for key in ("id", "class_name", "class_id"):
        if key not in d:
            raise RunFolderError(f"{where}: missing field {key!r}")
    center = _vec3(d.get("center", [0, 0, 0]), f"{where}.center")
    aabb_min = _vec3(d.get("aabb_min", center), f"{where}.aabb_min")
    aabb_max = _vec3(d.get("aabb_max", center), f"{where}.aabb_max")
    obb = None
    if d.get("obb") is not None:
        o = d["obb"]
        try:
            rot = np.asarray(o["rotation"], dtype=np.float64)
        except (KeyError, TypeError, ValueError):
            raise RunFolderError(f"{where}.obb: expected center, extent and a 3x3 rotation") from None
        if rot.shape != (3, 3):
            raise RunFolderError(f"{where}.obb.rotation: expected 3x3, got shape {rot.shape}")
        obb = OrientedBox(_vec3(o.get("center"), f"{where}.obb.center"), _vec3(o.get("extent"), f"{where}.obb.extent"), rot)
    known = {"id", "class_name", "class_id", "score", "n_surfels", "center", "aabb_min", "aabb_max", "obb"}
    return ObjectRecord(
        id=int(d["id"]), class_name=str(d["class_name"]), class_id=int(d["class_id"]),
        score=float(d.get("score", 0.0)), n_surfels=int(d.get("n_surfels", 0)),
        center=center, aabb_min=aabb_min, aabb_max=aabb_max, obb=obb,
        extras={k: v for k, v in d.items() if k not in known},
    )


def _detection(d: dict, where: str) -> Detection:
    try:
        det = Detection(float(d["x_left"]), float(d["y_top"]), float(d["width"]), float(d["height"]),
                        str(d["class_name"]), int(d["class_id"]), float(d.get("score", 0.0)))
    except (KeyError, TypeError, ValueError, AttributeError, OverflowError) as exc:
        raise RunFolderError(f"{where}: expected x_left, y_top, width, height, class_name, class_id, score ({exc})") from None
    if not np.isfinite([det.x_left, det.y_top, det.width, det.height, det.score]).all():
        raise RunFolderError(f"{where}: box and score must be finite numbers")
    return det


def _read_text(path: Path, what: str) -> str:
    """A run-folder file as UTF-8 text; unreadable or not UTF-8 is a RunFolderError naming it."""
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise RunFolderError(f"{path}: damaged, expected UTF-8 {what} (byte 0x{exc.object[exc.start]:02x} "
                             f"at offset {exc.start})") from None
    except OSError as exc:
        raise RunFolderError(f"{path}: cannot read {what} ({exc.strerror or exc})") from None


def _read_json(path: Path, what: str) -> Any:
    try:
        return json.loads(_read_text(path, what))
    except json.JSONDecodeError as exc:
        raise RunFolderError(f"{path}: damaged, not valid JSON ({exc})") from None
    except RecursionError:
        raise RunFolderError(f"{path}: damaged, JSON nested too deeply") from None


def _frame_files(folder: Path, pattern: re.Pattern) -> dict[int, Path]:
    if not folder.is_dir():
        return {}
    out = {}
    for p in folder.iterdir():
        m = pattern.match(p.name)
        if m:
            out[int(m.group(1))] = p
    return dict(sorted(out.items()))


class RunFolder:
    """Typed access to a run folder (see the module docstring for the layout)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_dir():
            raise RunFolderError(f"run folder {self.path} does not exist or is not a folder")
        if not any((self.path / m).exists() for m in RUN_MARKERS):
            raise RunFolderError(
                f"{self.path} is not a run folder (it has none of {', '.join(RUN_MARKERS)}); "
                f"write one with `objectfusion run DATASET --out {self.path}`")

    def file(self, name: str) -> Path:
        return self.path / name

    def has(self, name: str) -> bool:
        return (self.path / name).exists()

    def _require(self, name: str, what: str) -> Path:
        p = self.path / name
        if not p.is_file():
            raise RunFolderError(f"run folder {self.path}: missing {name} ({what})")
        return p

    # ------------------------------------------------------------------ files

    def trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """(timestamps (N,) s, poses (N, 4, 4) T_wc) of the processed frames, from trajectory.txt."""
        from surfels.trajectory import read_tum_trajectory

        p = self._require(TRAJECTORY_FILE, "TUM trajectory 't tx ty tz qx qy qz qw'")
        _read_text(p, "TUM trajectory")  # readable UTF-8 text, or an error naming the file
        try:
            return read_tum_trajectory(p)
        except (ValueError, OSError) as exc:
            msg = str(exc)
            raise RunFolderError(msg if str(p) in msg else f"{p}: {msg}") from None

    def summary(self) -> dict:
        """summary.json as a dict ({} when absent)."""
        p = self.path / SUMMARY_FILE
        if not p.is_file():
            return {}
        data = _read_json(p, "JSON summary")
        if not isinstance(data, dict):
            raise RunFolderError(f"{p}: damaged, expected a JSON object, got {type(data).__name__}")
        return data

    def load_map(self, device: str = "cpu") -> Any:
        """The surfel map (``surfels.map.SurfelMap``) from map.surfels, via ``surfels.map_io``."""
        from surfels.map_io import load_map

        p = self._require(MAP_FILE, "surfel map written by surfels.map_io.save_map")
        try:
            return load_map(p, device=device)
        except ValueError as exc:  # surfels.map_io.MapFormatError and malformed archives
            raise RunFolderError(f"{p}: not a readable surfel map ({exc})") from None

    def load_surfels(self) -> SurfelArrays:
        """The map as numpy :class:`SurfelArrays` (labels included when the map has them)."""
        return SurfelArrays.from_map(self.load_map())

    def objects(self) -> list[ObjectRecord]:
        """The objects of objects.json ([] when the run has no objects.json: a geometry-only run)."""
        p = self.path / OBJECTS_FILE
        if not p.is_file():
            return []
        data = _read_json(p, "JSON object list")
        if not isinstance(data, dict) or not isinstance(data.get("objects"), list):
            raise RunFolderError(f"{p}: expected {{\"objects\": [...]}}")
        return [parse_object(o, f"{p}: objects[{k}]") for k, o in enumerate(data["objects"])]

    def detections(self) -> list[FrameDetections]:
        """Per processed frame, raw and fused boxes from detections.jsonl ([] when absent)."""
        p = self.path / DETECTIONS_FILE
        if not p.is_file():
            return []
        out = []
        for lineno, line in enumerate(_complete_lines(_read_text(p, "JSON lines"), p), start=1):
            line = line.strip()
            if not line:
                continue
            where = f"{p}:{lineno}"
            try:
                d = json.loads(line)
            except (json.JSONDecodeError, RecursionError) as exc:
                raise RunFolderError(f"{where}: not valid JSON ({exc})") from None
            if not isinstance(d, dict) or "frame" not in d:
                raise RunFolderError(f"{where}: expected an object with field 'frame'")
            if not isinstance(d.get("raw", []), list) or not isinstance(d.get("fused", []), list):
                raise RunFolderError(f"{where}: 'raw' and 'fused' must be lists of boxes")
            raw = [_detection(b, f"{where} raw[{k}]") for k, b in enumerate(d.get("raw", []))]
            try:
                fused = [FusedDetection(_detection(b, f"{where} fused[{k}]"), int(b.get("target_id", 0)))
                         for k, b in enumerate(d.get("fused", []))]
                out.append(FrameDetections(int(d["frame"]), float(d.get("timestamp", float("nan"))), raw, fused))
            except (TypeError, ValueError, AttributeError, OverflowError) as exc:
                raise RunFolderError(f"{where}: expected an integer 'frame', a number 'timestamp' and boxes "
                                     f"with an integer 'target_id' ({exc})") from None
        return out

    def segmentation_strategies(self) -> list[str]:
        """Sub-folders of segmentation/ (e.g. ["active", "global"])."""
        root = self.path / SEGMENTATION_DIR
        return sorted(p.name for p in root.iterdir() if p.is_dir()) if root.is_dir() else []

    def segmentation_frames(self, strategy: str = "global") -> dict[int, Path]:
        """Frame index -> class-mask PNG of segmentation/<strategy>/ (sorted; {} when absent)."""
        return _frame_files(self.path / SEGMENTATION_DIR / strategy, _FRAME_PNG)

    def segmentation_preview(self, frame: int, strategy: str = "global") -> Optional[Path]:
        """The colour preview PNG of a frame's segmentation, if written."""
        p = self.path / SEGMENTATION_DIR / strategy / f"{int(frame):06d}_color.png"
        return p if p.is_file() else None

    def thumbnails(self) -> dict[int, Path]:
        """Frame index -> thumbnail image path (sorted; {} when absent)."""
        return _frame_files(self.path / THUMBNAILS_DIR, _FRAME_JPG)


def _complete_lines(text: str, path: Path) -> list[str]:
    """The lines of a JSON-lines stream, without a last line torn by a killed writer (no newline
    and not valid JSON; logged). Every line the writer finished ends with a newline."""
    lines = text.split("\n")
    tail = lines.pop()  # "" when the file ends with a newline
    if tail.strip():
        try:
            json.loads(tail)
            lines.append(tail)
        except (json.JSONDecodeError, RecursionError):
            log.warning("%s: ignoring the torn last line %d (the run was killed while writing it)", path, len(lines) + 1)
    return lines


def read_jsonl(path: Path) -> Iterator[dict]:
    """Records of a JSON-lines file; errors name the file and line (a torn last line is left out)."""
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: expected UTF-8 JSON lines (byte 0x{exc.object[exc.start]:02x} at offset {exc.start})") from None
    for lineno, line in enumerate(_complete_lines(text, path), start=1):
        if not line.strip():
            continue
        try:
            yield json.loads(line)
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}:{lineno}: invalid JSON ({exc.msg})") from None
