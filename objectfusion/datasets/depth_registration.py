"""Depth from its own camera re-projected into the colour camera (what RealSense calls "align to
colour"), for recordings whose depth is not registered to colour.

Each valid depth pixel is lifted to 3D with the depth intrinsics, moved into the colour camera by
``T_color_depth`` (4x4, metres), and projected with the colour intrinsics onto the nearest colour
pixel; where several land on one pixel the nearest surface wins (a z-buffer). Colour pixels no
depth pixel lands on stay 0 (no measurement): upsampling to a larger colour image leaves holes
rather than invented depth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from surfels.camera import Intrinsics


@dataclass(frozen=True)
class DepthRegistration:
    """Re-projects depth images of the ``depth`` camera into the ``color`` camera."""

    depth: Intrinsics
    color: Intrinsics
    T_color_depth: np.ndarray

    def is_identity(self) -> bool:
        return self.depth == self.color and np.allclose(self.T_color_depth, np.eye(4), atol=1e-12)

    def __call__(self, depth: np.ndarray) -> np.ndarray:
        """HxW float32 metres in the depth camera -> H'xW' float32 metres in the colour camera."""
        if self.is_identity():
            return depth
        d, c = self.depth, self.color
        v, u = np.nonzero(depth > 0)
        z = depth[v, u].astype(np.float64)
        pts = np.stack([(u - d.cx) / d.fx * z, (v - d.cy) / d.fy * z, z], axis=1)
        R, t = self.T_color_depth[:3, :3], self.T_color_depth[:3, 3]
        p = pts @ R.T + t
        front = p[:, 2] > 1e-6
        p = p[front]
        uc = np.round(c.fx * p[:, 0] / p[:, 2] + c.cx).astype(np.int64)
        vc = np.round(c.fy * p[:, 1] / p[:, 2] + c.cy).astype(np.int64)
        inside = (uc >= 0) & (uc < c.width) & (vc >= 0) & (vc < c.height)
        pix, zc = vc[inside] * c.width + uc[inside], p[inside, 2]
        out = np.zeros(c.height * c.width, np.float32)
        if len(pix):
            order = np.lexsort((zc, pix))  # by pixel, nearest first
            first = order[np.r_[True, pix[order][1:] != pix[order][:-1]]]
            out[pix[first]] = zc[first].astype(np.float32)
        return out.reshape(c.height, c.width)
