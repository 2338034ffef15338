"""Surfels to a triangle mesh with open3d (screened Poisson with density trimming, or ball pivoting).

Surfel normals are used as they are: the surfel map keeps them oriented towards the cameras that
saw them, which is what Poisson needs to tell inside from outside. Vertex colours come from
open3d (Poisson interpolates the surfel colours; ball pivoting keeps the surfel's own).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from objectfusion.export.config import MeshingConfig
from objectfusion.run_folder.read import SurfelArrays

log = logging.getLogger(__name__)


@dataclass
class SurfelMesh:
    """A triangle mesh in the world frame (metres): vertices (V, 3) float64, faces (F, 3) int64,
    vertex_colors (V, 3) uint8 RGB, vertex_normals (V, 3) float64 unit."""

    vertices: np.ndarray
    faces: np.ndarray
    vertex_colors: np.ndarray
    vertex_normals: np.ndarray


class MeshingError(ValueError):
    """The surfels cannot be meshed (too few, no normals)."""


def median_radius(surfels: SurfelArrays) -> float:
    """Median surfel radius in metres (a scale for the reconstruction); falls back to the median
    nearest-neighbour spacing when radii are missing (all zero)."""
    r = surfels.radius[np.isfinite(surfels.radius) & (surfels.radius > 0)]
    if r.size:
        return float(np.median(r))
    sample = surfels.position[:: max(1, len(surfels) // 20000)]
    d, _ = cKDTree(sample).query(sample, k=2)
    return float(np.median(d[:, 1])) * max(1.0, math.sqrt(len(surfels) / max(1, len(sample))))


def auto_poisson_depth(surfels: SurfelArrays, config: MeshingConfig) -> int:
    """Octree depth whose finest cell is about ``poisson_cell_radius_factor`` x the median radius."""
    if config.poisson_depth > 0:
        return int(config.poisson_depth)
    extent = float(np.max(surfels.position.max(0) - surfels.position.min(0))) * 1.1  # open3d's scale
    cell = max(1e-6, config.poisson_cell_radius_factor * median_radius(surfels))
    depth = int(math.ceil(math.log2(max(2.0, extent / cell))))
    return int(min(max(depth, 6), config.poisson_max_depth))


def _point_cloud(surfels: SurfelArrays) -> o3d.geometry.PointCloud:
    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(surfels.position.astype(np.float64))
    normals = surfels.normal.astype(np.float64)
    norm = np.linalg.norm(normals, axis=1, keepdims=True)
    pcd.normals = o3d.utility.Vector3dVector(normals / np.maximum(norm, 1e-12))
    pcd.colors = o3d.utility.Vector3dVector(np.clip(surfels.color, 0.0, 1.0).astype(np.float64))
    return pcd


def _to_surfel_mesh(mesh: o3d.geometry.TriangleMesh) -> SurfelMesh:
    mesh.compute_vertex_normals()
    v = np.asarray(mesh.vertices)
    colors = np.asarray(mesh.vertex_colors)
    if colors.shape != v.shape:
        colors = np.full_like(v, 0.7)
    return SurfelMesh(
        vertices=v.copy(),
        faces=np.asarray(mesh.triangles).astype(np.int64),
        vertex_colors=np.clip(np.rint(colors * 255.0), 0, 255).astype(np.uint8),
        vertex_normals=np.asarray(mesh.vertex_normals).copy(),
    )


def _remove_small_components(mesh: o3d.geometry.TriangleMesh, min_triangles: int) -> None:
    if min_triangles <= 0 or len(mesh.triangles) == 0:
        return
    cluster_idx, cluster_n, _ = mesh.cluster_connected_triangles()
    cluster_idx = np.asarray(cluster_idx)
    small = np.asarray(cluster_n)[cluster_idx] < min_triangles
    if small.any():
        mesh.remove_triangles_by_mask(small)
        mesh.remove_unreferenced_vertices()


def poisson_mesh(surfels: SurfelArrays, config: MeshingConfig) -> o3d.geometry.TriangleMesh:
    """Screened Poisson on the surfels, trimmed by density quantile and by distance to the surfels."""
    depth = auto_poisson_depth(surfels, config)
    mesh, densities = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
        _point_cloud(surfels), depth=depth, scale=1.1, linear_fit=False, n_threads=int(config.poisson_threads))
    densities = np.asarray(densities)
    drop = np.zeros(len(densities), dtype=bool)
    if config.density_quantile > 0 and densities.size:
        drop |= densities < np.quantile(densities, config.density_quantile)
    if config.max_distance_radius_factor > 0 and densities.size:
        dist, _ = cKDTree(surfels.position).query(np.asarray(mesh.vertices), k=1, workers=-1)
        drop |= dist > config.max_distance_radius_factor * median_radius(surfels)
    if drop.any():
        mesh.remove_vertices_by_mask(drop)
    log.debug("poisson depth %d: %d vertices, %d dropped by trimming", depth, len(densities), int(drop.sum()))
    return mesh


def ball_pivoting_mesh(surfels: SurfelArrays, config: MeshingConfig) -> o3d.geometry.TriangleMesh:
    """Ball pivoting over the surfel centres with radii scaled by the median surfel radius."""
    r = median_radius(surfels)
    radii = o3d.utility.DoubleVector([float(f) * r for f in config.ball_radius_factors])
    return o3d.geometry.TriangleMesh.create_from_point_cloud_ball_pivoting(_point_cloud(surfels), radii)


def mesh_surfels(surfels: SurfelArrays, config: MeshingConfig | None = None) -> SurfelMesh:
    """A triangle mesh of the surfels (world frame, metres) by ``config.method``."""
    config = config or MeshingConfig()
    if config.min_confidence > 0:
        surfels = surfels.subset(surfels.confidence >= config.min_confidence)
    if len(surfels) < 10:
        raise MeshingError(f"mesh export needs at least 10 surfels (after min_confidence), got {len(surfels)}")
    if config.method == "poisson":
        mesh = poisson_mesh(surfels, config)
    elif config.method == "ball_pivoting":
        mesh = ball_pivoting_mesh(surfels, config)
    else:
        raise MeshingError(f"meshing.method must be 'poisson' or 'ball_pivoting', got {config.method!r}")
    _remove_small_components(mesh, config.min_component_triangles)
    mesh.remove_unreferenced_vertices()
    return _to_surfel_mesh(mesh)
