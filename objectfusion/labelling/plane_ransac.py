"""The paper's modified RANSAC (§3.5): remove the dominant plane from the points of a box.

Unlike plain RANSAC, the 3-point samples are not drawn uniformly from all points but from the
points "around the bounding box": those whose pixel lies in a band along the box border, by default
the ring just outside it (see ``border_sides``). That ring shows what the object stands on or in
front of (floor, table top, wall), so hypotheses seeded there find that background plane even when
the object itself offers a larger flat face. Each hypothesis
draws its three points from one side of the band (top, bottom, left or right; sides with fewer
than three points are skipped) so the three rarely straddle two surfaces. The plane with the most
inliers (points within ``distance_threshold_m``) among all points wins, is optionally refit by
least squares on its inliers, and is removed only if it holds ``min_inlier_fraction`` of the points.
With ``score_on_border`` (default) "most inliers" is counted among the border-band points first
(all points break ties): the plane that explains the surroundings of the object, not a large face
of the object itself.

Beyond the paper (``RansacConfig.extra_planes``, default 1; 0 restores the single plane): after
the dominant plane, further support planes are removed when they hold a share of the ring outside
the box (``_extra_planes``): an object often touches two surfaces at once (a chair pushed against a
table: floor and table top; a laptop: the wall behind it and the table top under it), and the
second one, left in, glues the object to its neighbour in the clustering. Their hypotheses are
three nearby ring points, so that a surface showing in only a short stretch of the ring is found,
and an extra plane removes only its inliers connected in the image to the ring
(``PlaneFit.on_plane`` applies the same at pixel level through the grid samples).

All hypotheses are scored at once: (N, 3) points x (3, H) normals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from objectfusion.labelling.config import RansacConfig


@dataclass
class PlaneFit:
    """A plane n . x + d = 0 (unit normal ``normal`` (3,), offset ``d`` in metres, same frame as the
    points) and its inliers over the points it was fitted to ((N,) bool)."""

    normal: np.ndarray
    d: float
    inliers: np.ndarray
    # Further support planes removed with it (``RansacConfig.extra_planes``): ((3,) normal, d)
    # pairs; ``inliers`` is then the union over all planes and ``distance`` the nearest plane.
    extra: tuple = ()

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Unsigned distance of (N, 3) points to the plane (the nearest of the removed planes
        when there are extra ones), metres."""
        out = np.abs(points @ self.normal + self.d)
        for normal, d in self.extra:
            out = np.minimum(out, np.abs(points @ normal + d))
        return out

    def on_plane(self, points: np.ndarray, threshold: float, sample_inlier: np.ndarray) -> np.ndarray:
        """(N,) bool: which of (N, 3) points are removed: within ``threshold`` (metres) of the
        dominant plane, or of an extra plane where ``sample_inlier`` ((N,) bool: the point's grid
        sample is among ``inliers``) -- an extra plane removes only its part connected to the
        ring outside the box, not a coplanar face of the object itself."""
        out = np.abs(points @ self.normal + self.d) <= threshold
        if self.extra:
            near = np.zeros(len(out), dtype=bool)
            for normal, d in self.extra:
                near |= np.abs(points @ normal + d) <= threshold
            out |= near & sample_inlier
        return out


