"""Algorithm 3 of the paper: which surfels a box labels, and the per-frame label update.

For each fused box of the frame (Map_slam): take the surfels of the current view that project into
the box (read off the rendered index map), remove the dominant plane with the border-seeded RANSAC
(``plane_ransac``), keep the largest Euclidean cluster (``clustering``, Algorithm 4) as the object;
its surfels get the box's class evidence and target id, the other surfels of the box get background
evidence (eq. 16-18 in ``label_fusion``).

Speed: RANSAC and clustering run on a regular sample grid over the box (at most
``max_samples_per_box`` samples); every other pixel of the box inherits the decision of the grid
sample of its cell when its surfel lies within ``inherit_radius_factor`` x the cluster radius of
that sample's surfel (otherwise it is left alone this frame). ``select_box_surfels`` does this for
one box (the readable reference); ``SemanticLabeller.update`` runs the same decisions for all boxes
of the frame at once (``frame_selection.select_frame_surfels``), resolves the boxes' overlaps with
one sort and fuses in numpy: the per-frame cost is then a fixed ~100 numpy calls plus work
proportional to the samples and box pixels, instead of ~100 calls per box, and it does not depend
on torch's intra-op thread count (small torch ops on 2 threads cost 4-8x more CPU here).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import torch
from scipy.spatial import cKDTree

from objectfusion.labelling.clustering import box_fit_cluster_mask, largest_cluster_mask
from objectfusion.labelling.config import LabellingConfig
from objectfusion.labelling.label_fusion import BACKGROUND, NUM_CLASSES, LabelState, fuse_observations
from objectfusion.labelling.frame_selection import FrameSelection, exclusive_samples, nested_boxes, other_box_mask, select_frame_surfels
from objectfusion.labelling.plane_ransac import PlaneFit, fit_plane_border_seeded
from objectfusion.labelling.target_components import main_component_mask


@dataclass(frozen=True)
class LabelBox:
    """A fused box of the current frame: pixels (x0, y0, x1, y1), COCO class id, score in [0, 1],
    target (instance) id > 0."""

    x0: float
    y0: float
    x1: float
    y1: float
    class_id: int
    score: float
    target_id: int

    @property
    def xyxy(self) -> tuple[float, float, float, float]:
        return (self.x0, self.y0, self.x1, self.y1)


def as_label_box(box: Any) -> LabelBox:
    """Adapter (the one place that knows other records' field names): a LabelBox, or any record
    with ``xyxy`` (or x_left/y_top/width/height), ``class_id``, ``score`` and ``target_id`` (an
    attribute, or ``extras["target_id"]`` as on a ``detection.types.Detection``)."""
    if isinstance(box, LabelBox):
        return box
    if hasattr(box, "xyxy"):
        x0, y0, x1, y1 = box.xyxy
    elif hasattr(box, "x_left"):
        x0, y0, x1, y1 = box.x_left, box.y_top, box.x_left + box.width, box.y_top + box.height
    else:
        raise TypeError(f"as_label_box: {type(box).__name__} has neither xyxy nor x_left/y_top/width/height")
    tid = getattr(box, "target_id", None)
    if tid is None:
        tid = getattr(box, "extras", {}).get("target_id")
    if tid is None:
        raise TypeError(f"as_label_box: {type(box).__name__} carries no target_id (attribute or extras['target_id'])")
    cid = int(box.class_id)
    if not 0 <= cid < NUM_CLASSES:
        raise ValueError(f"as_label_box: class_id {cid} outside 0..{NUM_CLASSES - 1}")
    return LabelBox(float(x0), float(y0), float(x1), float(y1), cid, float(box.score), int(tid))


def _band_px(box_xyxy, cfg: LabellingConfig) -> float:
    x0, y0, x1, y1 = box_xyxy
    return max(cfg.ransac.border_band_min_px, cfg.ransac.border_band_fraction * min(x1 - x0, y1 - y0))


def _inside(uv: np.ndarray, box_xyxy) -> np.ndarray:
    x0, y0, x1, y1 = box_xyxy
    return (uv[:, 0] >= x0) & (uv[:, 0] < x1) & (uv[:, 1] >= y0) & (uv[:, 1] < y1)


def segment_box_points(points: np.ndarray, pixel_uv: np.ndarray, box_xyxy, cfg: LabellingConfig,
                       rng: np.random.Generator, radius_m: float | None = None) -> np.ndarray:
    """Object mask over N points for one box: the points whose pixel is in the box, minus the
    dominant plane (border-seeded RANSAC, seeded by the points in the ring just outside the box
    when the caller passes them), largest Euclidean cluster kept. (N,) bool, False outside the box.

    points: (N, 3) metres; pixel_uv: (N, 2) pixel (u, v); box_xyxy: (x0, y0, x1, y1) pixels;
    radius_m: cluster radius (default ``cfg.cluster.radius_m``).
    """
    points = np.asarray(points, dtype=np.float64)
    pixel_uv = np.asarray(pixel_uv, dtype=np.float64)
    band = _band_px(box_xyxy, cfg)
    x0, y0, x1, y1 = box_xyxy
    sel = np.flatnonzero(_inside(pixel_uv, (x0 - band, y0 - band, x1 + band, y1 + band)))
    out = np.zeros(len(points), dtype=bool)
    keep, _ = _object_among(points[sel], pixel_uv[sel], box_xyxy, cfg, rng, radius_m or cfg.cluster.radius_m)
    out[sel[keep]] = True
    return out


def _object_among(points, uv, box_xyxy, cfg: LabellingConfig, rng, radius, grid_edges=None, others_xyxy=None,
                  ) -> tuple[np.ndarray, PlaneFit | None]:
    """(mask of object points, removed plane or None) among points of the box and its ring;
    grid_edges: optional (E, 2) pairs of point indices also joined when clustering; others_xyxy:
    optional (M, 4) boxes against which exclusivity is counted ("box_fit")."""
    plane = fit_plane_border_seeded(points, uv, box_xyxy, cfg.ransac, rng)
    cc = cfg.cluster
    # "largest" clusters the box's own points (the paper); "box_fit" also the ring around the box,
    # to see which clusters continue outside it (intruders) and which stay inside (the object).
    cand = _inside(uv, box_xyxy) if cc.selection == "largest" else np.ones(len(points), dtype=bool)
    if plane is not None:
        cand &= ~plane.inliers
    rest = np.flatnonzero(cand)
    mask = np.zeros(len(points), dtype=bool)
    if len(rest):
        edges = None
        if grid_edges is not None and len(grid_edges):
            remap = np.full(len(points), -1, dtype=np.int64)
            remap[rest] = np.arange(len(rest))
            e = remap[grid_edges]
            edges = e[(e >= 0).all(axis=1)]
        if cc.selection == "largest":
            keep = largest_cluster_mask(points[rest], radius, cc.min_cluster_size, cc.backend, edges)
        elif cc.selection == "box_fit":
            excl = None if others_xyxy is None else exclusive_samples(uv[rest], others_xyxy)
            keep = box_fit_cluster_mask(points[rest], uv[rest], box_xyxy, radius, cc.min_cluster_size, cc.backend, edges,
                                        cc.union_min_ratio, cc.union_min_contained, excl, cc.exclusive_floor,
                                        cc.union_min_exclusive)
        else:
            raise ValueError(f"ClusterConfig.selection: expected 'largest' or 'box_fit', got {cc.selection!r}")
        mask[rest[keep]] = True
    return mask, plane


@dataclass
class BoxSelection:
    """Surfels of one box: ``object_rows`` get class evidence, ``background_rows`` background
    evidence ((M,) int64 unique surfel rows each, disjoint); ``plane`` the removed plane or None."""

    object_rows: np.ndarray
    background_rows: np.ndarray
    plane: PlaneFit | None
    # unique=False only: (M,) int64 flat pixel index (row * W + column) of each entry.
    object_pixels: np.ndarray | None = None
    background_pixels: np.ndarray | None = None


def select_box_surfels(index: np.ndarray, vertex: np.ndarray, box_xyxy, cfg: LabellingConfig,
                       rng: np.random.Generator, unique: bool = True, others_xyxy=None) -> BoxSelection:
    """Algorithm 3 for one box on a render: index HxW int64 surfel ids (-1 none), vertex HxWx3
    world metres, box (x0, y0, x1, y1) pixels (clipped to the image). The ring of the RANSAC
    border band around the box is read too (seeds only; it is never labelled).

    unique=False skips the de-duplication (rows then repeat once per pixel of a surfel, and a
    surfel may be in both lists): the caller resolves them, as ``SemanticLabeller.update`` does
    for all boxes at once.

    others_xyxy: optional (M, 4) the frame's other boxes that do not contain this one: grid
    samples inside them are not exclusive to this box (``ClusterConfig.exclusive_floor``)."""
    h_img, w_img = index.shape
    x0, y0, x1, y1 = box_xyxy
    sh = cfg.box_shrink_px
    x0, y0, x1, y1 = x0 + sh, y0 + sh, x1 - sh, y1 - sh
    empty = BoxSelection(np.zeros(0, np.int64), np.zeros(0, np.int64), None, np.zeros(0, np.int64), np.zeros(0, np.int64))
    c0, r0 = max(0, int(math.floor(x0))), max(0, int(math.floor(y0)))
    c1, r1 = min(w_img, int(math.ceil(x1))), min(h_img, int(math.ceil(y1)))
    if c1 - c0 < 2 or r1 - r0 < 2:
        return empty
    band = _band_px((x0, y0, x1, y1), cfg)
    # Region read: the box plus the seeding ring, clipped to the image.
    e0, f0 = max(0, int(math.floor(x0 - band))), max(0, int(math.floor(y0 - band)))
    e1, f1 = min(w_img, int(math.ceil(x1 + band))), min(h_img, int(math.ceil(y1 + band)))
    s = max(1, math.ceil(math.sqrt((r1 - r0) * (c1 - c0) / max(1, cfg.max_samples_per_box))))
    o = s // 2
    g_idx = index[f0 + o:f1:s, e0 + o:e1:s]
    g_ver = vertex[f0 + o:f1:s, e0 + o:e1:s].astype(np.float64)
    gh, gw = g_idx.shape
    g_u = (e0 + o + np.arange(gw) * s).astype(np.float64)
    g_v = (f0 + o + np.arange(gh) * s).astype(np.float64)
    g_valid = g_idx >= 0
    g_in = ((g_v >= y0) & (g_v < y1))[:, None] & ((g_u >= x0) & (g_u < x1))[None, :]
    if (g_valid & g_in).sum() < max(3, cfg.cluster.min_cluster_size):
        return empty

    # Cluster radius: at least spacing_factor x the typical 3D spacing of adjacent grid samples
    # (horizontal and vertical neighbours; a high quantile so that faces seen at a grazing angle,
    # whose samples lie far apart along one image direction, still hold together).
    ok = g_valid & g_in
    dists = []
    for axis in (0, 1):
        a = [slice(None)] * 2
        b = [slice(None)] * 2
        a[axis], b[axis] = slice(1, None), slice(None, -1)
        pair = ok[tuple(a)] & ok[tuple(b)]
        dists.append(np.linalg.norm(g_ver[tuple(a)] - g_ver[tuple(b)], axis=-1)[pair])
    spacing = np.concatenate(dists)
    radius = cfg.cluster.radius_m
    if spacing.size:
        kth = min(len(spacing) - 1, int(cfg.cluster.spacing_quantile * (len(spacing) - 1)))
        radius = max(radius, cfg.cluster.spacing_factor * float(np.partition(spacing, kth)[kth]))

    gi, gj = np.nonzero(g_valid)
    pts = g_ver[gi, gj]
    uv = np.stack([g_u[gj], g_v[gi]], axis=1)
    grid_edges = None
    if cfg.cluster.grid_edge_max_m > 0:
        # Image-grid neighbours (right and down) closer than grid_edge_max_m in 3D.
        num = np.full((gh, gw), -1, dtype=np.int64)
        num[gi, gj] = np.arange(len(gi))
        e = [np.stack([num[:, :-1].ravel(), num[:, 1:].ravel()], 1), np.stack([num[:-1].ravel(), num[1:].ravel()], 1)]
        e = np.concatenate(e)
        e = e[(e >= 0).all(axis=1)]
        grid_edges = e[np.linalg.norm(pts[e[:, 0]] - pts[e[:, 1]], axis=1) <= cfg.cluster.grid_edge_max_m]
    obj, plane = _object_among(pts, uv, (x0, y0, x1, y1), cfg, rng, radius, grid_edges, others_xyxy)
    g_obj = np.zeros((gh, gw), dtype=bool)
    g_obj[gi[obj], gj[obj]] = True

    # Every pixel of the box inherits the decision of its cell's grid sample when close to it.
    idx = index[r0:r1, c0:c1]
    ver = vertex[r0:r1, c0:c1]
    h, w = idx.shape
    cell_i = np.clip((np.arange(r0, r1) - f0) // s, 0, gh - 1)
    cell_j = np.clip((np.arange(c0, c1) - e0) // s, 0, gw - 1)
    samp_ver = g_ver[cell_i[:, None], cell_j[None, :]]
    samp_ok = g_valid[cell_i[:, None], cell_j[None, :]]
    samp_obj = g_obj[cell_i[:, None], cell_j[None, :]]
    valid = idx >= 0
    close = samp_ok & (np.linalg.norm(ver - samp_ver, axis=-1) <= cfg.inherit_radius_factor * radius)
    if plane is None:
        on_plane = np.zeros_like(valid)
    else:
        g_inl = np.zeros((gh, gw), dtype=bool)
        g_inl[gi[plane.inliers], gj[plane.inliers]] = True
        samp_inl = g_inl[cell_i[:, None], cell_j[None, :]]
        on_plane = plane.on_plane(ver.reshape(-1, 3), cfg.ransac.distance_threshold_m, samp_inl.reshape(-1)).reshape(h, w)
    is_obj = valid & close & samp_obj & ~on_plane
    is_bg = valid & ~is_obj & (on_plane | (close & ~samp_obj))
    if not unique:
        pix = np.arange(r0, r1)[:, None] * w_img + np.arange(c0, c1)[None, :]
        return BoxSelection(idx[is_obj], idx[is_bg], plane, pix[is_obj], pix[is_bg])
    object_rows = np.unique(idx[is_obj])
    background_rows = np.setdiff1d(np.unique(idx[is_bg]), object_rows, assume_unique=True)
    return BoxSelection(object_rows, background_rows, plane)


def select_frame_surfels_per_box(index: np.ndarray, vertex: np.ndarray, boxes_xyxy: Sequence, cfg: LabellingConfig,
                                 rng: np.random.Generator) -> FrameSelection:
    """``frame_selection.select_frame_surfels`` computed box after box with ``select_box_surfels``:
    the readable reference of the batched version (same result for the same generator state),
    and the path for clustering backends other than scipy."""
    rows, box, is_obj, pixel, planes = [], [], [], [], []
    xy_all = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
    others = other_box_mask(xy_all, cfg.nested_fraction)
    for b, xyxy in enumerate(boxes_xyxy):
        sel = select_box_surfels(index, vertex, xyxy, cfg, rng, unique=False, others_xyxy=xy_all[others[b]])
        planes.append(sel.plane)
        for r, px, o in ((sel.object_rows, sel.object_pixels, True), (sel.background_rows, sel.background_pixels, False)):
            rows.append(np.asarray(r, dtype=np.int64))
            pixel.append(np.asarray(px, dtype=np.int64))
            box.append(np.full(len(r), b, dtype=np.int64))
            is_obj.append(np.full(len(r), o))
    if not rows:
        return FrameSelection(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, bool), planes)
    return FrameSelection(np.concatenate(rows), np.concatenate(box), np.concatenate(is_obj), planes,
                          np.concatenate(pixel), vertex)


@dataclass
class TargetGeometry:
    """3D extent of one target from its labelled surfels (world frame, metres).

    center_w: (3,) centroid; aabb_min / aabb_max: (3,) axis-aligned box; extent: (3,) aabb size;
    obb_center: (3,), obb_rotation: (3, 3) columns = box axes, obb_extent: (3,) side lengths of the
    PCA-oriented box; n_surfels: surfels counted. core_min / core_max: (3,) the axis-aligned box of
    the central (1 - 2 trim) of its surfels per axis (quantiles ``trim`` and 1 - ``trim``): a few
    wrongly labelled surfels far away (the wall behind a person) do not swell it.
    """

    target_id: int
    class_id: int
    center_w: np.ndarray
    aabb_min: np.ndarray
    aabb_max: np.ndarray
    extent: np.ndarray
    obb_center: np.ndarray
    obb_rotation: np.ndarray
    obb_extent: np.ndarray
    n_surfels: int
    core_min: np.ndarray | None = None
    core_max: np.ndarray | None = None


def _np(x) -> np.ndarray:
    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


def _segment_reduce(values: np.ndarray, order: np.ndarray, starts: np.ndarray, ufunc) -> np.ndarray:
    """Per segment reduction of (N, 3) values whose rows ``order`` are grouped by segment."""
    return ufunc.reduceat(values[order], starts, axis=0)


def target_geometries(positions, target_of, class_of: dict[int, int] | None = None,
                      trim: float | None = None) -> list[TargetGeometry]:
    """Geometry per target from surfel positions (N, 3) and their target id (N,) (0 = none)
    (torch or numpy), vectorised over surfels in numpy (segment reductions after one sort of the
    target ids; one batched 3x3 eigen problem per target). ``class_of`` maps target id -> class
    id (-1 when absent). trim: also the trimmed box core_min / core_max (quantiles trim, 1 - trim
    per axis; one quantile call per target); None: core = the min / max box. OBB axes are
    eigenvectors: their signs are arbitrary."""
    tid_all = _np(target_of).reshape(-1)
    keep = tid_all > 0
    if not keep.any():
        return []
    pos = _np(positions)[keep].astype(np.float64)
    tid = tid_all[keep].astype(np.int64)
    order = np.argsort(tid, kind="stable")
    tid_sorted = tid[order]
    starts = np.flatnonzero(np.r_[True, tid_sorted[1:] != tid_sorted[:-1]])
    tids = tid_sorted[starts]
    inv = np.empty(len(tid), dtype=np.int64)
    inv[order] = np.repeat(np.arange(len(tids)), np.diff(np.r_[starts, len(tid)]))
    cnt = np.bincount(inv).astype(np.float64)
    mean = np.stack([np.bincount(inv, weights=pos[:, j]) for j in range(3)], axis=1) / cnt[:, None]
    lo = _segment_reduce(pos, order, starts, np.minimum)
    hi = _segment_reduce(pos, order, starts, np.maximum)
    centred = pos - mean[inv]
    cov = np.empty((len(tids), 3, 3))
    for i in range(3):
        for j in range(i, 3):
            cov[:, i, j] = cov[:, j, i] = np.bincount(inv, weights=centred[:, i] * centred[:, j])
    _, axes = np.linalg.eigh(cov / cnt[:, None, None])  # (T, 3, 3), columns = axes
    ax = axes[inv]
    proj = centred[:, 0, None] * ax[:, 0] + centred[:, 1, None] * ax[:, 1] + centred[:, 2, None] * ax[:, 2]
    plo = _segment_reduce(proj, order, starts, np.minimum)
    phi = _segment_reduce(proj, order, starts, np.maximum)
    obb_c = mean + np.einsum("tjk,tk->tj", axes, (plo + phi) / 2)
    # trimmed box: per-target quantiles of the sorted positions (one loop over targets, not surfels)
    if trim is None:  # no trimmed box asked for (the per-frame geometries): the min / max box
        core = list(zip(lo, hi))
    else:
        ps = pos[order]
        ends = np.r_[starts[1:], len(tid)]
        core = [np.quantile(ps[a:b], [trim, 1.0 - trim], axis=0) for a, b in zip(starts, ends)]
    out = []
    for i, t in enumerate(tids.tolist()):
        out.append(TargetGeometry(
            target_id=int(t), class_id=int((class_of or {}).get(int(t), -1)), center_w=mean[i],
            aabb_min=lo[i], aabb_max=hi[i], extent=hi[i] - lo[i],
            obb_center=obb_c[i], obb_rotation=axes[i], obb_extent=phi[i] - plo[i], n_surfels=int(cnt[i]),
            core_min=core[i][0], core_max=core[i][1],
        ))
    return out


def map_target_geometries(state: LabelState, positions, min_probability: float = 0.5,
                          trim: float = 0.05, component_voxel: float | None = None) -> list[TargetGeometry]:
    """Geometry of every target over the whole map: surfels whose instance is set and whose most
    probable label is a class with probability >= ``min_probability``. O(N) over the map (numpy):
    call it when the targets need refreshing, not necessarily every frame. The class of a target
    is the most common label among its surfels (ties: the lower class id). component_voxel: when
    set (metres), only each target's largest connected piece of surfels counts (see
    :mod:`objectfusion.labelling.target_components`): stray surfels far from the object do not
    swell its box."""
    label = _np(state.top)[:, 0].astype(np.int64)  # cached most probable label (255 = none)
    prob = _np(state.top_p)[:, 0]
    inst = _np(state.instance)[:, 0]
    ok = (inst > 0) & (label < BACKGROUND) & (prob.astype(np.float32) >= np.float32(min_probability))
    if not ok.any():
        return []
    tid = np.where(ok, inst, 0)
    if component_voxel is not None:
        ok &= main_component_mask(_np(positions), tid, component_voxel)
        if not ok.any():
            return []
        tid = np.where(ok, inst, 0)
    geo = target_geometries(_np(positions), tid, trim=trim)
    t_ok, l_ok = tid[ok].astype(np.int64), label[ok]
    tids = np.array([g.target_id for g in geo], dtype=np.int64)
    row = np.searchsorted(tids, t_ok)
    votes = np.bincount(row * BACKGROUND + l_ok, minlength=len(tids) * BACKGROUND).reshape(len(tids), BACKGROUND)
    for g, v in zip(geo, votes):
        g.class_id = int(np.argmax(v))
    return geo


class SemanticLabeller:
    """Per-frame label update of the surfel map (Algorithm 3 + eq. 16-18).

    Works on plain tensors: a ``LabelState`` (views of the map's label channels), the surfel
    positions (N, 3) world metres, and the render of the current view (index HxW, vertex HxWx3).
    """

    def __init__(self, cfg: LabellingConfig | None = None):
        self.cfg = cfg or LabellingConfig()
        self.rng = np.random.default_rng(self.cfg.seed)

    def update(self, state: LabelState, positions: torch.Tensor | None, index, vertex, boxes: Sequence[Any],
               ) -> list[TargetGeometry]:
        """Label the surfels of every box; return the geometry of each target from the object
        surfels selected in this frame (the visible part; ``map_target_geometries`` gives the
        whole-map version), or [] when ``positions`` is None (skips that cost).

        index:  HxW int64 surfel ids of the current view (torch or numpy; -1 none).
        vertex: HxWx3 float world positions of the rendered surfels, metres.
        boxes:  fused boxes (anything ``as_label_box`` accepts: class id, score, target id).

        A surfel selected by several boxes takes one observation this frame: object evidence
        before background, then the smaller box (nested boxes: the cup inside the table's box).
        """
        label_boxes = [as_label_box(raw) for raw in boxes]
        obs = self.observe(index, vertex, label_boxes)
        if obs is None:
            return []
        self.apply(state, obs)
        if positions is None:
            return []
        class_of = {b.target_id: b.class_id for b in label_boxes}
        frame_tid = np.where(obs.labels != BACKGROUND, obs.target_ids, 0)
        rows = obs.rows
        return target_geometries(_np(positions)[rows] if positions.device.type == "cpu" else
                                 positions[torch.from_numpy(rows).to(positions.device)], frame_tid, class_of)

    def observe(self, index, vertex, boxes: Sequence[Any]) -> "LabelObservations | None":
        """The first half of :meth:`update`, which reads only the render and the boxes (not the
        label state): which surfels each box labels and with what, one observation per surfel; None
        when no box selects any surfel. The ids in ``index`` are returned as they are (any ids
        that order like the map's rows work, e.g. stable surfel ids: see
        :mod:`objectfusion.labelling.surfel_ids`). Draws from :attr:`rng`."""
        cfg = self.cfg
        idx_np = index.cpu().numpy() if isinstance(index, torch.Tensor) else np.asarray(index)
        ver_np = vertex.cpu().numpy() if isinstance(vertex, torch.Tensor) else np.asarray(vertex)
        label_boxes = [as_label_box(raw) for raw in boxes]
        if not label_boxes:
            return None
        xyxy = [b.xyxy for b in label_boxes]
        if cfg.cluster.backend == "scipy":
            sel = select_frame_surfels(idx_np, ver_np, xyxy, cfg, self.rng)
        else:  # the batched clustering is scipy's cKDTree; other backends go box by box
            sel = select_frame_surfels_per_box(idx_np, ver_np, xyxy, cfg, self.rng)
        if not len(sel.rows):
            return None
        return LabelObservations(*resolve_observations(sel, label_boxes, cfg))

    def apply(self, state: LabelState, obs: "LabelObservations") -> None:
        """The second half of :meth:`update`: fuse the observations into the label state (eq.
        16-18); ``obs.rows`` must be rows of ``state``. Under ``background_scope="own_class"``
        a background observation is dropped for a surfel currently labelled with another class
        than its box's (read here, on the state it is fused into)."""
        if self.cfg.background_scope == "own_class" and obs.box_classes is not None and len(obs.rows):
            obs = obs.select(keep_background_in_scope(state, obs))
        elif self.cfg.background_scope not in ("all", "own_class"):
            raise ValueError(f"LabellingConfig.background_scope: expected 'all' or 'own_class', got {self.cfg.background_scope!r}")
        fuse_observations(state, obs.rows, obs.labels, obs.strengths, self.cfg, obs.target_ids)


@dataclass
class LabelObservations:
    """One frame's label evidence: surfel rows (M,) int64 sorted unique, labels (M,) int64 (class
    id or BACKGROUND), strengths (M,) float32, target ids (M,) int64 (0 for background)."""

    rows: np.ndarray
    labels: np.ndarray
    strengths: np.ndarray
    target_ids: np.ndarray
    # (M,) int64 class id of the box each observation comes from (for a background observation:
    # the box in which the surfel lies outside the object), or None (unknown).
    box_classes: np.ndarray | None = None

    def select(self, keep: np.ndarray) -> "LabelObservations":
        """The observations where ``keep`` (M,) bool is True."""
        return LabelObservations(self.rows[keep], self.labels[keep], self.strengths[keep], self.target_ids[keep],
                                 None if self.box_classes is None else self.box_classes[keep])


def keep_background_in_scope(state: LabelState, obs: LabelObservations) -> np.ndarray:
    """(M,) bool: False for the background observations of surfels whose current most probable
    label is a class other than the class of the box that observed them (``background_scope=
    "own_class"``); True for all others (object evidence, background of unlabelled, background
    or same-class surfels)."""
    top = _np(state.top)[:, 0]
    cur = top[obs.rows].astype(np.int64)
    other_class = (cur < BACKGROUND) & (cur != obs.box_classes)
    return ~((obs.labels == BACKGROUND) & other_class)


def _unique_first(key: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(key, return_index=True)`` for (E,) non-negative int64 keys: (sorted unique keys,
    index of the first occurrence of each). Sorts the values key * E + position (one value sort,
    ~4x cheaper than the stable argsort behind np.unique's return_index); falls back to np.unique
    when that product could overflow int64."""
    e = len(key)
    if e == 0 or key.min() < 0 or int(key.max()) >= (1 << 62) // max(e, 1):
        return np.unique(key, return_index=True)
    both = np.sort(key.astype(np.int64) * e + np.arange(e, dtype=np.int64))
    k = both // e
    new = np.r_[True, k[1:] != k[:-1]]
    return k[new], both[new] % e


def _sort_keys(key: np.ndarray) -> np.ndarray:
    """np.sort of (E,) non-negative int64 keys, through int32 when they fit (the same sorted
    values; numpy's sort of 4-byte keys is ~2x cheaper), returned as int64."""
    if len(key) and 0 <= key.min() and key.max() < np.iinfo(np.int32).max:
        return np.sort(key.astype(np.int32)).astype(np.int64)
    return np.sort(key)


def contested_object_losers(sel: FrameSelection, boxes: Sequence[LabelBox], cfg: LabellingConfig) -> np.ndarray | None:
    """Entries to drop under ``overlap_rule="nearest_core"``: (E,) bool, True for the object
    entries of a surfel that another box selects too and wins; None when nothing is contested.

    Among the boxes that select a surfel as object, a box that contains (``nested_fraction``)
    another claimant loses to it (the cup's box beats the table's). The others compete by 3D
    distance from the surfel to each box's object core: the box's selected surfels whose pixel
    lies in no other box except the boxes that contain it. Touching objects are thus split where
    they meet (each side is nearer its own core), and an occluder swept into an occluded object's
    box goes back to its own box (in 3D it lies next to its own core, far from the object behind).
    A claimant without core loses to one with a core; equal distances go to the smaller box.
    Cost: one Kd-tree per involved box over at most ``core_max_points`` core points, one query per
    contested surfel.
    """
    n = len(boxes)
    if sel.pixel is None or sel.vertex is None or n < 2 or n > 62:
        return None
    oi = np.flatnonzero(sel.is_object)
    if not len(oi):
        return None
    key = sel.rows[oi] * n + sel.box[oi]
    # Cheap test first (one value sort, through int32 when the keys fit): does any surfel have
    # object entries of two different boxes? Keys of one surfel are adjacent once sorted.
    sk = _sort_keys(key)
    sr = sk // n
    if not ((sr[1:] == sr[:-1]) & (sk[1:] != sk[:-1])).any():
        return None
    uk, first = _unique_first(key)  # one (surfel, box) pair each, first pixel of it
    urow, ubox = uk // n, uk % n
    same = urow[1:] == urow[:-1]
    multi = np.r_[same, False] | np.r_[False, same]
    if not multi.any():
        return None
    c_row, c_box, c_entry = urow[multi], ubox[multi], oi[first[multi]]
    xy = np.array([b.xyxy for b in boxes], dtype=np.float64)
    nested = nested_boxes(xy, cfg.nested_fraction)
    area = (xy[:, 2] - xy[:, 0]) * (xy[:, 3] - xy[:, 1])
    # "a stands on b": most of the background of box a (its support plane and what is behind) is
    # b's object: a laptop's box whose table top is the table box's object. Like nesting, a wins.
    inner = nested.copy()
    pairs = np.unique(np.stack([c_box[:-1], c_box[1:]], 1)[c_row[1:] == c_row[:-1]], axis=0)
    if len(pairs):
        bi = np.flatnonzero(~sel.is_object)
        bg_rows = {b: np.unique(sel.rows[bi[sel.box[bi] == b]]) for b in np.unique(pairs).tolist()}
        ob_rows = {b: np.unique(sel.rows[oi[sel.box[oi] == b]]) for b in np.unique(pairs).tolist()}
        for a, b in pairs.tolist():
            for x, y in ((a, b), (b, a)):
                bg = bg_rows[x]
                if len(bg) and np.isin(bg, ob_rows[y], assume_unique=True).sum() >= cfg.support_fraction * len(bg):
                    inner[x, y] = True
    # A claimant is dominated when another claimant of the same surfel is inner to it.
    children = (inner.T.astype(np.int64) << np.arange(n, dtype=np.int64)[None, :]).sum(axis=1)  # bit a of [b]: a inner to b
    starts = np.flatnonzero(np.r_[True, c_row[1:] != c_row[:-1]])
    claim = np.bitwise_or.reduceat(np.int64(1) << c_box, starts)
    seg = np.repeat(np.arange(len(starts)), np.diff(np.r_[starts, len(c_row)]))
    dominated = (claim[seg] & children[c_box]) != 0
    # Distance of each claimed surfel (its first pixel) to its box's object core.
    pts = sel.vertex.reshape(-1, 3)
    w = sel.vertex.shape[1]
    dist = np.full(len(c_row), np.inf)
    for b in np.unique(c_box[~dominated]).tolist():
        eb = oi[sel.box[oi] == b]
        px = sel.pixel[eb]
        u, v = px % w, px // w
        outside = np.ones(len(eb), dtype=bool)
        for c in range(n):
            if c == b or nested[b, c]:
                continue
            x0, y0, x1, y1 = xy[c]
            outside &= ~((u >= x0) & (u < x1) & (v >= y0) & (v < y1))
        core = np.unique(px[outside])  # sorted pixels: the same core whatever the entry order
        if not len(core):
            continue
        if len(core) > cfg.core_max_points:
            core = core[np.linspace(0, len(core) - 1, cfg.core_max_points).astype(np.int64)]
        m = (c_box == b) & ~dominated
        dist[m], _ = cKDTree(pts[core].astype(np.float64)).query(pts[sel.pixel[c_entry[m]]].astype(np.float64), k=1)
    dist[dominated] = np.inf
    order = np.lexsort((c_box, area[c_box], dist, dominated, c_row))
    win = np.zeros(len(c_row), dtype=bool)
    r_sorted = c_row[order]
    win[order[np.r_[True, r_sorted[1:] != r_sorted[:-1]]]] = True
    # Drop every object entry of a (surfel, box) pair that lost.
    lose_key = c_row[~win] * n + c_box[~win]
    drop = np.zeros(len(sel.rows), dtype=bool)
    drop[oi] = np.isin(key, lose_key)
    return drop


def resolve_observations(sel: FrameSelection, boxes: Sequence[LabelBox], cfg: LabellingConfig,
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One observation per surfel from a frame's box entries: (rows (M,) int64 sorted unique,
    labels (M,) int64, strengths (M,) float32, target ids (M,) int64, 0 for background, class id
    (M,) int64 of the box each observation comes from).

    Object evidence outranks background. A surfel selected as object by several boxes goes, under
    ``cfg.overlap_rule="nearest_core"`` (when ``sel`` carries pixels and the vertex map), to the
    box that ``contested_object_losers`` picks; otherwise (and for the remaining ties) the
    smaller box wins (a cup on a table belongs to the cup's box, not to the table's that contains
    it), then the earlier box. One sort of (row, rank) keys over the entries: O(E log E),
    independent of the map size.
    """
    n = len(boxes)
    if cfg.overlap_rule == "nearest_core":
        drop = contested_object_losers(sel, boxes, cfg)
        if drop is not None:
            keep = ~drop
            sel = FrameSelection(sel.rows[keep], sel.box[keep], sel.is_object[keep], sel.planes)
    elif cfg.overlap_rule != "smaller_box":
        raise ValueError(f"LabellingConfig.overlap_rule: expected 'smaller_box' or 'nearest_core', got {cfg.overlap_rule!r}")
    area = np.array([max(1.0, (b.x1 - b.x0) * (b.y1 - b.y0)) for b in boxes])
    # Rank of each (box, kind) group: object groups by decreasing 1 + 1 / area (stable: the
    # earlier box first on equal areas), then the background groups in box order.
    rank = np.empty(2 * n, dtype=np.int64)
    rank[np.argsort(-(1.0 + 1.0 / area), kind="stable")] = np.arange(n)
    rank[n:] = n + np.arange(n)
    group = np.where(sel.is_object, sel.box, n + sel.box)
    key = _sort_keys(sel.rows.astype(np.int64) * (2 * n) + rank[group])
    row = key // (2 * n)
    first = np.r_[True, row[1:] != row[:-1]]
    # back from rank to group
    group_of_rank = np.empty(2 * n, dtype=np.int64)
    group_of_rank[rank] = np.arange(2 * n)
    g = group_of_rank[key[first] % (2 * n)]
    g_label = np.array([b.class_id for b in boxes] + [BACKGROUND] * n, dtype=np.int64)
    # min / max on Python floats: np.clip's result (NaN included) without its per-box call cost
    g_strength = np.array([float(min(max(float(b.score), cfg.score_min), cfg.score_max)) for b in boxes]
                          + [cfg.background_evidence] * n, dtype=np.float32)
    g_tid = np.array([b.target_id for b in boxes] + [0] * n, dtype=np.int64)
    g_class = np.array([b.class_id for b in boxes] * 2, dtype=np.int64)
    return row[first], g_label[g], g_strength[g], g_tid[g], g_class[g]
