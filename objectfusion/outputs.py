"""Writing a run folder. Final files are written atomically (temporary file, then rename), so a
crash never leaves a truncated file or destroys the previous run's; per-frame streams
(detections.jsonl) are appended and flushed line by line, so what was written survives a crash.

Run folder layout:
```
trajectory.txt            TUM format, T_wc per tracked frame (timestamps of the frames)
map.surfels               the surfel map (surfels.map_io format)
summary.json              frames, fps, tracking failures, per-stage timings (ms)
config.yaml               the full configuration the run used
detections.jsonl          per processed frame: raw detector boxes and fused boxes (with target ids)
objects.json              per object: id, class, score, 3D boxes, surfel count
segmentation/global/      per processed frame: NNNNNN.png (uint8 class id + 1, 0 = background),
segmentation/active/        NNNNNN_color.png (preview); instance/NNNNNN.png (uint16 target id)
thumbnails/NNNNNN.jpg     small colour images of the processed frames
```
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any, Iterable

import cv2
import numpy as np

from surfels.trajectory import atomic_write_text


def atomic_write_json(path: Path, data: Any) -> None:
    atomic_write_text(path, json.dumps(data, indent=2, default=_json_default) + "\n")


def _json_default(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    raise TypeError(f"cannot write {type(obj).__name__} to JSON")


def atomic_write_png(path: Path, image: np.ndarray) -> None:
    """Write a PNG atomically; 3-channel images are given as RGB."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".png", dir=path.parent)
    os.close(fd)
    try:
        img = cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if image.ndim == 3 else image
        if not cv2.imwrite(tmp, img):
            raise OSError(f"{path}: could not encode PNG")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


class JsonLinesWriter:
    """Appends one JSON object per line, flushed after each, to a file created fresh for the run."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fh = open(path, "w")

    def write(self, record: dict) -> None:
        self._fh.write(json.dumps(record, default=_json_default) + "\n")
        self._fh.flush()

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()

    def __enter__(self) -> "JsonLinesWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_jsonl(path: Path) -> Iterable[dict]:
    """Records of a JSON-lines file; errors name the file and line."""
    with open(path) as fh:
        for lineno, line in enumerate(fh, start=1):
            if not line.strip():
                continue
            try:
                yield json.loads(line)
            except json.JSONDecodeError as exc:
                raise ValueError(f"{path}:{lineno}: invalid JSON ({exc.msg})") from None
