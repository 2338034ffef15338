"""Per-surfel display colours (uint8 RGB) for the viewer's colour modes, all vectorised."""

from __future__ import annotations

import numpy as np

from objectfusion.run_folder.read import SurfelArrays

COLOR_MODES = ("rgb", "class", "instance", "confidence")
UNLABELLED_RGB = np.array([128, 128, 128], dtype=np.uint8)
"""Grey for surfels without a class / instance."""


def hsv_to_rgb(h: np.ndarray, s: float, v: float) -> np.ndarray:
    """(N,) hues in [0, 1) at fixed saturation and value -> (N, 3) uint8 RGB."""
    h6 = (np.asarray(h, dtype=np.float64) % 1.0) * 6.0
    i = np.floor(h6).astype(np.int64) % 6
    f = h6 - np.floor(h6)
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    vv = np.full_like(f, v)
    pp = np.full_like(f, p)
    table = np.stack([np.stack([vv, t, pp], -1), np.stack([q, vv, pp], -1), np.stack([pp, vv, t], -1),
                      np.stack([pp, q, vv], -1), np.stack([t, pp, vv], -1), np.stack([vv, pp, q], -1)], 0)
    rgb = table[i, np.arange(len(f))]
    return np.clip(np.rint(rgb * 255), 0, 255).astype(np.uint8)


def id_colors(ids: np.ndarray, none_value: int, offset: float = 0.0) -> np.ndarray:
    """A distinct, stable colour per integer id (golden-ratio hues); ``none_value`` is grey.

    Colours are computed once per distinct id and gathered (a lookup table over the id range when
    it is small, else over the unique ids), so millions of points cost one indexing pass.
    """
    ids = np.asarray(ids).reshape(-1).astype(np.int64)
    if ids.size == 0:
        return np.zeros((0, 3), np.uint8)
    lo, hi = int(ids.min()), int(ids.max())
    if hi - lo < 1_000_000:
        table_ids, index = np.arange(lo, hi + 1), ids - lo
    else:
        table_ids, index = np.unique(ids, return_inverse=True)
    table = hsv_to_rgb(offset + table_ids * 0.6180339887, 0.75, 0.95)
    table[table_ids == none_value] = UNLABELLED_RGB
    return table[index]


def class_colors(class_ids: np.ndarray) -> np.ndarray:
    """Colour per COCO-80 class id; -1 (no class) is grey."""
    return id_colors(class_ids, -1, 0.0)


def instance_colors(instance_ids: np.ndarray) -> np.ndarray:
    """Colour per object id; 0 (no object) is grey."""
    return id_colors(instance_ids, 0, 0.37)


_VIRIDIS_STOPS = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], dtype=np.float64)


def _ramp(stops: np.ndarray, n: int = 256) -> np.ndarray:
    """(n, 3) uint8 colours linearly interpolated through ``stops``."""
    pos = np.linspace(0.0, len(stops) - 1, n)
    k = np.minimum(np.floor(pos).astype(np.int64), len(stops) - 2)
    f = (pos - k)[:, None]
    return np.rint(stops[k] * (1 - f) + stops[k + 1] * f).astype(np.uint8)


_VIRIDIS = _ramp(_VIRIDIS_STOPS)


def confidence_colors(confidence: np.ndarray) -> np.ndarray:
    """Confidence through a viridis-like ramp (256 steps), 0 -> dark purple, the 95th percentile and
    above -> yellow."""
    c = np.asarray(confidence, dtype=np.float32).reshape(-1)
    if c.size == 0:
        return np.zeros((0, 3), np.uint8)
    top = max(float(np.quantile(c[:: max(1, c.size // 200_000)], 0.95)), 1e-9)  # a subsample suffices
    index = np.clip(c * (255.0 / top), 0, 255).astype(np.uint8)
    return _VIRIDIS[index]


def surfel_colors(surfels: SurfelArrays, mode: str) -> np.ndarray:
    """(N, 3) uint8 colours of ``surfels`` for a colour mode (class / instance: grey when unlabelled)."""
    if mode == "rgb":
        return np.clip(np.rint(surfels.color * 255.0), 0, 255).astype(np.uint8)
    if mode == "class":
        return class_colors(surfels.semantic_class) if surfels.labelled else np.tile(UNLABELLED_RGB, (len(surfels), 1))
    if mode == "instance":
        return instance_colors(surfels.semantic_instance) if surfels.labelled else np.tile(UNLABELLED_RGB, (len(surfels), 1))
    if mode == "confidence":
        return confidence_colors(surfels.confidence)
    raise ValueError(f"colour mode must be one of {COLOR_MODES}, got {mode!r}")
