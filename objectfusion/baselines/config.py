"""Parameters of the per-frame 2D segmentation baselines."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class GrabCutConfig:
    """OpenCV GrabCut inside each box (GC_INIT_WITH_RECT), one box at a time on a crop."""

    # GrabCut iterations per box (EM rounds of its colour GMMs + graph cut). Count.
    iterations: int = 3
    # Background context around the box in the crop, as a fraction of the box's longer side. Unitless.
    margin_fraction: float = 0.15
    # ... but at least this many pixels. Pixels.
    margin_min_px: int = 8
    # Crops with a longer side above this are downscaled before GrabCut (speed); the mask is
    # scaled back with nearest-neighbour. Pixels; 0 = never downscale.
    max_crop_side_px: int = 160
    # Boxes narrower or shorter than this are skipped. Pixels.
    min_box_px: int = 4