def _cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row cross products of (M, 3) arrays, bit-identical to ``np.cross(a, b)`` (the same products
    and differences: a1 b2 - a2 b1, a2 b0 - a0 b2, a0 b1 - a1 b0) without its per-call overhead
    (~25 us for a few dozen rows, called per box)."""
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=1)


def row_norms(d: np.ndarray) -> np.ndarray:
    """Row norms of (M, 3), bit-identical to ``np.linalg.norm(d, axis=1)`` (sqrt((x*x + y*y) +
    z*z), numpy's order for a length-3 axis) without the slow reduction over a length-3 axis."""
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    return np.sqrt((x * x + y * y) + z * z)


def border_sides(pixel_uv: np.ndarray, box_xyxy, cfg: RansacConfig) -> np.ndarray:
    """Border side of each point's pixel: 0 left, 1 right, 2 top, 3 bottom, -1 not in the band.

    The band is the ring of pixels just OUTSIDE the box (x0, y0, x1, y1; a pixel u is inside when
    x0 <= u < x1), ``max(border_band_min_px, border_band_fraction * shorter box side)`` pixels wide:
    a tight detection box touches its object on every side, so the band inside the box edge often
    shows the object itself, while the ring just outside shows what surrounds it. When fewer than
    three points lie in that ring (box at the image edge, caller passed no surroundings), the band
    of the same width just inside the box edge is used instead.
    """
    x0, y0, x1, y1 = (float(v) for v in box_xyxy)
    band = max(cfg.border_band_min_px, cfg.border_band_fraction * min(x1 - x0, y1 - y0))
    u, v = pixel_uv[:, 0], pixel_uv[:, 1]
    # How far outside each edge a pixel lies (> 0 outside), in pixels.
    out = np.stack([x0 - u, u - x1 + 1.0, y0 - v, v - y1 + 1.0], axis=1)
    side = np.argmax(out, axis=1)
    worst = out[np.arange(len(side)), side]
    ring = (worst > 0) & (worst <= band)
    if ring.sum() >= 3:
        return np.where(ring, side, -1)
    inner = -out  # distance inside each edge
    side = np.argmin(inner, axis=1)
    d = inner[np.arange(len(side)), side]
    return np.where((d >= 0) & (d <= band), side, -1)


def _hypotheses(points: np.ndarray, sides: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """(H, 3) point indices: each row three points of one border side."""
    groups = [np.flatnonzero(sides == s) for s in range(4)]
    groups = [g for g in groups if len(g) >= 3]
    if not groups:
        return np.zeros((0, 3), dtype=np.int64)
    which = rng.integers(0, len(groups), size=n)
    sizes = np.array([len(g) for g in groups])
    pick = (rng.random((n, 3)) * sizes[which][:, None]).astype(np.int64)
    offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    flat = np.concatenate(groups)
    return flat[offsets[which][:, None] + pick]


def fit_plane_least_squares(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Total-least-squares plane through (N>=3, 3) points: (unit normal, d)."""
    centroid = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centroid, full_matrices=False)
    normal = vt[-1]
    return normal, float(-normal @ centroid)


def fit_plane_border_seeded(
    points: np.ndarray, pixel_uv: np.ndarray, box_xyxy, cfg: RansacConfig, rng: np.random.Generator
) -> PlaneFit | None:
    """Dominant plane of the points of one box, or None when there is none worth removing.

    points:   (N, 3) float metres (any frame; the plane is returned in the same frame).
    pixel_uv: (N, 2) float pixel (u, v) of each point in the image the box belongs to. Points in
              the ring just outside the box seed the samples; pass them along with the box's.
    box_xyxy: (x0, y0, x1, y1) box in pixels.
    rng:      numpy Generator (seeded by the caller: results are reproducible).
    """
    points = np.asarray(points, dtype=np.float64)
    pixel_uv = np.asarray(pixel_uv, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or pixel_uv.shape != (len(points), 2):
        raise ValueError(f"fit_plane_border_seeded: expected points (N,3) and pixel_uv (N,2), got "
                         f"{points.shape} and {pixel_uv.shape}")
    return fit_planes_border_seeded(points, pixel_uv, np.array([len(points)]), [box_xyxy], cfg, rng)[0]


def _border_sides_batch(pixel_uv: np.ndarray, box_of: np.ndarray, boxes: np.ndarray, cfg: RansacConfig,
                        ) -> tuple[np.ndarray, np.ndarray]:
    """``border_sides`` for points of several boxes at once (box_of (N,) box number, boxes (B, 4)),
    and (N,) bool: the point lies in the ring just outside its box (the box's sides do come from
    that ring, not from the inner fallback band)."""
    x0, y0, x1, y1 = (boxes[:, k] for k in range(4))
    band = np.maximum(cfg.border_band_min_px, cfg.border_band_fraction * np.minimum(x1 - x0, y1 - y0))[box_of]
    u, v = pixel_uv[:, 0], pixel_uv[:, 1]
    out = np.stack([x0[box_of] - u, u - x1[box_of] + 1.0, y0[box_of] - v, v - y1[box_of] + 1.0], axis=1)
    n = np.arange(len(u))
    side = np.argmax(out, axis=1)
    worst = out[n, side]
    ring = (worst > 0) & (worst <= band)
    use_ring = np.bincount(box_of, weights=ring, minlength=len(boxes)) >= 3
    side_in = np.argmin(-out, axis=1)
    d = -out[n, side_in]
    sides = np.where(use_ring[box_of], np.where(ring, side, -1), np.where((d >= 0) & (d <= band), side_in, -1))
    return sides, ring & use_ring[box_of]


def fit_planes_border_seeded(points: np.ndarray, pixel_uv: np.ndarray, counts: np.ndarray, boxes, cfg: RansacConfig,
                             rng: np.random.Generator) -> list[PlaneFit | None]:
    """``fit_plane_border_seeded`` for several boxes at once: box b owns the next ``counts[b]``
    rows of points (N, 3) float64 / pixel_uv (N, 2) float64; boxes (B, 4). Same results as one
    call per box in box order with the same generator (the draws are made box after box); the
    border sides, the samples and the plane normals are computed once for all boxes, only the
    (points x hypotheses) scoring and the refit loop over boxes. Returned inliers are per box."""
    counts = np.asarray(counts, dtype=np.int64)
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    n_box = len(counts)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    out: list[PlaneFit | None] = [None] * n_box
    eligible = counts >= max(cfg.min_points, 3)
    if not eligible.any():
        return out
    box_of = np.repeat(np.arange(n_box), counts)
    sides, outer = _border_sides_batch(pixel_uv, box_of, boxes, cfg)
    # Points grouped by (box, side) in index order; side_start[b, s] = first of box b, side s.
    key = box_of * 5 + (sides + 1)
    grouped = np.argsort(key, kind="stable")
    n_key = np.bincount(key, minlength=5 * n_box).reshape(n_box, 5)
    side_start = (np.cumsum(n_key.ravel()) - n_key.ravel()).reshape(n_box, 5)[:, 1:]
    side_count = n_key[:, 1:]
    h = cfg.iterations
    hyp_box, first, size, draws, extra_draws = [], [], [], [], {}
    for b in np.flatnonzero(eligible):
        sides_ok = np.flatnonzero(side_count[b] >= 3)  # sides with fewer than 3 points are skipped
        if not len(sides_ok):
            continue
        which = rng.integers(0, len(sides_ok), size=h)
        draws.append(rng.random((h, 3)))
        if cfg.extra_planes > 0:  # drawn here, box after box, so that one box per call draws the same
            extra_draws[b] = rng.random((cfg.extra_planes, cfg.extra_iterations, 3))
        hyp_box.append(b)
        first.append(side_start[b, sides_ok][which])
        size.append(side_count[b, sides_ok][which])
    if not hyp_box:
        return out
    size_a = np.concatenate(size)
    pick = (np.concatenate(draws) * size_a[:, None]).astype(np.int64)
    idx = grouped[np.concatenate(first)[:, None] + pick]  # (B' * H, 3) point rows
    # np.take / np.compress along axis 0 for 2-D rows throughout: the same rows, several times
    # cheaper than fancy / boolean indexing of a 2-D array.
    p0, p1, p2 = (np.take(points, idx[:, i], axis=0) for i in range(3))
    normals = _cross3(p1 - p0, p2 - p0)
    norm = row_norms(normals)
    # Reject (near-)collinear or repeated samples: their normal is numerically meaningless.
    ok = norm > 1e-9
    normals = np.compress(ok, normals, axis=0) / norm[ok, None]
    d_all = -np.einsum("hj,hj->h", normals, np.compress(ok, p0, axis=0))
    n_ok = np.add.reduceat(ok, np.arange(0, len(ok), h)) if len(ok) else np.zeros(0, np.int64)
    ok_start = np.cumsum(n_ok) - n_ok
    thr = cfg.distance_threshold_m
    for j, b in enumerate(hyp_box):
        if n_ok[j] == 0:
            continue
        sl = slice(start[b], start[b] + counts[b])
        pts, n = points[sl], int(counts[b])
        hs = slice(ok_start[j], ok_start[j] + n_ok[j])
        nrm, d = normals[hs], d_all[hs]
        near = np.abs(pts @ nrm.T + d) <= thr  # (N, H)
        score = near.sum(axis=0)
        if cfg.score_on_border:
            # Support among the border points first (the background that surrounds the object),
            # total support breaks ties: a big object face inside the box cannot outvote the border.
            score = np.compress(sides[sl] >= 0, near, axis=0).sum(axis=0) * (n + 1) + score
        best = int(np.argmax(score))
        normal, offset = nrm[best], float(d[best])
        inliers = np.abs(pts @ normal + offset) <= thr
        # np.count_nonzero for the inlier counts here and below: the same integer as .sum() of a
        # bool array, without the ~4 us of a ufunc reduction (a few dozen counts per frame).
        normal, offset, inliers = _refit(pts, normal, offset, inliers, np.ones(n, dtype=bool), cfg)
        if np.count_nonzero(inliers) >= cfg.min_inlier_fraction * n:
            band = max(cfg.border_band_min_px, cfg.border_band_fraction * float(min(boxes[b, 2] - boxes[b, 0], boxes[b, 3] - boxes[b, 1])))
            extra = (_extra_planes(pts, pixel_uv[sl], inliers, outer[sl], extra_draws[b], band, cfg)
                     if cfg.extra_planes > 0 else [])
            for normal_k, offset_k, inliers_k in extra:
                inliers = inliers | inliers_k
            out[b] = PlaneFit(normal=normal, d=offset, inliers=inliers,
                              extra=tuple((normal_k, offset_k) for normal_k, offset_k, _ in extra))
    return out


def _refit(pts: np.ndarray, normal: np.ndarray, offset: float, inliers: np.ndarray, free: np.ndarray,
           cfg: RansacConfig) -> tuple[np.ndarray, float, np.ndarray]:
    """Least-squares refit of a plane on its inliers among ``free`` points, kept only when it does
    not lose support there."""
    if cfg.refine and np.count_nonzero(inliers) >= 3:
        n2, d2 = fit_plane_least_squares(np.compress(inliers, pts, axis=0))
        refined = (np.abs(pts @ n2 + d2) <= cfg.distance_threshold_m) & free
        if np.count_nonzero(refined) >= np.count_nonzero(inliers):
            return n2, d2, refined
    return normal, offset, inliers


def _connected_to_ring(inliers: np.ndarray, outer: np.ndarray, uv: np.ndarray, radius_px: float) -> np.ndarray:
    """The inliers of a plane that are joined to its inliers in the ring outside the box through
    inliers at most ``radius_px`` pixels apart (Chebyshev): the support surface that continues
    from outside into the box, without the points of other surfaces the plane merely cuts (the
    band across an object's front at the height of the top of a shorter object in front of it,
    whose removal would split the object in two)."""
    inl = np.flatnonzero(inliers)
    if not len(inl):
        return inliers
    # Unbalanced, uncompacted tree: cheaper to build for a few hundred points, the same pair set.
    pairs = cKDTree(np.take(uv, inl, axis=0), balanced_tree=False, compact_nodes=False).query_pairs(radius_px, p=np.inf, output_type="ndarray")
    # Connected components by min-label propagation with pointer jumping (a few passes over a few
    # hundred pairs: cheaper here than building a scipy sparse graph).
    m = len(inl)
    label = np.arange(m)
    p0, p1 = pairs[:, 0], pairs[:, 1]
    for _ in range(m):
        low = np.minimum(label[p0], label[p1])
        new = label.copy()
        np.minimum.at(new, p0, low)
        np.minimum.at(new, p1, low)
        new = new[new]
        if np.array_equal(new, label):
            break
        label = new
    touch = np.zeros(m, dtype=bool)
    touch[label[outer[inl]]] = True
    out = np.zeros_like(inliers)
    out[inl[touch[label]]] = True
    return out


def _extra_planes(pts: np.ndarray, uv: np.ndarray, taken: np.ndarray, outer: np.ndarray, draws: np.ndarray,
                  window_px: float, cfg: RansacConfig) -> list[tuple[np.ndarray, float, np.ndarray]]:
    """Further support planes of one box after the first (``RansacConfig.extra_planes``).

    Each round draws ``extra_iterations`` hypotheses among the points of the ring outside the box
    that no removed plane explains yet, locally: a seed point and two points within ``window_px``
    (Chebyshev, pixels) of it, so that the three lie on one surface even when that surface shows
    in only a short stretch of the ring (the table top beside a chair pushed against it). The
    plane with most inliers among those free ring points (then among all free points) keeps only
    its inliers connected in the image to its ring inliers (``_connected_to_ring``), and is kept
    when they are at least ``extra_plane_min_ring_fraction`` of the ring's points: a support
    surface (table top, floor, wall) continues outside the box, a face of the object itself does
    not. ``draws`` (rounds, H, 3) uniform [0, 1) numbers drawn by the caller (the same count for
    every box, whatever the outcome, so that batched and per-box calls stay identical)."""
    out = []
    n_ring = int(np.count_nonzero(outer))
    if n_ring < 3:
        return out
    thr = cfg.distance_threshold_m
    for r in range(min(cfg.extra_planes, len(draws))):
        free = ~taken
        ring = np.flatnonzero(outer & free)
        m = len(ring)
        if m < 3 or m < cfg.extra_plane_min_ring_fraction * n_ring:
            break
        q = np.take(uv, ring, axis=0)
        u = draws[r]
        seed = np.minimum((u[:, 0] * m).astype(np.int64), m - 1)
        qs = np.take(q, seed, axis=0)
        close = (np.abs(qs[:, None, 0] - q[None, :, 0]) <= window_px) & (np.abs(qs[:, None, 1] - q[None, :, 1]) <= window_px)
        cnt = close.sum(axis=1)  # >= 1: the seed itself
        nb = np.nonzero(close)[1]  # the ring neighbours of each seed, seed after seed
        nb_start = np.cumsum(cnt) - cnt
        pick = nb_start[:, None] + np.minimum((u[:, 1:] * cnt[:, None]).astype(np.int64), cnt[:, None] - 1)
        tri = ring[np.concatenate([seed[:, None], nb[pick]], axis=1)]
        p0, p1, p2 = (np.take(pts, tri[:, i], axis=0) for i in range(3))
        nrm = _cross3(p1 - p0, p2 - p0)
        norm = row_norms(nrm)
        # Three pixels (nearly) on one image line span a plane through the camera centre, which
        # holds every point of that pixel line whatever its depth: such samples are skipped.
        uv0 = np.take(uv, tri[:, 0], axis=0)
        e1, e2 = np.take(uv, tri[:, 1], axis=0) - uv0, np.take(uv, tri[:, 2], axis=0) - uv0
        area2 = np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])  # twice the pixel triangle area
        ok = (norm > 1e-9) & (area2 >= cfg.extra_min_pixel_area_fraction * window_px ** 2)
        if not ok.any():
            break
        nrm = np.compress(ok, nrm, axis=0) / norm[ok, None]
        d = -np.einsum("hj,hj->h", nrm, np.compress(ok, p0, axis=0))
        dist = np.abs(pts @ nrm.T + d)
        near = (dist <= thr) & free[:, None]
        score = near[ring].sum(axis=0) * (len(pts) + 1) + near.sum(axis=0)
        best = int(np.argmax(score))
        normal, offset = nrm[best], float(d[best])
        inliers = near[:, best]
        normal, offset, inliers = _refit(pts, normal, offset, inliers, free, cfg)
        need = cfg.extra_plane_min_ring_fraction * n_ring
        if np.count_nonzero(inliers & outer) < need:  # (cheap test first: the connected part is no larger)
            break
        inliers = _connected_to_ring(inliers, outer, uv, window_px)
        if np.count_nonzero(inliers & outer) < need or np.count_nonzero(inliers) < 3:
            break
        out.append((normal, offset, inliers))
        taken = taken | inliers
    return out
