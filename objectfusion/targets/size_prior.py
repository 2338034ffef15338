"""Physically implausible detections: a box whose metric size no object of its class can have.

A real detector sometimes puts a small-object label on a large region (TUM sample: a "scissors"
box of 340 x 360 pixels over the monitor on the right, at about 1 m: 0.65 m on each side, seen in
five frames in a row and then kept as an object). Its size in metres follows from the box size in
pixels and the measured depth at its centre (w_m = w_px * z / |fx|, h_m = h_px * z / |fy|). An
object's image is at most about as wide and as high as its longest dimension at that depth, so when
*both* sides of the box exceed the longest dimension the class can have, the box is not that
object. Only classes with a known upper size are listed (``targets.class_max_size_m``); the test is
lenient by construction (both sides, the longest dimension), so a true object is not dropped for
perspective or a loose box.
"""

from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np

from detection.class_values import parse_class_values
from objectfusion.targets.prediction import centre_depth
from surfels.camera import Intrinsics


def parse_class_sizes(entries: Iterable[str]) -> dict[str, float]:
    """{"mouse": 0.25, ...} from ["mouse=0.25", ...] (metres); a bad entry or an unknown class is
    an error naming the config field."""
    return parse_class_values(entries, "targets.class_max_size_m", "metres", "size",
                              lambda v: v > 0, "> 0 metres")


def implausible_boxes(xywh: np.ndarray, labels: Sequence[str], depth: np.ndarray, intr: Intrinsics,
                      max_size_m: dict[str, float], patch_radius_px: int, max_patch_radius_px: int) -> np.ndarray:
    """(N,) bool: True where the box (xywh pixels of ``depth``'s frame, HxW metres, 0 = none) is
    wider *and* higher in metres, at the measured depth of its centre (patch mean), than the
    longest dimension of its class (``max_size_m``). Classes not listed and boxes without valid
    depth at the centre are never implausible."""
    xywh = np.asarray(xywh, dtype=np.float64).reshape(-1, 4)
    n = len(xywh)
    limit = np.array([max_size_m.get(str(c), np.inf) for c in labels], dtype=np.float64)
    out = np.zeros(n, dtype=bool)
    check = np.isfinite(limit)
    if not check.any():
        return out
    b = xywh[check]
    z = centre_depth(depth, b[:, 0] + 0.5 * b[:, 2], b[:, 1] + 0.5 * b[:, 3], patch_radius_px, max_patch_radius_px)
    w_m = b[:, 2] * z / abs(intr.fx)
    h_m = b[:, 3] * z / abs(intr.fy)
    with np.errstate(invalid="ignore"):
        out[check] = np.isfinite(z) & (w_m > limit[check]) & (h_m > limit[check])
    return out
