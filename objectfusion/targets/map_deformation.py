"""Move the global targets' 3D anchors with a loop closure's map deformation.

A loop closure (``surfels.loop_closure``) deforms the surfel map; label probabilities and instance
ids live in the map's channels and move with their surfels by construction. A target's anchor
(``center_w``, its world-axis-aligned box) lives outside the map, so the pipeline applies each
:class:`surfels.loop_closure.MapDeformation` here: a target with surfels of its instance moves by
their mean displacement (it moves with its surfels); one without moves with the deformation
graph at its centre. The box's extent is kept (a closure corrects drift of centimetres and a few
degrees; the next labelling pass recomputes the box from the moved surfels anyway).
"""

from __future__ import annotations

import numpy as np
import torch

from objectfusion.targets.target_map import GlobalTargetMap


def apply_map_deformation(targets: GlobalTargetMap, deformation, instance: torch.Tensor | None) -> int:
    """Move every anchored target of ``targets`` with ``deformation`` (a
    ``surfels.loop_closure.MapDeformation``). instance: (N,) or (N, 1) int target id per surfel of
    the deformed map (0 = none), or None when the map carries no labels. Returns how many targets
    moved."""
    moved = 0
    inst = None if instance is None else instance.reshape(-1)
    if inst is not None and len(inst) != len(deformation.surfel_displacement):
        raise ValueError(f"apply_map_deformation: {len(inst)} instance ids but the deformation moved "
                         f"{len(deformation.surfel_displacement)} surfels")
    for t in targets.targets:
        if t.center_w is None:
            continue
        rows = None if inst is None else (inst == int(t.id))
        if rows is not None and bool(rows.any()):
            shift = deformation.displacement(rows)
        else:
            shift = deformation.deform_points(t.center_w[None])[0] - np.asarray(t.center_w, np.float64)
        t.center_w = np.asarray(t.center_w, np.float64) + shift
        moved += 1
    return moved
