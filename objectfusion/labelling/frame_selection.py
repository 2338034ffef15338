"""Algorithm 3 for all boxes of a frame at once: the batched form of ``labeller.select_box_surfels``.

Same decisions as calling ``select_box_surfels`` box after box with the same random generator
(``tests/test_segmentation_labeller.py`` checks it on ray-cast scenes), at a fraction of the
cost: a box holds only a few hundred grid samples, so the per-box version spends its time in the
fixed cost of ~100 small numpy / scipy calls per box. Here the work is done once per frame over
the samples and pixels of all boxes, tagged with their box number:

- the sample grids of all boxes are gathered with one fancy index;
- the cluster radius of every box (a quantile of its grid spacing) comes from one np.partition
  of that box's spacings;
- Algorithm 4: the radius pairs come from one Kd-tree per box at that box's radius (measured:
  1.9 ms for 10 boxes against 2.9 ms for one 4-D tree over all boxes with the box number as a
  far-apart 4th coordinate, which also needs a per-box radius filter afterwards), then ONE
  connected-components call over the samples of all boxes;
- the "box_fit" / "largest" cluster choice is scored per component and maxed per box;
- every pixel of every box inherits its grid sample's decision in one pass.

The border-seeded RANSAC (``plane_ransac.fit_planes_border_seeded``) draws its hypotheses from
the caller's generator box after box, in the order of the per-box reference, and scores them with
one small matrix product per box.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from objectfusion.labelling.config import LabellingConfig
from objectfusion.labelling.plane_ransac import PlaneFit, fit_planes_border_seeded, row_norms


@dataclass
class FrameSelection:
    """Which surfels the boxes of one frame label, as flat entries (one per box pixel that takes
    a decision; a surfel repeats once per pixel and box that sees it).

    rows:      (E,) int64 surfel rows.
    box:       (E,) int64 number of the box (position in the list passed in).
    is_object: (E,) bool True = object evidence of that box, False = background evidence.
    planes:    per box the removed plane or None.
    pixel:     (E,) int64 flat pixel index (row * W + column) of each entry, or None.
    vertex:    the HxWx3 vertex map the entries were read from (world metres; a reference, not a
               copy), or None: with ``pixel`` it gives each entry's 3D point.

    Entries are ordered box by box, each box's in row-major pixel order (``box_rows`` gives the
    lists of the per-box ``select_box_surfels(..., unique=False)``).
    """

    rows: np.ndarray
    box: np.ndarray
    is_object: np.ndarray
    planes: list[PlaneFit | None]
    pixel: np.ndarray | None = None
    vertex: np.ndarray | None = None

    def box_rows(self, b: int) -> tuple[np.ndarray, np.ndarray]:
        """(object rows, background rows) of box ``b``, non-unique, in pixel order."""
        mine = self.box == b
        return self.rows[mine & self.is_object], self.rows[mine & ~self.is_object]


def nested_boxes(boxes_xyxy: np.ndarray, fraction: float) -> np.ndarray:
    """(B, B) bool: [a, b] = box a has at least ``fraction`` of its area inside box b (a != b).
    boxes_xyxy: (B, 4) pixels (x0, y0, x1, y1)."""
    xy = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
    iw = np.clip(np.minimum(xy[:, None, 2], xy[None, :, 2]) - np.maximum(xy[:, None, 0], xy[None, :, 0]), 0, None)
    ih = np.clip(np.minimum(xy[:, None, 3], xy[None, :, 3]) - np.maximum(xy[:, None, 1], xy[None, :, 1]), 0, None)
    area = np.maximum((xy[:, 2] - xy[:, 0]) * (xy[:, 3] - xy[:, 1]), 1e-9)
    out = iw * ih >= fraction * area[:, None]
    np.fill_diagonal(out, False)
    return out


def other_box_mask(boxes_xyxy, fraction: float) -> np.ndarray:
    """(B, B) bool: [b, c] = box c counts against box b's exclusivity: c != b and c does not
    contain b (``nested_boxes``). A sample of box b inside such a box is not exclusive to b."""
    xy = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
    out = ~nested_boxes(xy, fraction)
    np.fill_diagonal(out, False)
    return out


def exclusive_samples(uv: np.ndarray, others_xyxy: np.ndarray) -> np.ndarray:
    """(N,) bool: pixel (u, v) of each sample lies in none of the boxes others_xyxy (M, 4)."""
    out = np.ones(len(uv), dtype=bool)
    for x0, y0, x1, y1 in np.asarray(others_xyxy, dtype=np.float64).reshape(-1, 4):
        out &= ~((uv[:, 0] >= x0) & (uv[:, 0] < x1) & (uv[:, 1] >= y0) & (uv[:, 1] < y1))
    return out


@dataclass
class _Plan:
    """Integer geometry of one box: the shrunk float box, the pixels it labels [r0:r1, c0:c1],
    the region read [f0:f1, e0:e1] (box + seeding ring) and its sample grid (stride s, first
    sample at offset o, gh x gw samples)."""

    box: tuple[float, float, float, float]
    c0: int
    r0: int
    c1: int
    r1: int
    e0: int
    f0: int
    s: int
    o: int
    gh: int
    gw: int


def _plan(box_xyxy, h_img: int, w_img: int, cfg: LabellingConfig) -> _Plan | None:
    """The same integer geometry as ``select_box_surfels`` (None: box too small)."""
    x0, y0, x1, y1 = box_xyxy
    sh = cfg.box_shrink_px
    x0, y0, x1, y1 = x0 + sh, y0 + sh, x1 - sh, y1 - sh
    c0, r0 = max(0, int(math.floor(x0))), max(0, int(math.floor(y0)))
    c1, r1 = min(w_img, int(math.ceil(x1))), min(h_img, int(math.ceil(y1)))
    if c1 - c0 < 2 or r1 - r0 < 2:
        return None
    band = max(cfg.ransac.border_band_min_px, cfg.ransac.border_band_fraction * min(x1 - x0, y1 - y0))
    e0, f0 = max(0, int(math.floor(x0 - band))), max(0, int(math.floor(y0 - band)))
    e1, f1 = min(w_img, int(math.ceil(x1 + band))), min(h_img, int(math.ceil(y1 + band)))
    s = max(1, math.ceil(math.sqrt((r1 - r0) * (c1 - c0) / max(1, cfg.max_samples_per_box))))
    o = s // 2
    gh, gw = len(range(f0 + o, f1, s)), len(range(e0 + o, e1, s))
    return _Plan((x0, y0, x1, y1), c0, r0, c1, r1, e0, f0, s, o, gh, gw)


def _blocks(counts: np.ndarray, widths: np.ndarray):
    """For blocks of ``counts[b]`` cells laid out row-major with ``widths[b]`` columns, one after
    the other: (block of each cell, row in its block, column in its block, block start)."""
    start = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    blk = np.repeat(np.arange(len(counts)), counts)
    local = np.arange(int(counts.sum()), dtype=np.int64) - start[blk]
    return blk, local // widths[blk], local % widths[blk], start


def _first_max_per_block(values: np.ndarray, block: np.ndarray, n_blocks: int) -> np.ndarray:
    """Per block, the index of its first maximal value (values sorted by block, every block
    non-empty); np.argmax per block, vectorised."""
    starts = np.flatnonzero(np.r_[True, block[1:] != block[:-1]])
    best = np.zeros(n_blocks, dtype=values.dtype)
    best[block[starts]] = np.maximum.reduceat(values, starts)
    hit = np.flatnonzero(values == best[block])
    first = np.r_[True, block[hit][1:] != block[hit][:-1]]
    out = np.full(n_blocks, -1, dtype=np.int64)
    out[block[hit][first]] = hit[first]
    return out


def select_frame_surfels(index: np.ndarray, vertex: np.ndarray, boxes_xyxy: Sequence, cfg: LabellingConfig,
                         rng: np.random.Generator) -> FrameSelection:
    """Algorithm 3 for every box of a render at once: index HxW int64 surfel ids (-1 none),
    vertex HxWx3 world metres, boxes (x0, y0, x1, y1) pixels. Identical to calling
    ``select_box_surfels(index, vertex, box, cfg, rng, unique=False)`` box after box."""
    h_img, w_img = index.shape
    n_box = len(boxes_xyxy)
    planes: list[PlaneFit | None] = [None] * n_box
    empty = FrameSelection(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, bool), planes)
    plans = {b: p for b, p in ((b, _plan(bx, h_img, w_img, cfg)) for b, bx in enumerate(boxes_xyxy)) if p is not None}
    if not plans:
        return empty
    cc = cfg.cluster

    # --- sample grids of all boxes, one gather -----------------------------------------------
    def grids(ids):
        P = [plans[b] for b in ids]
        gh = np.array([p.gh for p in P], np.int64)
        gw = np.array([p.gw for p in P], np.int64)
        blk, li, lj, start = _blocks(gh * gw, np.maximum(gw, 1))
        s = np.array([p.s for p in P], np.int64)[blk]
        prow = np.array([p.f0 + p.o for p in P], np.int64)[blk] + li * s
        pcol = np.array([p.e0 + p.o for p in P], np.int64)[blk] + lj * s
        return P, gh, gw, blk, li, lj, start, prow, pcol

    index_flat = index.reshape(-1)
    vertex_flat = vertex.reshape(-1, 3)
    ids = sorted(plans)
    P, gh, gw, blk, li, lj, start, prow, pcol = grids(ids)
    g_idx = index_flat[prow * w_img + pcol]
    box = np.array([p.box for p in P], np.float64)  # shrunk float boxes (x0, y0, x1, y1)
    g_u, g_v = pcol.astype(np.float64), prow.astype(np.float64)
    g_valid = g_idx >= 0
    g_in = (g_v >= box[blk, 1]) & (g_v < box[blk, 3]) & (g_u >= box[blk, 0]) & (g_u < box[blk, 2])
    enough = np.bincount(blk, weights=g_valid & g_in, minlength=len(ids)) >= max(3, cc.min_cluster_size)
    if not enough.all():  # boxes with too few samples label nothing (and draw no RANSAC samples)
        ids = [b for b, e in zip(ids, enough) if e]
        if not ids:
            return empty
        P, gh, gw, blk, li, lj, start, prow, pcol = grids(ids)
        g_idx = index_flat[prow * w_img + pcol]
        box = box[enough]
        g_u, g_v = pcol.astype(np.float64), prow.astype(np.float64)
        g_valid = g_idx >= 0
        g_in = (g_v >= box[blk, 1]) & (g_v < box[blk, 3]) & (g_u >= box[blk, 0]) & (g_u < box[blk, 2])
    nb = len(ids)
    # np.take / np.compress along axis 0 for (M, 3) rows throughout: the same rows, ~4x (index)
    # and ~6x (mask) cheaper than fancy / boolean indexing of a 2-D array.
    g_ver = np.take(vertex_flat, prow * w_img + pcol, axis=0).astype(np.float64)
    # The boxes each box's exclusivity is counted against (all boxes passed in, as per box).
    xy_all = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
    others = other_box_mask(xy_all, cfg.nested_fraction)

    # --- cluster radius per box: spacing_factor x a quantile of the grid-neighbour spacing ----
    ok = g_valid & g_in
    flat = np.arange(len(blk))
    down = flat[(li < gh[blk] - 1)]
    down = down[ok[down] & ok[down + gw[blk[down]]]]
    right = flat[(lj < gw[blk] - 1)]
    right = right[ok[right] & ok[right + 1]]
    a = np.concatenate([down + gw[blk[down]], right + 1])
    pair0 = np.concatenate([down, right])
    spacing = row_norms(np.take(g_ver, a, axis=0) - np.take(g_ver, pair0, axis=0))
    sp_box = blk[pair0]
    radius = np.full(nb, float(cc.radius_m))
    if spacing.size:
        n_sp = np.bincount(sp_box, minlength=nb)
        has = n_sp > 0
        kth = np.minimum(n_sp - 1, (cc.spacing_quantile * (n_sp - 1)).astype(np.int64))
        # The kth smallest spacing of each box by np.partition of its own values (the same order
        # statistic as a (box, spacing) lexsort of all pairs, ~5x cheaper): the vertical pairs,
        # then the horizontal ones, are each in flat sample order, hence grouped by box.
        n_down = len(down)
        cut_d = np.searchsorted(sp_box[:n_down], np.arange(nb + 1))
        cut_r = n_down + np.searchsorted(sp_box[n_down:], np.arange(nb + 1))
        q = np.array([np.partition(np.concatenate([spacing[cut_d[j]:cut_d[j + 1]], spacing[cut_r[j]:cut_r[j + 1]]]),
                                   kth[j])[kth[j]] for j in np.flatnonzero(has)], dtype=np.float64)
        radius[has] = np.maximum(radius[has], cc.spacing_factor * q)

    # --- the valid samples (row-major per box) and their image-grid edges ---------------------
    sample = np.flatnonzero(g_valid)
    pts, s_box = np.take(g_ver, sample, axis=0), blk[sample]
    uv = np.stack([g_u[sample], g_v[sample]], axis=1)
    s_in = g_in[sample]
    n_pts = np.bincount(s_box, minlength=nb)
    p_start = np.concatenate([[0], np.cumsum(n_pts)[:-1]])
    num = np.full(len(blk), -1, dtype=np.int64)
    num[sample] = np.arange(len(sample))
    edges = np.zeros((0, 2), np.int64)
    if cc.grid_edge_max_m > 0:
        r_all = flat[lj < gw[blk] - 1]
        d_all = flat[li < gh[blk] - 1]
        e = np.concatenate([np.stack([num[r_all], num[r_all + 1]], 1), np.stack([num[d_all], num[d_all + gw[blk[d_all]]]], 1)])
        e = np.compress((e[:, 0] >= 0) & (e[:, 1] >= 0), e, axis=0)
        edges = np.compress(row_norms(np.take(pts, e[:, 0], axis=0) - np.take(pts, e[:, 1], axis=0)) <= cc.grid_edge_max_m, e, axis=0)

    # --- border-seeded RANSAC (the generator's draws stay in box order) ------------------------
    inlier = np.zeros(len(sample), dtype=bool)
    for j, plane in enumerate(fit_planes_border_seeded(pts, uv, n_pts, box, cfg.ransac, rng)):
        planes[ids[j]] = plane
        if plane is not None:
            inlier[p_start[j]:p_start[j] + n_pts[j]] = plane.inliers

    # --- Algorithm 4: a Kd-tree per box, one connected-components call over all boxes -------
    if cc.selection == "largest":
        cand = s_in & ~inlier
    elif cc.selection == "box_fit":
        cand = ~inlier
    else:
        raise ValueError(f"ClusterConfig.selection: expected 'largest' or 'box_fit', got {cc.selection!r}")
    if cc.backend != "scipy":
        raise ValueError(f"frame-batched clustering supports ClusterConfig.backend 'scipy', got {cc.backend!r}")
    rest = np.flatnonzero(cand)
    obj = np.zeros(len(sample), dtype=bool)
    if len(rest):
        r_box = s_box[rest]
        pts_rest = np.take(pts, rest, axis=0)
        n_rest = np.bincount(r_box, minlength=nb)
        r_start = np.concatenate([[0], np.cumsum(n_rest)[:-1]])
        pairs = [np.zeros((0, 2), np.int64)]
        for j in np.flatnonzero(n_rest > 1):
            sl = slice(r_start[j], r_start[j] + n_rest[j])
            # Unbalanced, uncompacted tree: cheaper to build for a few hundred points; the pair set
            # (all that the components depend on) is the same whatever the tree layout.
            tree = cKDTree(pts_rest[sl], balanced_tree=False, compact_nodes=False)
            pairs.append(tree.query_pairs(float(radius[j]), output_type="ndarray") + r_start[j])
        pairs = np.concatenate(pairs)
        remap = np.full(len(sample), -1, dtype=np.int64)
        remap[rest] = np.arange(len(rest))
        ge = remap[edges]
        ge = np.compress((ge[:, 0] >= 0) & (ge[:, 1] >= 0), ge, axis=0)
        allp = np.concatenate([pairs.reshape(-1, 2), ge])
        m = len(rest)
        # float64 weights: connected_components converts the graph to float64 anyway (one copy less).
        graph = coo_matrix((np.ones(len(allp), dtype=np.float64), (allp[:, 0], allp[:, 1])), shape=(m, m))
        # Components are numbered in order of their first node, so those of one box are
        # consecutive and in the same order as in a per-box call.
        n_comp, labels = connected_components(graph, directed=False)
        comp_box = np.zeros(n_comp, dtype=np.int64)
        comp_box[labels] = r_box
        size = np.bincount(labels, minlength=n_comp)
        if cc.selection == "largest":
            best = _first_max_per_block(size, comp_box, nb)
            good = best >= 0
            good[good] = size[best[good]] >= cc.min_cluster_size
            keep = good[r_box] & (labels == best[r_box])
        else:
            inside = s_in[rest]
            li_ = labels[inside]
            # exclusive_samples for every box at once: (R, B) "sample in box c" tests against all
            # boxes, masked by which boxes count against the sample's own box (the same boolean
            # tests as the per-box call, without its Python loop over boxes).
            uv_rest = np.take(uv, rest, axis=0)
            in_c = ((uv_rest[:, 0, None] >= xy_all[None, :, 0]) & (uv_rest[:, 0, None] < xy_all[None, :, 2])
                    & (uv_rest[:, 1, None] >= xy_all[None, :, 1]) & (uv_rest[:, 1, None] < xy_all[None, :, 3]))
            excl_s = ~(in_c & others[np.asarray(ids, dtype=np.int64)[r_box]]).any(axis=1)
            excl = np.bincount(li_, weights=excl_s[inside], minlength=n_comp) / np.maximum(
                np.bincount(li_, minlength=n_comp), 1)
            u, v = uv[rest, 0], uv[rest, 1]
            n_in = np.bincount(li_, minlength=n_comp)
            u0 = np.full(n_comp, np.inf)
            np.minimum.at(u0, li_, u[inside])
            u1 = np.full(n_comp, -np.inf)
            np.maximum.at(u1, li_, u[inside] + 1)
            v0 = np.full(n_comp, np.inf)
            np.minimum.at(v0, li_, v[inside])
            v1 = np.full(n_comp, -np.inf)
            np.maximum.at(v1, li_, v[inside] + 1)
            bx0, by0, bx1, by1 = (box[comp_box, k] for k in range(4))
            with np.errstate(invalid="ignore"):
                iw = np.clip(np.minimum(u1, bx1) - np.maximum(u0, bx0), 0, None)
                ih = np.clip(np.minimum(v1, by1) - np.maximum(v0, by0), 0, None)
                inter = np.nan_to_num(iw * ih)
                union = np.nan_to_num((u1 - u0) * (v1 - v0)) + (bx1 - bx0) * (by1 - by0) - inter
            fit = inter / np.maximum(union, 1e-9)
            contained = n_in / np.maximum(size, 1)
            weight = cc.exclusive_floor + (1.0 - cc.exclusive_floor) * excl
            score = np.where(n_in >= max(1, cc.min_cluster_size), n_in * fit ** 2 * contained ** 2 * weight ** 2, -1.0)
            best = _first_max_per_block(score, comp_box, nb)
            good = best >= 0
            good[good] = score[best[good]] >= 0
            chosen = np.zeros(n_comp, dtype=bool)
            chosen[best[good]] = True
            if cc.union_min_ratio > 0:  # the other parts of the object (clustering.box_fit_cluster_mask)
                ok_box = good[comp_box]
                ref = n_in[np.where(ok_box, best[comp_box], 0)]
                chosen |= (ok_box & (score >= 0) & (n_in >= cc.union_min_ratio * ref) & (contained >= cc.union_min_contained)
                           & (excl >= cc.union_min_exclusive))
            keep = chosen[labels] & inside
        obj[rest[keep]] = True
    g_obj = np.zeros(len(blk), dtype=bool)
    g_obj[sample[obj]] = True

    # --- every pixel of every box inherits its cell's grid sample decision ---------------------
    ph = np.array([p.r1 - p.r0 for p in P], np.int64)
    pw = np.array([p.c1 - p.c0 for p in P], np.int64)
    # Per box: the cell of each pixel row / column (small vectors), the box's pixels by slicing.
    cells, idx, ver, pix = [], [], [], []
    for j, p in enumerate(P):
        # (integer clip by minimum / maximum: np.clip's Python wrapper costs more than the work)
        ci = np.minimum(np.maximum((np.arange(p.r0, p.r1) - p.f0) // p.s, 0), p.gh - 1)
        cj = np.minimum(np.maximum((np.arange(p.c0, p.c1) - p.e0) // p.s, 0), p.gw - 1)
        cells.append((start[j] + ci[:, None] * p.gw + cj[None, :]).ravel())
        pix.append((np.arange(p.r0, p.r1)[:, None] * w_img + np.arange(p.c0, p.c1)[None, :]).ravel())
        idx.append(index[p.r0:p.r1, p.c0:p.c1].ravel())
        ver.append(vertex[p.r0:p.r1, p.c0:p.c1].reshape(-1, 3))
    cell, idx, ver = np.concatenate(cells), np.concatenate(idx), np.concatenate(ver)
    xb = np.repeat(np.arange(nb), ph * pw)
    valid = idx >= 0
    close = g_valid[cell] & (row_norms(ver - np.take(g_ver, cell, axis=0)) <= cfg.inherit_radius_factor * radius[xb])
    on_plane = np.zeros(len(idx), dtype=bool)
    x_start = np.concatenate([[0], np.cumsum(ph * pw)[:-1]])
    g_inl = np.zeros(len(blk), dtype=bool)
    g_inl[sample[inlier]] = True
    for j in range(nb):
        plane = planes[ids[j]]
        if plane is not None:
            sl = slice(x_start[j], x_start[j] + ph[j] * pw[j])
            on_plane[sl] = plane.on_plane(ver[sl], cfg.ransac.distance_threshold_m, g_inl[cell[sl]])
    samp_obj = g_obj[cell]
    is_obj = valid & close & samp_obj & ~on_plane
    is_bg = valid & ~is_obj & (on_plane | (close & ~samp_obj))

    # Entries box by box, in pixel order.
    order = np.flatnonzero(is_obj | is_bg)
    box_ids = np.asarray(ids, dtype=np.int64)
    return FrameSelection(idx[order], box_ids[xb[order]], is_obj[order], planes, np.concatenate(pix)[order], vertex)
