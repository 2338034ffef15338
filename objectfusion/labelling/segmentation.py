"""Segmentation by reprojection: class and instance masks from a render of the labelled map.

The caller renders the map from the frame's pose ("global": all surfels; "active": the active
surfels only, the paper's two strategies) and passes the render's index map; each pixel takes the
label of the surfel it sees.
"""

from __future__ import annotations

import colorsys
import functools

import numpy as np
import torch

from objectfusion.labelling.config import SegmentationConfig
from objectfusion.labelling.label_fusion import BACKGROUND, NUM_CLASSES, LabelState


def _at_least(values: np.ndarray, threshold: float) -> np.ndarray:
    """values >= threshold for a float16 array, as the comparison of the IEEE bit patterns when
    threshold > 0 (for non-negative finite halves the bit pattern orders like the value; negative,
    NaN bit patterns lie above +inf and are excluded): ~8x cheaper than numpy's float16 compare."""
    t = np.float16(threshold)
    if values.dtype != np.float16 or not t > 0 or not np.isfinite(t):
        return values >= threshold
    bits = values.view(np.uint16)
    return (bits >= t.view(np.uint16)) & (bits <= np.uint16(0x7C00))


def _classes_np(top: np.ndarray, top_p: np.ndarray, lam: np.ndarray, instance: np.ndarray, rows: np.ndarray,
                cfg: SegmentationConfig, valid: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``surfel_classes`` on numpy views of the (N,) label channels; rows (M,) int64; ``valid``
    (M,) bool optionally marks the rows to keep (the others give 0, 0)."""
    t = top[rows]
    ok = (t < BACKGROUND) & _at_least(top_p[rows], cfg.min_probability)
    if cfg.min_lambda > 0:
        ok &= lam[rows] >= cfg.min_lambda
    if valid is not None:
        ok &= valid
    cls = (t + np.uint8(1)) * ok  # uint8: 255 + 1 wraps, but those rows are not ok
    inst = instance[rows] * ok
    return cls.astype(np.uint8, copy=False), inst.astype(np.int32, copy=False)


def _column_views(state: LabelState) -> tuple[np.ndarray, ...] | None:
    """(N,) numpy views of top, top_p, lam, instance (no copy), or None off the CPU."""
    if state.top.device.type != "cpu":
        return None
    return tuple(t.detach().numpy()[:, 0] for t in (state.top, state.top_p, state.lam, state.instance))


def surfel_classes(state: LabelState, rows: torch.Tensor, cfg: SegmentationConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Per row: (class_id + 1 as uint8, 0 = background / unlabelled; instance id int32, 0 = none).

    A surfel counts as background when its most probable label is background or none, has
    probability below ``cfg.min_probability``, or its lambda is below ``cfg.min_lambda``.
    """
    views = _column_views(state)
    if views is not None:  # numpy: single-threaded, no torch intra-op thread overhead
        cls, inst = _classes_np(*views, rows.cpu().numpy().astype(np.int64, copy=False), cfg)
        return torch.from_numpy(cls), torch.from_numpy(inst)
    top = state.top.view(-1)[rows]
    ok = (top < BACKGROUND) & (state.top_p.view(-1)[rows] >= cfg.min_probability)
    if cfg.min_lambda > 0:
        ok &= state.lam.view(-1)[rows] >= cfg.min_lambda
    cls = torch.where(ok, top + 1, torch.zeros_like(top))
    inst = state.instance.view(-1)[rows]
    inst = torch.where(ok, inst, torch.zeros_like(inst))
    return cls, inst


def segment_render(index, state: LabelState, cfg: SegmentationConfig | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Class mask (HxW uint8, class_id + 1, 0 = background / unlabelled / no surfel) and instance
    mask (HxW int32 target id, 0 = none) from a render's index map (HxW int64, -1 = no surfel;
    torch or numpy) and the map's label state. Three gathers per pixel (the cached top label),
    in numpy for a CPU state."""
    cfg = cfg or SegmentationConfig()
    views = _column_views(state)
    if views is None:
        return _segment_render_torch(index, state, cfg)
    idx = index.detach().cpu().numpy() if isinstance(index, torch.Tensor) else np.asarray(index)
    if idx.ndim != 2:
        raise ValueError(f"segment_render: index must be HxW, got shape {tuple(idx.shape)}")
    flat = idx.reshape(-1)
    if flat.size and int(flat.max()) >= state.n:
        raise ValueError(f"segment_render: index map refers to surfel {int(flat.max())} but the label state has {state.n}")
    valid = flat >= 0
    if state.n == 0 or not valid.any():
        return np.zeros(idx.shape, np.uint8), np.zeros(idx.shape, np.int32)
    # Gather everywhere (-1 reads the last surfel), mask afterwards: cheaper than compacting.
    cls, inst = _classes_np(*views, flat, cfg, valid)
    return cls.reshape(idx.shape), inst.reshape(idx.shape)


def _segment_render_torch(index, state: LabelState, cfg: SegmentationConfig) -> tuple[np.ndarray, np.ndarray]:
    """``segment_render`` for a label state on another device (torch gathers there)."""
    idx = index if isinstance(index, torch.Tensor) else torch.from_numpy(np.asarray(index))
    idx = idx.to(state.top.device)
    if idx.ndim != 2:
        raise ValueError(f"segment_render: index must be HxW, got shape {tuple(idx.shape)}")
    if idx.numel() and int(idx.max()) >= state.n:
        raise ValueError(f"segment_render: index map refers to surfel {int(idx.max())} but the label state has {state.n}")
    flat = idx.reshape(-1)
    valid = flat >= 0
    rows = flat.clamp(min=0)  # gather everywhere, mask afterwards: cheaper than compacting
    cls, inst = surfel_classes(state, rows, cfg)
    cls = torch.where(valid, cls, torch.zeros_like(cls))
    inst = torch.where(valid, inst, torch.zeros_like(inst))
    return cls.reshape(idx.shape).cpu().numpy(), inst.reshape(idx.shape).cpu().numpy()


def class_palette() -> np.ndarray:
    """(81, 3) uint8 RGB: entry 0 black (background), entry c + 1 a distinct colour for class c."""
    hues = (np.arange(NUM_CLASSES) * 0.618033988749895) % 1.0
    cols = [colorsys.hsv_to_rgb(h, 0.75 if i % 2 else 0.95, 0.95 if i % 3 else 0.75) for i, h in enumerate(hues)]
    return np.vstack([[0, 0, 0], (np.array(cols) * 255).round()]).astype(np.uint8)


_PALETTE = class_palette()


@functools.lru_cache(maxsize=4)
def _blend_table(alpha: float) -> np.ndarray:
    """(256, 256) uint8: entry [p, v] = uint8(alpha * p + (1 - alpha) * v), the preview's blend
    of palette byte p over image byte v, evaluated in float64 as :func:`colorize` defines it."""
    p = np.arange(256, dtype=np.float64)
    return (alpha * p[:, None] + (1 - alpha) * p[None, :]).astype(np.uint8)


def colorize(class_mask: np.ndarray, instance_mask: np.ndarray | None = None, image: np.ndarray | None = None,
             alpha: float = 0.6) -> np.ndarray:
    """HxWx3 uint8 RGB preview: class colours (instance boundaries drawn white when given),
    blended over ``image`` (HxWx3 uint8 RGB) with weight ``alpha`` where labelled."""
    palette = _PALETTE
    labelled = class_mask > 0
    if image is not None:
        # Blended only where labelled (the same values as blending everywhere and picking; a
        # run writes one preview per processed frame and strategy, on the writer thread). The
        # blend of a palette byte and an image byte is read from a 256 x 256 table that holds
        # the float formula's results: the same bytes as computing it per pixel, at about half
        # the CPU time (TUM preview, 59 % labelled: 37 -> 19 ms).
        prev = np.array(image, dtype=np.uint8, copy=True)
        where = np.flatnonzero(labelled)  # flat pixel indices: cheaper than 2-D index tuples
        pal = palette[class_mask.reshape(-1)[where]].astype(np.uint16)
        flat = prev.reshape(-1, 3)
        flat[where] = _blend_table(float(alpha)).ravel()[(pal << 8) | flat[where]]
    else:
        prev = palette[class_mask]
    if instance_mask is not None:
        edge = np.zeros(instance_mask.shape, dtype=bool)
        edge[:, 1:] |= instance_mask[:, 1:] != instance_mask[:, :-1]
        edge[1:, :] |= instance_mask[1:, :] != instance_mask[:-1, :]
        prev[edge] = 255
    return prev
