"""Algorithm 4 of the paper: Euclidean clustering with a Kd-tree, keep the largest cluster.

Two points are neighbours when their Euclidean distance is below ``radius``; clusters are the
connected components of that neighbour graph (the paper's region growing from a queue Q over
Kd-tree neighbourhoods P_i^k, keeping the biggest set C). The radius queries run in a library
Kd-tree (scipy's cKDTree, or open3d's KDTreeFlann through ``cluster_dbscan`` with min_points=1,
which is the same single-linkage clustering); the components come from
``scipy.sparse.csgraph.connected_components``: no Python loop over points.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree


def euclidean_clusters(points: np.ndarray, radius: float, backend: str = "scipy",
                       extra_edges: np.ndarray | None = None) -> np.ndarray:
    """Cluster label per point, (N,) int64, 0..C-1 (single linkage at ``radius`` metres).

    extra_edges: optional (E, 2) int pairs of point indices joined in addition to the radius
    neighbours (the labeller adds image-grid neighbours of its organised samples, so that surfaces
    seen at a grazing angle, sampled sparsely in 3D, still hold together).
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"euclidean_clusters: points must be (N, 3), got {pts.shape}")
    if radius <= 0:
        raise ValueError(f"euclidean_clusters: radius must be positive metres, got {radius}")
    n = len(pts)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    if backend == "scipy":
        pairs = cKDTree(pts).query_pairs(radius, output_type="ndarray")
    elif backend == "open3d":
        import open3d as o3d

        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        # DBSCAN with min_points=1 marks no noise: every point belongs to its eps-connected component.
        labels = np.asarray(cloud.cluster_dbscan(eps=radius, min_points=1), dtype=np.int64)
        if extra_edges is None or len(extra_edges) == 0:
            return labels
        first = np.full(labels.max() + 1, -1, dtype=np.int64)
        first[labels[::-1]] = np.arange(n)[::-1]  # first point of each cluster
        pairs = np.stack([np.arange(n), first[labels]], axis=1)
    else:
        raise ValueError(f"ClusterConfig.backend: expected 'scipy' or 'open3d', got {backend!r}")
    if extra_edges is not None and len(extra_edges):
        pairs = np.concatenate([pairs, np.asarray(extra_edges, dtype=np.int64).reshape(-1, 2)])
    graph = coo_matrix((np.ones(len(pairs), dtype=bool), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    return labels.astype(np.int64)


def largest_cluster_mask(points: np.ndarray, radius: float, min_size: int = 1, backend: str = "scipy",
                         extra_edges: np.ndarray | None = None) -> np.ndarray:
    """(N,) bool mask of the largest Euclidean cluster (Algorithm 4's C); all False when the
    largest cluster has fewer than ``min_size`` points. Ties go to the lowest cluster label."""
    labels = euclidean_clusters(points, radius, backend, extra_edges)
    if labels.size == 0:
        return np.zeros(0, dtype=bool)
    counts = np.bincount(labels)
    best = int(np.argmax(counts))
    if counts[best] < min_size:
        return np.zeros(len(labels), dtype=bool)
    return labels == best


def box_fit_cluster_mask(points: np.ndarray, pixel_uv: np.ndarray, box_xyxy, radius: float, min_size: int = 1,
                         backend: str = "scipy", extra_edges: np.ndarray | None = None,
                         union_min_ratio: float = 0.0, union_min_contained: float = 1.0,
                         exclusive: np.ndarray | None = None, exclusive_floor: float = 1.0,
                         union_min_exclusive: float = 0.0) -> np.ndarray:
    """(N,) bool mask (points inside the box only) of the Euclidean cluster that best explains the
    detection box.

    A variant of Algorithm 4's "largest cluster": a detection box is the bounding rectangle of its
    object, so the object's cluster spans the box and stays inside it, while a neighbour that
    intrudes into the box (the table next to a chair) spans only part of it and continues outside,
    even when it has more points. Clusters are computed over all given points (the box and a ring
    around it, pixel_uv (N, 2)); each scores ``n_in x fit**2 x contained**2`` where n_in is its
    number of points inside the box, ``fit`` the IoU between the pixel rectangle of those points
    and the box (x0, y0, x1, y1) and ``contained = n_in / size``. Clusters with fewer than
    ``min_size`` points inside are not candidates; all False when none is left.

    Union (``union_min_ratio`` > 0): the other candidate clusters with at least ``union_min_ratio``
    x the best cluster's n_in points inside the box and ``contained >= union_min_contained`` are
    kept too. The visible parts of one object need not touch in 3D (an occluder in front can cut
    it in two); a cluster mostly inside the box and not much smaller than the best is more likely
    another part of the object than clutter.

    Exclusivity (``exclusive`` (N,) bool: the point's pixel lies in no other box of the frame
    except boxes that contain this one): the score is multiplied by ``w**2``, ``w = floor + (1 -
    floor) x excl`` with ``excl`` the exclusive fraction of the cluster's in-box points, and union
    members need ``excl >= union_min_exclusive``. An occluder in front of the object, which the
    box of the occluder also covers, then loses to the object even when it fills more of the box.
    """
    labels = euclidean_clusters(points, radius, backend, extra_edges)
    if labels.size == 0:
        return np.zeros(0, dtype=bool)
    x0, y0, x1, y1 = (float(t) for t in box_xyxy)
    u, v = pixel_uv[:, 0], pixel_uv[:, 1]
    inside = (u >= x0) & (u < x1) & (v >= y0) & (v < y1)
    c = labels.max() + 1
    size = np.bincount(labels, minlength=c)
    n_in = np.bincount(labels[inside], minlength=c)
    li = labels[inside]
    u0 = np.full(c, np.inf)
    np.minimum.at(u0, li, u[inside])
    u1 = np.full(c, -np.inf)
    np.maximum.at(u1, li, u[inside] + 1)
    v0 = np.full(c, np.inf)
    np.minimum.at(v0, li, v[inside])
    v1 = np.full(c, -np.inf)
    np.maximum.at(v1, li, v[inside] + 1)
    with np.errstate(invalid="ignore"):
        iw = np.clip(np.minimum(u1, x1) - np.maximum(u0, x0), 0, None)
        ih = np.clip(np.minimum(v1, y1) - np.maximum(v0, y0), 0, None)
        inter = np.nan_to_num(iw * ih)
        union = np.nan_to_num((u1 - u0) * (v1 - v0)) + (x1 - x0) * (y1 - y0) - inter
    fit = inter / np.maximum(union, 1e-9)
    contained = n_in / np.maximum(size, 1)
    excl = np.ones(c)
    if exclusive is not None:
        excl = np.bincount(li, weights=np.asarray(exclusive, dtype=bool)[inside], minlength=c) / np.maximum(n_in, 1)
    weight = exclusive_floor + (1.0 - exclusive_floor) * excl
    score = np.where(n_in >= max(1, min_size), n_in * fit ** 2 * contained ** 2 * weight ** 2, -1.0)
    best = int(np.argmax(score))
    if score[best] < 0:
        return np.zeros(len(labels), dtype=bool)
    chosen = np.arange(c) == best
    if union_min_ratio > 0:
        chosen |= ((score >= 0) & (n_in >= union_min_ratio * n_in[best]) & (contained >= union_min_contained)
                   & (excl >= union_min_exclusive))
    return chosen[labels] & inside
