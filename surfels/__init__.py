"""surfels: an ElasticFusion-style dense RGB-D surfel SLAM engine.

Independent of the ``objectfusion`` and ``detection`` packages.
"""

from surfels.camera import Intrinsics, RGBDFrame, backproject, project, transform_points

__all__ = ["Intrinsics", "RGBDFrame", "backproject", "project", "transform_points"]
