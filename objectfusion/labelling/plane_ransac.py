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

All hypotheses are scored at once: (N, 3) points x (3, H) normals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from objectfusion.labelling.config import RansacConfig


@dataclass
class PlaneFit:
    """A plane n . x + d = 0 (unit normal ``normal`` (3,), offset ``d`` in metres, same frame as the
    points) and its inliers over the points it was fitted to ((N,) bool)."""

    normal: np.ndarray
    d: float
    inliers: np.ndarray

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Unsigned distance of (N, 3) points to the plane, metres."""
        return np.abs(points @ self.normal + self.d)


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
    n = len(points)
    if n < max(cfg.min_points, 3):
        return None
    sides = border_sides(pixel_uv, box_xyxy, cfg)
    idx = _hypotheses(points, sides, cfg.iterations, rng)
    if len(idx) == 0:
        return None
    p0, p1, p2 = points[idx[:, 0]], points[idx[:, 1]], points[idx[:, 2]]
    normals = np.cross(p1 - p0, p2 - p0)
    norm = np.linalg.norm(normals, axis=1)
    # Reject (near-)collinear or repeated samples: their normal is numerically meaningless.
    ok = norm > 1e-9
    if not ok.any():
        return None
    normals = normals[ok] / norm[ok, None]
    d = -np.einsum("hj,hj->h", normals, p0[ok])
    near = np.abs(points @ normals.T + d) <= cfg.distance_threshold_m  # (N, H)
    counts = near.sum(axis=0)
    if cfg.score_on_border:
        # Support among the border points first (the background that surrounds the object), total
        # support breaks ties: a big object face inside the box cannot outvote the border.
        counts = near[sides >= 0].sum(axis=0) * (n + 1) + counts
    best = int(np.argmax(counts))
    normal, offset = normals[best], float(d[best])
    inliers = np.abs(points @ normal + offset) <= cfg.distance_threshold_m
    if cfg.refine and inliers.sum() >= 3:
        normal, offset = fit_plane_least_squares(points[inliers])
        refined = np.abs(points @ normal + offset) <= cfg.distance_threshold_m
        if refined.sum() >= inliers.sum():  # keep the refit only when it does not lose support
            inliers = refined
        else:
            normal, offset = normals[best], float(d[best])
    if inliers.sum() < cfg.min_inlier_fraction * n:
        return None
    return PlaneFit(normal=normal, d=offset, inliers=inliers)
