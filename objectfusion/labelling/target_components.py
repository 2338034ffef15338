"""Keep, per target, the spatially connected piece of its surfels that holds most of them.

A target's surfels are those whose instance channel carries its id. Labelling mistakes put that
id on far-away surfels too (a box that slid onto the wall behind, a chair's box that swept up the
floor two metres away); a box taken over all of them is far too large (TUM sample: a chair box
3.6 m wide, the front monitor's box reaching the back wall), which then breaks association, merge
and the reported 3D box. The object itself is one connected piece of surface, so the geometry of
a target is taken from its largest connected component.

Connectivity is on a voxel grid: surfels of one target fall into voxels of ``voxel`` metres; two
occupied voxels of the same target that touch (26-neighbourhood) are connected. Gaps of less than
about one voxel are thus bridged (a monitor's stand and screen, a chair's seat and back), larger
gaps separate. Cost: one sort of the labelled surfels' voxel keys and one Kd-tree over the
occupied voxels (thousands), vectorised; no loop over surfels or targets.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

# 26-neighbourhood of integer voxel coordinates: the farthest touching voxel is sqrt(3) away.
_TOUCH_RADIUS = 1.75


def main_component_mask(positions: np.ndarray, target_of: np.ndarray, voxel: float) -> np.ndarray:
    """(N,) bool: True for the surfels of each target (``target_of`` > 0) that lie in the target's
    connected component (voxel size ``voxel`` metres, 26-neighbourhood) with most surfels; False
    for the other pieces and for surfels without target (``target_of`` <= 0). Ties between
    equally large components go to the one found first (lower voxel key). positions: (N, 3)
    world metres; target_of: (N,) int target ids."""
    target_of = np.asarray(target_of).reshape(-1)
    n = len(target_of)
    keep = np.zeros(n, dtype=bool)
    has = np.flatnonzero(target_of > 0)
    if len(has) == 0:
        return keep
    if not voxel > 0:
        raise ValueError(f"main_component_mask: voxel must be > 0 metres, got {voxel}")
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)[has]
    tid = target_of[has].astype(np.int64)
    v = np.floor(pos / voxel).astype(np.int64)
    v -= v.min(axis=0)
    # one int64 key per (target, voxel): dense rank of the target id, then the voxel coordinates
    tids, t_rank = np.unique(tid, return_inverse=True)
    bits = max(int(v.max()).bit_length(), 1)
    if bits * 3 + max(int(len(tids)).bit_length(), 1) > 62:  # a huge map: fall back to rows
        key_rows = np.column_stack([t_rank, v])
        uniq, inv, cnt = np.unique(key_rows, axis=0, return_inverse=True, return_counts=True)
        u_rank, u_vox = uniq[:, 0], uniq[:, 1:]
    else:
        key = (((t_rank << bits) | v[:, 0]) << bits | v[:, 1]) << bits | v[:, 2]
        ukey, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
        mask = (1 << bits) - 1
        u_vox = np.column_stack([(ukey >> (2 * bits)) & mask, (ukey >> bits) & mask, ukey & mask])
        u_rank = ukey >> (3 * bits)
    inv = inv.reshape(-1)
    # the target rank as a 4th coordinate, spaced wider than the touch radius: voxels of
    # different targets are never neighbours
    pts = np.column_stack([u_vox.astype(np.float64), u_rank.astype(np.float64) * 4.0 * _TOUCH_RADIUS])
    pairs = cKDTree(pts).query_pairs(_TOUCH_RADIUS, output_type="ndarray")
    m = len(pts)
    graph = coo_matrix((np.ones(len(pairs), dtype=np.int8), (pairs[:, 0], pairs[:, 1])), shape=(m, m))
    n_comp, comp = connected_components(graph, directed=False)
    mass = np.bincount(comp, weights=cnt, minlength=n_comp)
    comp_rank = np.zeros(n_comp, dtype=np.int64)
    comp_rank[comp] = u_rank
    # per target, the component with most surfels: sort by (target, -mass), take the first
    order = np.lexsort((-mass, comp_rank))
    first = np.r_[True, comp_rank[order][1:] != comp_rank[order][:-1]]
    best = np.zeros(n_comp, dtype=bool)
    best[order[first]] = True
    keep[has] = best[comp][inv]
    return keep
