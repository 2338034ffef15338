"""Records shared between the surfel map, its renderer and the tracker."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from surfels.camera import Intrinsics


@dataclass
class MapRender:
    """The surfel map seen from one camera (z-buffered: nearest surfel wins each pixel).

    index:  HxW int64, id (row) of the surfel seen at each pixel, -1 where none.
    depth:  HxW float32, camera-frame z in metres, 0 where none.
    color:  HxWx3 float32 RGB in [0, 1].
    vertex: HxWx3 float32 surfel positions, world frame, metres (0 where none).
    normal: HxWx3 float32 unit surfel normals, world frame (0 where none).
    T_wc:   4x4 float64 pose of the camera that rendered (camera-to-world).
    intrinsics: the camera's intrinsics.
    """

    index: torch.Tensor
    depth: torch.Tensor
    color: torch.Tensor
    vertex: torch.Tensor
    normal: torch.Tensor
    T_wc: np.ndarray
    intrinsics: Intrinsics

    @property
    def valid(self) -> torch.Tensor:
        """HxW bool, True where a surfel was rendered."""
        return self.index >= 0
