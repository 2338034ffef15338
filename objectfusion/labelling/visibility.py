"""Which targets a render of the labelled map shows, and instance relabelling after merges.

Rendered visibility: a target should be visible from a pose when a good part of its labelled
surfels are the front-most surfel of some pixel of the map rendered at that pose (in the image and
not hidden by anything in front of it). The fraction is per target: (its labelled surfels in the
render) / (its labelled surfels in the map). O(surfels + pixels), numpy, no loops.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np
import torch

from objectfusion.labelling.label_fusion import BACKGROUND, LabelState


def _np(x) -> np.ndarray:
    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


def labelled_instances(state: LabelState, min_probability: float) -> np.ndarray:
    """(N,) int64 target id of each surfel whose most probable label is a class with probability
    >= ``min_probability`` (the surfels that make up objects), 0 elsewhere."""
    inst = _np(state.instance)[:, 0].astype(np.int64)
    top = _np(state.top)[:, 0].astype(np.int64)
    prob = _np(state.top_p)[:, 0].astype(np.float32)
    ok = (inst > 0) & (top < BACKGROUND) & (prob >= np.float32(min_probability))
    return np.where(ok, inst, 0)


def rendered_target_fractions(state: LabelState, index, min_probability: float = 0.5,
                              instances: np.ndarray | None = None) -> dict[int, float]:
    """{target id: fraction of its labelled surfels that appear in the render} for every target
    with labelled surfels. index: HxW surfel ids of the render (torch or numpy, -1 = none).
    instances: :func:`labelled_instances` of ``state``, when the caller has it already."""
    inst = labelled_instances(state, min_probability) if instances is None else instances
    if not (inst > 0).any():
        return {}
    idx = _np(index).reshape(-1)
    idx = idx[(idx >= 0) & (idx < len(inst))]
    shown = np.zeros(len(inst), dtype=bool)
    shown[idx] = True
    n = int(inst.max()) + 1
    total = np.bincount(inst, minlength=n)
    seen = np.bincount(inst[shown], minlength=n)
    ids = np.flatnonzero(total[1:]) + 1
    return {int(t): float(seen[t] / total[t]) for t in ids}


def rendered_instance_image(state: LabelState, index, min_probability: float = 0.5,
                            instances: np.ndarray | None = None) -> np.ndarray:
    """HxW int64: the target id of the labelled surfel each pixel of the render shows (0 where it
    shows none, an unlabelled surfel or background). index: HxW surfel rows of the render (torch or
    numpy, -1 = none). instances: :func:`labelled_instances` of ``state``, when the caller has it
    already. One gather."""
    inst = labelled_instances(state, min_probability) if instances is None else instances
    idx = _np(index)
    ok = (idx >= 0) & (idx < len(inst))
    return np.where(ok, inst[np.where(ok, idx, 0)], 0) if len(inst) else np.zeros(idx.shape, dtype=np.int64)


def relabel_instances(state: LabelState, mapping: Mapping[int, int]) -> None:
    """Give the surfels of each target id ``old`` the id ``mapping[old]`` (in place, one lookup)."""
    if not mapping:
        return
    inst = state.instance
    hi = max(int(inst.max()) if inst.numel() else 0, *mapping.keys(), *mapping.values()) + 1
    lut = torch.arange(hi, dtype=inst.dtype, device=inst.device)
    for old, new in mapping.items():
        lut[int(old)] = int(new)
    # chains (a -> b -> c) resolve in a few passes
    for _ in range(len(mapping)):
        nxt = lut[lut.long()]
        if torch.equal(nxt, lut):
            break
        lut = nxt
    inst.copy_(lut[inst.long()])
