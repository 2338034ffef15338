"""Replay detections computed elsewhere, so any external detector can feed the pipeline.

Two formats are read (``ReplayDetector(path)`` picks by whether ``path`` is a file or a folder):

1. JSON lines (``*.jsonl``), one line per frame::

       {"frame": 12, "timestamp": 1305031102.175304,
        "detections": [{"x_left": 10.0, "y_top": 20.0, "width": 50.0, "height": 40.0,
                        "class_name": "cup", "score": 0.9},
                       {"box": [10, 20, 60, 60], "class_name": "tv", "score": 0.7}]}

   A line needs ``frame`` (0-based frame index; ``index`` is accepted too) and/or ``timestamp``
   (seconds). A box is either ``x_left, y_top, width, height`` or ``box: [x0, y0, x1, y1]``, in
   pixels of the frame. ``class_name`` must be a COCO-80 name (``class_id`` alone, a COCO-80 id,
   is accepted); ``score`` in [0, 1] defaults to 1. Blank lines and lines starting with ``#`` are
   skipped. :func:`write_jsonl` writes this format.

2. A folder of YOLO txt files, one per frame, named by frame index (``12.txt``, ``000012.txt``)
   or by the rgb image's stem (``1305031102.175304.txt``, matched to the frame's timestamp).
   Each line is ``<class_id> <cx> <cy> <w> <h> [score]``, box centre and size normalised by the
   image width / height. Class ids are COCO-80 ids, unless the folder holds ``classes.txt`` (one
   name a line, YOLO's convention), whose names must then be COCO-80 names.

``detect(rgb, frame_index=i, timestamp=t)`` returns the frame's stored detections (frame index
preferred, else the timestamp nearest within ``timestamp_tolerance`` seconds); a frame that is
not stored has no detections. One of ``frame_index`` / ``timestamp`` is required.
"""

from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path
from typing import Any, Iterable, Optional

import numpy as np

from detection.types import Detection
from detection.vocabulary import COCO80, class_id as coco_id, class_name as coco_name


def _parse_box(entry: dict, where: str) -> Detection:
    if not isinstance(entry, dict):
        raise ValueError(f"{where}: a detection must be a JSON object, got {entry!r}")
    try:
        if "class_name" in entry:
            name = str(entry["class_name"])
            cid = coco_id(name)
        else:
            cid = int(entry["class_id"])
            name = coco_name(cid)
    except KeyError as err:
        raise ValueError(f"{where}: needs 'class_name' (a COCO-80 name) or 'class_id' (0..79): {err}") from None
    score = float(entry.get("score", 1.0))
    if not 0.0 <= score <= 1.0:
        raise ValueError(f"{where}: score {score} outside [0, 1]")
    if "box" in entry:
        box = entry["box"]
        if not isinstance(box, (list, tuple)) or len(box) != 4:
            raise ValueError(f"{where}: 'box' must be [x0, y0, x1, y1], got {box!r}")
        det = Detection.from_xyxy(*map(float, box), name, cid, score)
    else:
        try:
            det = Detection(float(entry["x_left"]), float(entry["y_top"]), float(entry["width"]),
                            float(entry["height"]), name, cid, score)
        except KeyError as err:
            raise ValueError(f"{where}: a box needs x_left, y_top, width, height or box [x0, y0, x1, y1]; "
                             f"missing {err}") from None
    if not np.isfinite([det.x_left, det.y_top, det.width, det.height]).all():
        raise ValueError(f"{where}: box coordinates must be finite numbers (pixels)")
    return det


