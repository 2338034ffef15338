"""Per-frame measurement maps for fusion: vertices, normals, surfel radius and confidence per pixel.

Follows ElasticFusion (Whelan et al. 2016, §3): for each pixel with valid depth,

- vertex  v = z K^-1 (u, v, 1): camera frame, metres, from the RAW depth;
- normal  n by central differences (v[u+1] - v[u-1]) x (v[v+1] - v[v-1]) on the (optionally
  bilateral-filtered) vertex map, flipped to face the camera (n . v < 0), so it does not depend on
  the sign of fy; no normal across depth discontinuities;
- radius  r = sqrt(2) z / f / |n . ray|, capped at ``radius_cap`` * sqrt(2) z / f: the disc that
  covers the pixel's footprint on a surface seen at an angle (f = sqrt(|fx fy|): a footprint is a
  length, so here, and only here, the focal lengths' magnitudes are used);
- confidence  a = exp(-gamma^2 / (2 sigma^2)) with gamma the pixel's distance from the principal
  point normalised by the image's half diagonal (EF: sigma = 0.6): the lens edges are trusted less.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import torch

from surfels.camera import Intrinsics
from surfels.config import FusionConfig


@dataclass
class Measurement:
    """One frame's measurements, all HxW[x3] torch tensors on one device.

    valid:      bool, depth in range AND a normal could be computed (only these pixels are fused).
    has_depth:  bool, depth in range (normals may be missing).
    vertex:     float32 camera-frame points, metres (0 where no depth).
    normal:     float32 camera-frame unit normals facing the camera (0 where invalid).
    color:      float32 RGB in [0, 1].
    radius:     float32 surfel radius, metres.
    confidence: float32 initial confidence in (0, 1].
    """

    valid: torch.Tensor
    has_depth: torch.Tensor
    vertex: torch.Tensor
    normal: torch.Tensor
    color: torch.Tensor
    radius: torch.Tensor
    confidence: torch.Tensor


def bilateral_filter_depth(depth: np.ndarray, diameter: int, sigma_depth: float, sigma_space: float) -> np.ndarray:
    """Edge-preserving smoothing of an HxW float32 depth map (metres, 0 = none) with cv2.

    Pixels without depth stay 0, and depths more than a few ``sigma_depth`` apart do not mix; the
    zeros of missing pixels could still pull valid neighbours down a little, so the result is
    renormalised by filtering the validity mask the same way.
    """
    import cv2

    d = np.ascontiguousarray(depth, dtype=np.float32)
    valid = (d > 0).astype(np.float32)
    # The range kernel treats a missing pixel (0) as a depth far from any real one: weight ~ 0.
    f = cv2.bilateralFilter(d, diameter, sigma_depth, sigma_space)
    return np.where(valid > 0, f, 0.0).astype(np.float32)


def fusion_levels(width: int, max_width: int) -> int:
    """How many times a frame ``width`` pixels wide is halved to be at most ``max_width`` wide
    (0 when ``max_width`` is 0 or the frame already fits)."""
    levels = 0
    while max_width > 0 and (width >> levels) > max_width:
        levels += 1
    return levels


def fusion_intrinsics(intrinsics: Intrinsics, levels: int) -> Intrinsics:
    """The camera of a frame halved ``levels`` times by :func:`downsample_frame`: focal lengths and
    principal point by :meth:`Intrinsics.scaled`, and the size of the arrays it returns (each
    halving drops an odd last row or column, so the size is floored, never rounded up)."""
    if levels <= 0:
        return intrinsics
    return replace(intrinsics.scaled(0.5**levels), width=intrinsics.width >> levels, height=intrinsics.height >> levels)


def downsample_frame(depth: np.ndarray, color: np.ndarray, levels: int, max_rel_jump: float = 0.03) -> tuple[np.ndarray, np.ndarray]:
    """Halve an HxW depth (float32 metres, 0 = none) and HxWx3 uint8 RGB frame ``levels`` times.

    Depth: the mean of the valid depths of each 2x2 block, none where the block straddles a depth
    step (:func:`surfels.pyramid.downsample_depth`); colour: the 2x2 block mean. Both follow the
    pixel-centre convention of :meth:`surfels.camera.Intrinsics.scaled` (coarse pixel u' is centred
    at fine 2 u' + 0.5), so the result pairs with ``intrinsics.scaled(0.5 ** levels)``.
    """
    if levels <= 0:
        return depth, color
    import cv2

    from surfels.pyramid import downsample_depth

    d = torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32))
    c = np.ascontiguousarray(color)
    for _ in range(levels):
        d = downsample_depth(d, max_rel_jump)
        h, w = c.shape[0] // 2, c.shape[1] // 2
        c = cv2.resize(c[: 2 * h, : 2 * w], (w, h), interpolation=cv2.INTER_AREA)
    return d.numpy(), c


def unit_ray_planes(intrinsics: Intrinsics, device: str | torch.device = "cpu") -> torch.Tensor:
    """3 x H x W float32: the unit viewing ray (camera frame) through every pixel centre."""
    h, w = intrinsics.height, intrinsics.width
    x = ((torch.arange(w, dtype=torch.float32, device=device) - intrinsics.cx) / intrinsics.fx).expand(h, w)
    y = ((torch.arange(h, dtype=torch.float32, device=device) - intrinsics.cy) / intrinsics.fy)[:, None].expand(h, w)
    ray = torch.stack([x, y, torch.ones((h, w), dtype=torch.float32, device=device)])
    return ray / ray.norm(dim=0, keepdim=True)


class MeasurementBuilder:
    """Builds :class:`Measurement` s for one camera; per-pixel constants are computed once."""

    def __init__(self, intrinsics: Intrinsics, config: FusionConfig, device: str | torch.device = "cpu") -> None:
        self.intrinsics = intrinsics
        self.config = config
        self.device = torch.device(device)
        h, w = intrinsics.height, intrinsics.width
        u = torch.arange(w, dtype=torch.float32, device=self.device)
        v = torch.arange(h, dtype=torch.float32, device=self.device)
        self.ray_x = ((u - intrinsics.cx) / intrinsics.fx)[None, :].expand(h, w)
        self.ray_y = ((v - intrinsics.cy) / intrinsics.fy)[:, None].expand(h, w)
        # Unit viewing ray per pixel, to measure the normal's angle to it.
        self._ray_unit_planes = tuple(unit_ray_planes(intrinsics, self.device))
        half_diag = math.hypot(0.5 * w, 0.5 * h)
        du = u[None, :] - intrinsics.cx
        dv = v[:, None] - intrinsics.cy
        gamma = torch.sqrt(du * du + dv * dv) / half_diag
        self.pixel_confidence = torch.exp(-(gamma * gamma) / (2.0 * config.confidence_sigma**2))
        self.footprint = math.sqrt(2.0) / math.sqrt(abs(intrinsics.fx * intrinsics.fy))

    def vertex_map(self, depth: torch.Tensor) -> torch.Tensor:
        """HxWx3 camera-frame vertices (metres) from HxW depth (0 gives 0)."""
        return torch.stack([self.ray_x * depth, self.ray_y * depth, depth], dim=-1)

    def normal_map(self, vertex: torch.Tensor, has_depth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Unit normals facing the camera by central differences; (normal, ok)."""
        nx, ny, nz, ok = self._normal_planes(vertex[..., 0], vertex[..., 1], vertex[..., 2], has_depth)
        return torch.stack([nx, ny, nz], dim=-1), ok

    def _normal_planes(self, x: torch.Tensor, y: torch.Tensor, z: torch.Tensor, has_depth: torch.Tensor):
        """:meth:`normal_map` on per-component HxW planes (x, y, z of the vertices): returns the
        normal's planes and ok. Per-component 2-D kernels are several times faster on CPU than
        reductions and cross products over a trailing dimension of size 3."""
        h, w = has_depth.shape
        nx, ny, nz = (torch.zeros((h, w), dtype=x.dtype, device=x.device) for _ in range(3))
        ok = torch.zeros_like(has_depth)
        if h < 3 or w < 3:
            return nx, ny, nz, ok
        c = (x[1:-1, 1:-1], y[1:-1, 1:-1], z[1:-1, 1:-1])
        dx = [a[1:-1, 2:] - a[1:-1, :-2] for a in (x, y, z)]
        dy = [a[2:, 1:-1] - a[:-2, 1:-1] for a in (x, y, z)]
        nb = has_depth[1:-1, 2:] & has_depth[1:-1, :-2] & has_depth[2:, 1:-1] & has_depth[:-2, 1:-1] & has_depth[1:-1, 1:-1]
        lim = 2.0 * self.config.normal_max_rel_jump * c[2]
        # Central differences straddling a depth step would give a normal of neither surface.
        smooth = (dx[2].abs() < lim) & (dy[2].abs() < lim)
        cx = dx[1] * dy[2] - dx[2] * dy[1]
        cy = dx[2] * dy[0] - dx[0] * dy[2]
        cz = dx[0] * dy[1] - dx[1] * dy[0]
        norm = torch.sqrt(cx * cx + cy * cy + cz * cz)
        good = nb & smooth & (norm > 1e-12)
        # Unit length, facing the camera (n . v < 0), zero where not good: one factor per pixel.
        facing = cx * c[0] + cy * c[1] + cz * c[2]
        scale = torch.where(good, torch.where(facing > 0, -1.0, 1.0) / norm.clamp(min=1e-12), torch.zeros_like(norm))
        torch.mul(cx, scale, out=nx[1:-1, 1:-1])
        torch.mul(cy, scale, out=ny[1:-1, 1:-1])
        torch.mul(cz, scale, out=nz[1:-1, 1:-1])
        ok[1:-1, 1:-1] = good
        return nx, ny, nz, ok

    def build(self, depth: np.ndarray, color: np.ndarray) -> Measurement:
        """Measurement maps from HxW float32 depth (metres, 0 = none) and HxWx3 uint8 RGB."""
        cfg = self.config
        h, w = self.intrinsics.height, self.intrinsics.width
        if depth.shape != (h, w):
            raise ValueError(f"MeasurementBuilder: depth is {depth.shape[1]}x{depth.shape[0]}, intrinsics are {w}x{h}")
        d_raw = torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32)).to(self.device)
        has_depth = (d_raw >= cfg.depth_min) & (d_raw <= cfg.depth_max)
        d_raw = torch.where(has_depth, d_raw, torch.zeros_like(d_raw))
        if cfg.bilateral_filter and self.device.type == "cpu":
            d_f = torch.from_numpy(bilateral_filter_depth(d_raw.numpy(), cfg.bilateral_diameter, cfg.bilateral_sigma_depth,
                                                          cfg.bilateral_sigma_space))
        elif cfg.bilateral_filter:
            # On a GPU: filter the frame on the host, where it arrives, and upload the result beside
            # the raw depth, instead of copying the uploaded depth back (one host round trip less).
            host = np.ascontiguousarray(depth, dtype=np.float32)
            host = np.where((host >= cfg.depth_min) & (host <= cfg.depth_max), host, np.float32(0))
            d_f = torch.from_numpy(
                bilateral_filter_depth(host, cfg.bilateral_diameter, cfg.bilateral_sigma_depth, cfg.bilateral_sigma_space)
            ).to(self.device, non_blocking=True)
        else:
            d_f = d_raw
        vertex = self.vertex_map(d_raw)
        d_n = d_f if cfg.bilateral_filter else d_raw
        nx, ny, nz, n_ok = self._normal_planes(self.ray_x * d_n, self.ray_y * d_n, d_n, has_depth)
        normal = torch.stack([nx, ny, nz], dim=-1)
        valid = has_depth & n_ok
        rx, ry, rz = self._ray_unit_planes
        cos_view = (nx * rx + ny * ry + nz * rz).abs()
        base = self.footprint * d_raw
        radius = torch.minimum(base / cos_view.clamp(min=1e-3), cfg.radius_cap * base)
        rgb = torch.from_numpy(np.ascontiguousarray(color)).to(self.device).to(torch.float32) * (1.0 / 255.0)
        return Measurement(
            valid=valid,
            has_depth=has_depth,
            vertex=vertex,
            normal=normal,
            color=rgb,
            radius=radius,
            confidence=self.pixel_confidence,
        )
