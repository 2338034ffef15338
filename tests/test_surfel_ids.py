"""Stable surfel ids (objectfusion.labelling.surfel_ids): ids survive the map's compaction and
appends, and turn back into the rows the surfels have now (the asynchronous semantic stage)."""

from __future__ import annotations

import numpy as np
import torch

from surfels.map import SurfelMap

from objectfusion.labelling.surfel_ids import UID_CHANNEL, SurfelIds


def _append(m: SurfelMap, xs) -> None:
    xs = torch.as_tensor(xs, dtype=torch.float32)
    n = len(xs)
    pos = torch.stack([xs, torch.zeros(n), torch.ones(n)], 1)
    m.append(pos, torch.tensor([[0.0, 0.0, -1.0]]).repeat(n, 1), torch.zeros(n, 3), torch.full((n,), 0.01),
             torch.ones(n), 0)


def test_ids_follow_surfels_through_removal_and_appends():
    m = SurfelMap(capacity=8)
    _append(m, [0, 1, 2, 3, 4])
    ids = SurfelIds()
    assert ids.assign(m).tolist() == [0, 1, 2, 3, 4]
    # A render snapshot: pixels see rows 4, 1, none, 3.
    snap = ids.ids_of(m, np.array([[4, 1], [-1, 3]]))
    assert snap.tolist() == [[4, 1], [-1, 3]]
    # The loop goes on: rows 0 and 3 are removed (x = 0, 3), two surfels are appended (x = 5, 6).
    m.remove(torch.tensor([True, False, False, True, False]))
    _append(m, [5, 6])
    assert m.channel(UID_CHANNEL).tolist() == [1, 2, 4, -1, -1]
    rows = ids.rows_of(m, snap)
    # id 4 (x = 4) is row 2 now, id 1 (x = 1) row 0, id 3 was removed.
    assert rows.tolist() == [[2, 0], [-1, -1]]
    assert m.position[rows[0], 0].tolist() == [4.0, 1.0]
    # New surfels get new ids, never reused ones.
    assert ids.assign(m).tolist() == [1, 2, 4, 5, 6]
    assert ids.rows_of(m, np.array([6, 5, 0])).tolist() == [4, 3, -1]


def test_next_id_is_recovered_from_the_map_after_a_restore():
    m = SurfelMap(capacity=8)
    _append(m, [0, 1, 2])
    SurfelIds().assign(m)
    m.remove(torch.tensor([False, False, True]))
    _append(m, [7])
    # A resumed run: the channel came back with the map, no snapshot is in flight (a checkpoint
    # holds none), so an id of a surfel removed before the checkpoint may be given again.
    fresh = SurfelIds()
    assert fresh.assign(m).tolist() == [0, 1, 2]
    assert fresh.rows_of(m, np.array([2, 1])).tolist() == [2, 1]
