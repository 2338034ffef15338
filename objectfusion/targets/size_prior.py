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

from detection.vocabulary import COCO80
from objectfusion.targets.prediction import centre_depth
from surfels.camera import Intrinsics


def parse_class_sizes(entries: Iterable[str]) -> dict[str, float]:
    """{"mouse": 0.25, ...} from ["mouse=0.25", ...] (metres); a bad entry or an unknown class is
    an error naming the config field."""
    out: dict[str, float] = {}
    for e in entries:
        name, sep, value = str(e).rpartition("=")
        if not sep or not name:
            raise ValueError(f"targets.class_max_size_m: expected 'class=metres', got {e!r}")
        if name not in COCO80:
            raise ValueError(f"targets.class_max_size_m: {name!r} is not a COCO-80 class name")
        try:
            v = float(value)
        except ValueError:
            raise ValueError(f"targets.class_max_size_m: size of {name!r} is not a number: {value!r}") from None
        if not v > 0:
            raise ValueError(f"targets.class_max_size_m: size of {name!r} must be > 0 metres, got {v}")
        out[name] = v
    return out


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
