"""surfels: an ElasticFusion-style dense RGB-D surfel SLAM engine.

Independent of the ``objectfusion`` and ``detection`` packages.
"""

from surfels.omp_wait import bound_openmp_spinning

# torch's OpenMP threads wait between the many small kernels of a frame by spinning a bounded
# time, then sleeping (surfels/omp_wait.py says why and how it was measured). libgomp reads this
# once, when torch loads, so it is set before anything here imports torch; a user's setting is kept.
bound_openmp_spinning()

from surfels.camera import Intrinsics, RGBDFrame, backproject, project, transform_points
from surfels.config import FusionConfig, MapConfig, RenderConfig, SLAMConfig
from surfels.map import SurfelMap
from surfels.map_io import load_map, save_map
from surfels.render import render_index, render_map
from surfels.slam import FrameResult, SurfelSLAM

__all__ = [
    "Intrinsics",
    "RGBDFrame",
    "backproject",
    "project",
    "transform_points",
    "SurfelMap",
    "render_map",
    "render_index",
    "save_map",
    "load_map",
    "SurfelSLAM",
    "FrameResult",
    "SLAMConfig",
    "MapConfig",
    "FusionConfig",
    "RenderConfig",
]
