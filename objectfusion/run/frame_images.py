"""Writes the per-processed-frame images of a run folder: segmentation masks and previews per
strategy (``segmentation/<strategy>/``) and the viewer's thumbnails (``thumbnails/``)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import cv2
import numpy as np

from objectfusion.labelling.segmentation import colorize
from objectfusion.pipeline import ProcessedFrame
from objectfusion.run_folder.layout import SEGMENTATION_DIR, THUMBNAILS_DIR
from objectfusion.run_folder.write import atomic_write_image, atomic_write_png

THUMBNAIL_WIDTH = 160
"""Thumbnail width in pixels (the viewer's frustums and playback panel)."""


class FrameImageWriter:
    """Per processed frame: segmentation masks and previews per strategy, and a thumbnail."""

    def __init__(self, out: Path, strategies: tuple[str, ...]) -> None:
        self.thumbnails = out / THUMBNAILS_DIR
        self.thumbnails.mkdir(exist_ok=True)
        self.dirs = {}
        for s in strategies:
            d = out / SEGMENTATION_DIR / s
            (d / "instance").mkdir(parents=True, exist_ok=True)
            self.dirs[s] = d

    def write(self, p: ProcessedFrame, color: Optional[np.ndarray]) -> None:
        if color is not None:
            # Small thumbnails for the viewer's frustums and playback panel.
            h, w = color.shape[:2]
            small = cv2.resize(color, (THUMBNAIL_WIDTH, max(1, round(h * THUMBNAIL_WIDTH / w))), interpolation=cv2.INTER_AREA)
            atomic_write_image(self.thumbnails / f"{p.index:06d}.jpg", small)
        for s, d in self.dirs.items():
            cls, inst = p.class_masks[s], p.instance_masks[s]
            atomic_write_png(d / f"{p.index:06d}.png", cls)
            atomic_write_png(d / "instance" / f"{p.index:06d}.png", inst.astype(np.uint16))
            atomic_write_png(d / f"{p.index:06d}_color.png", colorize(cls, inst, color))
