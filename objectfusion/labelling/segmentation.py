"""Segmentation by reprojection: class and instance masks from a render of the labelled map.

The caller renders the map from the frame's pose ("global": all surfels; "active": the active
surfels only, the paper's two strategies) and passes the render's index map; each pixel takes the
label of the surfel it sees.
"""

from __future__ import annotations

import colorsys

import numpy as np
import torch

from objectfusion.labelling.config import SegmentationConfig
from objectfusion.labelling.label_fusion import BACKGROUND, NUM_CLASSES, LabelState


def surfel_classes(state: LabelState, rows: torch.Tensor, cfg: SegmentationConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Per row: (class_id + 1 as uint8, 0 = background / unlabelled; instance id int32, 0 = none).

    A surfel counts as background when its most probable label is background or none, has
    probability below ``cfg.min_probability``, or its lambda is below ``cfg.min_lambda``.
    """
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
    torch or numpy) and the map's label state. Three gathers per pixel (the cached top label)."""
    cfg = cfg or SegmentationConfig()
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


def colorize(class_mask: np.ndarray, instance_mask: np.ndarray | None = None, image: np.ndarray | None = None,
             alpha: float = 0.6) -> np.ndarray:
    """HxWx3 uint8 RGB preview: class colours (instance boundaries drawn white when given),
    blended over ``image`` (HxWx3 uint8 RGB) with weight ``alpha`` where labelled."""
    prev = class_palette()[class_mask]
    labelled = class_mask > 0
    if image is not None:
        blend = (alpha * prev + (1 - alpha) * image).astype(np.uint8)
        prev = np.where(labelled[..., None], blend, image)
    if instance_mask is not None:
        edge = np.zeros(instance_mask.shape, dtype=bool)
        edge[:, 1:] |= instance_mask[:, 1:] != instance_mask[:, :-1]
        edge[1:, :] |= instance_mask[1:, :] != instance_mask[:-1, :]
        prev[edge] = 255
    return prev