class ReplayDetector:
    """Serves detections stored in a JSON-lines file or a folder of YOLO txt files (see module doc).

    path: the .jsonl file or YOLO folder; timestamp_tolerance: seconds within which a frame's
    timestamp matches a stored one.
    """

    name = "replay"
    classes: tuple[str, ...] = COCO80

    def __init__(self, path: str | os.PathLike, timestamp_tolerance: float = 1e-3):
        self.path = Path(path)
        self.timestamp_tolerance = float(timestamp_tolerance)
        self._by_frame: dict[int, list[Detection]] = {}
        self._stamps = np.zeros(0)
        self._by_stamp: list[Any] = []  # detections (JSONL) or YOLO file paths, aligned with _stamps
        if self.path.is_dir():
            self._yolo_names = self._read_yolo_classes()
            self._index_yolo_folder()
        elif self.path.is_file():
            self._yolo_names = None
            self._read_jsonl()
        else:
            raise FileNotFoundError(f"replay detections not found: {self.path} (expected a .jsonl file "
                                    "or a folder of YOLO txt files)")

    # -- JSON lines ---------------------------------------------------------------------------
    def _read_jsonl(self) -> None:
        stamps, by_stamp = [], []
        with open(self.path, encoding="utf-8") as f:
            for number, line in enumerate(f, 1):
                line = line.strip()
                if not line or line.startswith("#"):
                    continue
                where = f"{self.path}:{number}"
                try:
                    record = json.loads(line)
                except json.JSONDecodeError as err:
                    raise ValueError(f"{where}: not valid JSON ({err})") from None
                if not isinstance(record, dict) or not isinstance(record.get("detections", []), list):
                    raise ValueError(f"{where}: expected an object with a 'detections' list")
                frame = record.get("frame", record.get("index"))
                stamp = record.get("timestamp")
                if frame is None and stamp is None:
                    raise ValueError(f"{where}: a line needs 'frame' (index) or 'timestamp'")
                dets = [_parse_box(e, f"{where} detection {k}") for k, e in enumerate(record.get("detections", []))]
                if frame is not None:
                    dets = [replace(d, frame_index=int(frame)) for d in dets]
                    self._by_frame[int(frame)] = dets
                if stamp is not None:
                    stamps.append(float(stamp))
                    by_stamp.append(dets)
        self._set_stamps(stamps, by_stamp)

    # -- YOLO folder --------------------------------------------------------------------------
    def _read_yolo_classes(self) -> Optional[list[str]]:
        names_file = self.path / "classes.txt"
        if not names_file.is_file():
            return None
        names = [l.strip() for l in names_file.read_text(encoding="utf-8").splitlines() if l.strip()]
        bad = [n for n in names if n not in COCO80]
        if bad:
            raise ValueError(f"{names_file}: class names {bad} are not COCO-80 names")
        return names

    def _index_yolo_folder(self) -> None:
        stamps, files = [], []
        for file in sorted(self.path.glob("*.txt")):
            if file.name == "classes.txt":
                continue
            stem = file.stem
            if stem.isdigit():
                self._by_frame[int(stem)] = file  # type: ignore[assignment]  # parsed lazily
            else:
                try:
                    stamps.append(float(stem))
                except ValueError:
                    raise ValueError(f"{file}: YOLO file names must be a frame index or a timestamp "
                                     "(the rgb image's stem)") from None
                files.append(file)
        self._set_stamps(stamps, files)

    def _read_yolo_file(self, file: Path, width: int, height: int, frame_index: int) -> list[Detection]:
        out = []
        for number, line in enumerate(file.read_text(encoding="utf-8").splitlines(), 1):
            parts = line.split()
            if not parts:
                continue
            where = f"{file}:{number}"
            if len(parts) not in (5, 6):
                raise ValueError(f"{where}: expected '<class_id> <cx> <cy> <w> <h> [score]', got {line!r}")
            try:
                cid, values = int(parts[0]), [float(v) for v in parts[1:]]
            except ValueError:
                raise ValueError(f"{where}: non-numeric field in {line!r}") from None
            names = self._yolo_names if self._yolo_names is not None else COCO80
            if not 0 <= cid < len(names):
                raise ValueError(f"{where}: class id {cid} outside 0..{len(names) - 1}")
            name = names[cid]
            cx, cy, w, h = values[0] * width, values[1] * height, values[2] * width, values[3] * height
            score = values[4] if len(values) == 5 else 1.0
            out.append(Detection(cx - w / 2, cy - h / 2, w, h, name, coco_id(name), float(score), frame_index))
        return out

    # -- lookup -------------------------------------------------------------------------------
    def _set_stamps(self, stamps: list[float], items: list[Any]) -> None:
        self._stamps = np.asarray(stamps, dtype=np.float64)
        self._by_stamp = list(items)

    def _lookup(self, frame_index: Optional[int], timestamp: Optional[float]):
        if frame_index is None and timestamp is None:
            raise ValueError("ReplayDetector.detect needs frame_index= or timestamp= to find the frame's detections")
        if frame_index is not None and int(frame_index) in self._by_frame:
            return self._by_frame[int(frame_index)]
        if timestamp is not None and len(self._stamps):
            best = int(np.abs(self._stamps - float(timestamp)).argmin())
            if abs(self._stamps[best] - timestamp) <= self.timestamp_tolerance:
                return self._by_stamp[best]
        return []

    @property
    def frames(self) -> list[int]:
        """Frame indices stored (sorted)."""
        return sorted(self._by_frame)

    def detect(self, rgb: Optional[np.ndarray] = None, frame_index: Optional[int] = None,
               timestamp: Optional[float] = None) -> list[Detection]:
        """The stored detections of the frame (``rgb`` is needed only for YOLO's normalised boxes)."""
        found = self._lookup(frame_index, timestamp)
        if isinstance(found, Path):
            if rgb is None:
                raise ValueError(f"{found}: YOLO boxes are normalised; pass the frame image to scale them")
            h, w = rgb.shape[:2]
            return self._read_yolo_file(found, w, h, -1 if frame_index is None else int(frame_index))
        fi = -1 if frame_index is None else int(frame_index)
        return [d if d.frame_index == fi else replace(d, frame_index=fi) for d in found]


