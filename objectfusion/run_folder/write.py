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
from typing import Any, Optional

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
    atomic_write_image(path, image)


def atomic_write_image(path: Path, image: np.ndarray) -> None:
    """Write an image atomically in the format of the path's suffix (.png, .jpg); 3-channel
    images are given as RGB."""
    suffix = path.suffix.lower()
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        img = cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if image.ndim == 3 else image
        if not cv2.imwrite(tmp, img):
            raise OSError(f"{path}: could not encode {suffix} image")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


class JsonLinesWriter:
    """Appends one JSON object per line, flushed after each, to a file created fresh for the run,
    or continued from byte ``resume_at`` (what a checkpoint recorded; anything after it, written
    after that checkpoint, is cut off and written again by the resumed run).

    ``offset`` / ``lines``: bytes and lines written so far (the checkpoint records them)."""

    def __init__(self, path: Path, resume_at: Optional[int] = None, resume_lines: int = 0) -> None:
        self.path = path
        if resume_at is None:
            self._fh = open(path, "wb")
            self.offset, self.lines = 0, 0
        else:
            size = path.stat().st_size if path.is_file() else -1
            if size < resume_at:
                raise OSError(f"{path}: {max(size, 0)} bytes, shorter than the {resume_at} bytes at the checkpoint")
            os.truncate(path, resume_at)
            self._fh = open(path, "ab")
            self.offset, self.lines = int(resume_at), int(resume_lines)

    def write(self, record: dict) -> None:
        data = (json.dumps(record, default=_json_default) + "\n").encode("utf-8")
        self._fh.write(data)
        self._fh.flush()
        self.offset += len(data)
        self.lines += 1

    def sync(self) -> None:
        """Make what was written durable (before a checkpoint records ``offset``)."""
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()

    def __enter__(self) -> "JsonLinesWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
