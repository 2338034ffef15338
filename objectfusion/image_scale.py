"""Moving between the frame's resolution and the map's (fusion) resolution.

SurfelSLAM may fuse a 640x480 frame at 320x240 (``fusion.max_fuse_width``); labelling and
segmentation then work on renders at that resolution. Boxes come in at the frame's resolution and
masks go out at it. Both conversions follow the pixel-centre convention of
:meth:`surfels.camera.Intrinsics.scaled`: coarse pixel ``u'`` covers fine pixels
``f u' .. f u' + f - 1`` for a factor ``f = 2**k``.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from objectfusion.labelling.labeller import LabelBox, as_label_box


def scale_boxes(boxes: Sequence[Any], factor: float) -> list[LabelBox]:
    """Boxes (anything :func:`as_label_box` accepts) with their pixel corners multiplied by
    ``factor`` (e.g. 0.5 from 640x480 to 320x240). Box edges are pixel boundaries, so scaling the
    corner coordinates maps the same image region."""
    out = []
    for b in boxes:
        lb = as_label_box(b)
        if factor != 1.0:
            lb = LabelBox(lb.x0 * factor, lb.y0 * factor, lb.x1 * factor, lb.y1 * factor, lb.class_id, lb.score, lb.target_id)
        out.append(lb)
    return out


def upsample_nearest(mask: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """An HxW mask (any dtype) repeated up to ``size`` = (height, width), an integer multiple of it:
    every fine pixel takes the value of the coarse pixel that covers it."""
    mask = np.asarray(mask)
    h, w = mask.shape[:2]
    H, W = size
    if (H, W) == (h, w):
        return mask
    if H % h or W % w or H // h != W // w:
        raise ValueError(f"upsample_nearest: {w}x{h} does not scale by one integer factor to {W}x{H}")
    f = H // h
    return np.repeat(np.repeat(mask, f, axis=0), f, axis=1)
