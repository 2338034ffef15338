"""The render snapshot a semantic job carries (issue 15: the semantic stage off the loop's thread).

When a frame is selected, the loop renders the map at its pose once: the index map of all
surfels ("global" segmentation, the labeller's input and the target map's visibility test), the
rendered world positions, and the index map of the active surfels ("active" segmentation). The
worker labels against this snapshot while the loop goes on; the loop later fuses the labels and
segments the frame from the same snapshot.

Synchronously nothing changes the map between the snapshot and its use, so the index maps hold
the map's rows. Asynchronously the map changes in between, so they hold stable surfel ids
(:class:`~objectfusion.labelling.surfel_ids.SurfelIds`), turned back into rows when applied;
surfels removed meanwhile drop out (their pixels read as no surfel).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

from surfels.render import render_map

from objectfusion.labelling.labeller import LabelObservations
from objectfusion.labelling.surfel_ids import SurfelIds


@dataclass
class MapView:
    """index: HxW surfel ids of the whole map's render (-1 none; rows of the map at the snapshot
    when ``ids`` is None, stable ids otherwise); vertex: HxWx3 float32 world metres of the
    rendered surfels; active: the same as ``index`` for the render of the active surfels only
    (None when not asked for); all at the map's (fusion) resolution. Torch tensors in rows, numpy
    arrays in stable ids."""

    index: Any
    vertex: Any
    active: Any
    ids: Optional[SurfelIds] = None

    def rows(self, ids, surfel_map) -> Any:
        """Ids of this view (any shape) as rows of ``surfel_map`` now (-1 where the surfel is gone)."""
        return ids if self.ids is None else self.ids.rows_of(surfel_map, ids)


def take_view(slam, pose: np.ndarray, with_active: bool, ids: Optional[SurfelIds]) -> tuple[MapView, Any]:
    """Render ``slam``'s map at ``pose`` (4x4 T_wc, metres) at the map's resolution, all surfels
    and (``with_active``) the active ones; with ``ids`` the view holds stable ids. Returns the view
    and the whole render's index map in rows (for what the loop's thread reads of the map now)."""
    K_map = slam.fuse_intrinsics
    splat = slam.config.render.view_splat_max
    render = render_map(slam.map, pose, K_map, splat_max=splat)
    active = render_map(slam.map, pose, K_map, mask=slam.active_mask(), splat_max=splat).index if with_active else None
    if ids is None:
        return MapView(render.index, render.vertex, active), render.index
    ids.assign(slam.map)
    return (MapView(ids.ids_of(slam.map, render.index), render.vertex.cpu().numpy(),
                    None if active is None else ids.ids_of(slam.map, active), ids), render.index)


@dataclass
class LabelFollowUp:
    """What the worker computed after the target-map update for one job: the moving targets'
    records (DynamicTracks.update), the static boxes' label observations (None when no box
    selected a surfel; rows are the view's ids)."""

    dynamic: list = field(default_factory=list)
    observations: Optional[LabelObservations] = None
