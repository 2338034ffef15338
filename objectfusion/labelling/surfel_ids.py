"""Stable ids for the surfels of a map, so that work computed on a snapshot of a render can be
applied to the map after the SLAM loop changed it (the asynchronous semantic stage, issue 15).

The map's rows are not stable: every frame appends surfels at the end and removal compacts the
rows that stay (:meth:`surfels.map.SurfelMap.keep`, which keeps their order). A render's index
map names rows of the map at the time of the render. This module keeps one extra int64 channel,
``surfel_uid``: a surfel gets the next id when :meth:`SurfelIds.assign` first sees it, and keeps
it through compaction. Since rows only ever vanish or join at the end, unassigned rows are always
a suffix and the assigned ids increase with the row: ids order like rows (so the labeller's
selection, which only sorts and compares ids, gives the same decisions on ids as on rows), and
``searchsorted`` over the channel turns ids back into the rows they have now.

The channel is an ordinary map channel, so it is saved with the map and restored from a
checkpoint; the next id is recovered from the largest one in the map (ids need only be unique
among the snapshots in flight, and a checkpoint holds none).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

UID_CHANNEL = "surfel_uid"


class SurfelIds:
    """Assigns and looks up stable surfel ids on a map (a :class:`surfels.map.SurfelMap`; the
    ``surfel_uid`` channel is added when missing). Call from the thread that owns the map."""

    def __init__(self) -> None:
        self._next = 0

    @staticmethod
    def _column(surfel_map: Any) -> torch.Tensor:
        if not surfel_map.has_channel(UID_CHANNEL):
            surfel_map.add_channel(UID_CHANNEL, None, torch.int64, -1)
        return surfel_map.channel(UID_CHANNEL)

    def assign(self, surfel_map: Any) -> torch.Tensor:
        """Give every surfel without an id the next ids, in row order; returns the (N,) ids."""
        uid = self._column(surfel_map)
        n = int(uid.shape[0])
        n_assigned = int(torch.count_nonzero(uid >= 0))
        if n_assigned:
            if int(uid[n_assigned - 1]) < 0:
                raise RuntimeError("SurfelIds.assign: surfels without an id are not the map's last rows "
                                   "(the map reordered its rows)")
            self._next = max(self._next, int(uid[n_assigned - 1]) + 1)
        if n > n_assigned:
            uid[n_assigned:] = torch.arange(self._next, self._next + n - n_assigned, device=uid.device)
            self._next += n - n_assigned
        return uid

    def ids_of(self, surfel_map: Any, index) -> np.ndarray:
        """Ids (HxW int64, -1 = no surfel) of a render's index map (rows of the map as it is
        now, -1 none; torch or numpy). Call :meth:`assign` first."""
        uid = self._column(surfel_map)
        idx = index if isinstance(index, torch.Tensor) else torch.from_numpy(np.asarray(index))
        idx = idx.to(uid.device)
        if idx.numel() and int(idx.max()) >= int(uid.shape[0]):
            raise ValueError(f"SurfelIds.ids_of: index refers to row {int(idx.max())} of a map of {int(uid.shape[0])}")
        out = torch.where(idx >= 0, uid[idx.clamp(min=0)], torch.full_like(idx, -1))
        return out.cpu().numpy()

    def rows_of(self, surfel_map: Any, ids) -> np.ndarray:
        """The rows the surfels with ``ids`` (any shape, int64; -1 = none) have now, -1 for ids
        whose surfel was removed (or none)."""
        uid = self._column(surfel_map)
        n_assigned = int(torch.count_nonzero(uid >= 0))
        assigned = uid[:n_assigned]
        q = torch.from_numpy(np.ascontiguousarray(ids, dtype=np.int64)).to(uid.device)
        if n_assigned == 0:
            return np.full(q.shape, -1, dtype=np.int64)
        pos = torch.searchsorted(assigned, q.reshape(-1)).clamp(max=n_assigned - 1)
        found = (assigned[pos] == q.reshape(-1)) & (q.reshape(-1) >= 0)
        return torch.where(found, pos, torch.full_like(pos, -1)).reshape(q.shape).cpu().numpy()
