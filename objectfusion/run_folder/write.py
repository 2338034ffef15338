"""Write run-folder files (layout in :mod:`objectfusion.run_folder.layout`).

Final files are written atomically (temporary file, then rename), so a crash never leaves a
truncated file or destroys the previous run's; per-frame streams (detections.jsonl) are appended
and flushed line by line, so what was written survives a crash.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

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
