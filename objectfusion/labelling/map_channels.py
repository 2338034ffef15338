"""The one place that knows how the surfel map stores extra per-surfel channels.

The map (``surfels``) keeps named channels aligned with its surfels through removal and
compaction: ``add_channel(name, width, dtype, fill)`` and ``channel(name)`` -> (N, width) torch
view of the live surfels; positions as ``positions`` (N, 3) float32 world metres. If the map's
names differ, adapt them here only.
"""

from __future__ import annotations

from typing import Any

import torch

from objectfusion.labelling.label_fusion import EMPTY_ID, LabelState

LABEL_CHANNELS = ("label_ids", "label_probs", "label_instance", "label_lambda", "label_top", "label_top_p")


def _has_channel(surfel_map: Any, name: str) -> bool:
    has = getattr(surfel_map, "has_channel", None)
    if callable(has):
        return bool(has(name))
    try:
        surfel_map.channel(name)
        return True
    except (KeyError, ValueError, AttributeError):
        return False


def ensure_label_channels(surfel_map: Any, top_k: int = 4) -> None:
    """Create the label channels on the map if absent (fresh surfels: uniform, no instance, lambda 1)."""
    specs = {
        "label_ids": (top_k, torch.uint8, EMPTY_ID),
        "label_probs": (top_k, torch.float16, 0.0),
        "label_instance": (1, torch.int32, 0),
        "label_lambda": (1, torch.float16, 1.0),
        "label_top": (1, torch.uint8, EMPTY_ID),
        "label_top_p": (1, torch.float16, 0.0),
    }
    for name, (width, dtype, fill) in specs.items():
        if not _has_channel(surfel_map, name):
            surfel_map.add_channel(name, width, dtype, fill)


def label_state(surfel_map: Any) -> LabelState:
    """Views of the map's label channels (writes go to the map). Call again after the map changes
    size: the views cover the live surfels at the time of the call."""
    return LabelState(
        ids=surfel_map.channel("label_ids"),
        probs=surfel_map.channel("label_probs"),
        instance=surfel_map.channel("label_instance"),
        lam=surfel_map.channel("label_lambda"),
        top=surfel_map.channel("label_top"),
        top_p=surfel_map.channel("label_top_p"),
    )


def surfel_positions(surfel_map: Any) -> torch.Tensor:
    """(N, 3) float32 world positions of the live surfels, metres."""
    for name in ("positions", "position", "points"):
        value = getattr(surfel_map, name, None)
        if value is not None:
            return value() if callable(value) else value
    raise AttributeError(f"surfel_positions: {type(surfel_map).__name__} has no positions / position / points")
