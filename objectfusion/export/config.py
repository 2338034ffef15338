"""Tunable parameters of mesh export (surfels -> labelled meshes). Units are stated per field."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal


@dataclass
class MeshingConfig:
    """Surfels to a triangle mesh with open3d."""

    # Surface reconstruction: "poisson" (screened Poisson on the surfel normals, then density
    # trimming; watertight-looking, fills small holes) or "ball_pivoting" (interpolates the surfel
    # centres; keeps every hole of the map).
    method: Literal["poisson", "ball_pivoting"] = "poisson"
    # Poisson octree depth; 0 picks it from the map: the smallest depth whose cell is no larger than
    # ``poisson_cell_radius_factor`` x the median surfel radius, clamped to [6, poisson_max_depth].
    poisson_depth: int = 0
    # Upper bound of the automatic Poisson depth (memory grows ~4x per level). Octree levels.
    poisson_max_depth: int = 9
    # Automatic depth: target octree cell size as a multiple of the median surfel radius. Unitless.
    poisson_cell_radius_factor: float = 1.0
    # Threads of the Poisson solver. 1 makes re-exports of a map bit-identical; -1 uses all cores
    # (faster on many-core machines, but vertices then vary in the last digits between runs).
    poisson_threads: int = 1
    # Density trimming: drop Poisson vertices whose density (surfel support) is below this quantile
    # of all vertex densities. Unitless, [0, 1).
    density_quantile: float = 0.05
    # Distance trimming: drop vertices farther than this multiple of the median surfel radius from
    # the nearest surfel (Poisson closes open scenes with surfaces where nothing was seen; surfel discs
    # overlap, so seen surface is within ~1 radius of a surfel centre). Unitless;
    # 0 disables.
    max_distance_radius_factor: float = 1.5
    # Ball pivoting radii as multiples of the median surfel radius. Unitless.
    ball_radius_factors: tuple[float, ...] = (1.0, 2.0, 4.0)
    # Only surfels with at least this confidence are meshed (0 = all). Confidence units of the map.
    min_confidence: float = 0.0
    # Drop connected mesh pieces with fewer triangles than this (specks). Count; 0 keeps all.
    min_component_triangles: int = 20


@dataclass
class GravityConfig:
    """The up direction of a map from its dominant large horizontal plane (RANSAC, open3d)."""

    # Points are thinned to one per voxel of this size first (metres), so a plane's support counts
    # its area, not how close the camera came to it.
    voxel_m: float = 0.02
    # RANSAC inlier distance to a plane, metres (a few times the depth noise of a surfel map).
    distance_threshold_m: float = 0.015
    # RANSAC hypotheses per plane.
    ransac_iterations: int = 1000
    # Planes peeled off the map one after the other (largest first) before choosing among them.
    max_planes: int = 6
    # A plane counts as large when it holds at least this fraction of the thinned points. Unitless.
    min_plane_fraction: float = 0.05
    # The chosen plane's normal must be within this angle of the first camera's up (-y) axis,
    # degrees: a hand-held camera rolls and pitches well under this, while walls are ~90 deg off.
    max_tilt_deg: float = 45.0
    # Seed of open3d's RANSAC sampling (the same map gives the same frame every export).
    seed: int = 0


@dataclass
class ExportConfig:
    """What ``objectfusion export`` computes: the mesh and the gravity alignment."""

    meshing: MeshingConfig = field(default_factory=MeshingConfig)
    gravity: GravityConfig = field(default_factory=GravityConfig)