def _frame_records(frames: Iterable) -> Iterable[tuple[Optional[int], Optional[float], list[Detection]]]:
    """Accept DetectionBatch-like objects, (frame, timestamp, detections) or (frame, detections)."""
    for item in frames:
        if hasattr(item, "detections"):
            yield getattr(item, "frame_index", None), getattr(item, "timestamp", None), list(item.detections)
        elif len(item) == 3:
            yield item[0], item[1], list(item[2])
        elif len(item) == 2:
            yield item[0], None, list(item[1])
        else:
            raise ValueError(f"write: cannot read a frame from {item!r}")


def _atomic_write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def write_jsonl(path: str | os.PathLike, frames: Iterable) -> Path:
    """Write per-frame detections as JSON lines readable by :class:`ReplayDetector`.

    frames: DetectionBatch objects (frame_index, timestamp, detections), or tuples
    ``(frame_index, timestamp, detections)`` / ``(frame_index, detections)``.
    """
    lines = []
    for frame, stamp, dets in _frame_records(frames):
        record: dict[str, Any] = {}
        if frame is not None:
            record["frame"] = int(frame)
        if stamp is not None:
            record["timestamp"] = float(stamp)
        if not record:
            raise ValueError("write_jsonl: every frame needs a frame index or a timestamp")
        record["detections"] = [d.to_dict() for d in dets]
        lines.append(json.dumps(record))
    path = Path(path)
    _atomic_write(path, "\n".join(lines) + ("\n" if lines else ""))
    return path


def write_yolo_folder(folder: str | os.PathLike, frames: Iterable, width: int, height: int) -> Path:
    """Write per-frame detections as YOLO txt files ``<frame_index>.txt`` (COCO-80 ids, with score).

    width, height: the image size in pixels that normalises the boxes.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for frame, stamp, dets in _frame_records(frames):
        stem = str(int(frame)) if frame is not None else f"{float(stamp):.6f}"
        rows = [f"{d.class_id} {(d.x_left + d.width / 2) / width:.8f} {(d.y_top + d.height / 2) / height:.8f} "
                f"{d.width / width:.8f} {d.height / height:.8f} {d.score:.6f}" for d in dets]
        _atomic_write(folder / f"{stem}.txt", "\n".join(rows) + ("\n" if rows else ""))
    return folder
