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
    poisson_max_depth: int = 10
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
class ExportConfig:
    """What ``objectfusion export`` writes."""

    meshing: MeshingConfig = field(default_factory=MeshingConfig)
