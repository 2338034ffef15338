"""surfels: an ElasticFusion-style dense RGB-D surfel SLAM engine.

Independent of the ``objectfusion`` and ``detection`` packages.
"""

import os

# torch's OpenMP workers spin-wait between the many small kernels of a frame. When the cores are
# shared (a detector thread, a viewer, other processes) that spinning starves the real work:
# measured here on 2 cores under load, 0.24 frames/s spinning vs 1.6 frames/s passive. This must
# be set before torch is first imported; a value the user already set is kept.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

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
