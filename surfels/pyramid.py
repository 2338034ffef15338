"""Image pyramids for coarse-to-fine tracking: depth, intensity, vertex and normal maps per level.

Level 0 is full resolution; level l has ``2**l`` times fewer pixels per side. Every level uses the
pixel-centre convention of :meth:`surfels.camera.Intrinsics.scaled`: coarse pixel ``u'`` is centred
at fine coordinate ``2 u' + 0.5``, i.e. on the middle of a 2x2 block. The down-sampling below keeps
that convention (2x2 blocks, and a [1 3 3 1]/8 binomial filter centred on the block), so a point
projected with ``intrinsics.scaled(0.5 ** l)`` lands on the pixel whose data it should see.

Images are torch tensors (CPU or CUDA); everything is vectorised.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from surfels.camera import Intrinsics

# ITU-R BT.601 luma weights: the intensity that the photometric term compares, in [0, 1].
_LUMA = (0.299, 0.587, 0.114)


def intensity_from_rgb(color: torch.Tensor) -> torch.Tensor:
    """HxW float32 intensity in [0, 1] from an HxWx3 RGB image (uint8 0..255, or float in [0, 1])."""
    if color.ndim != 3 or color.shape[2] != 3:
        raise ValueError(f"intensity_from_rgb: colour must be HxWx3, got shape {tuple(color.shape)}")
    scale = 1.0 / 255.0 if color.dtype == torch.uint8 else 1.0
    c = color.to(torch.float32)
    return (c[..., 0] * _LUMA[0] + c[..., 1] * _LUMA[1] + c[..., 2] * _LUMA[2]) * scale


def level_intrinsics(intrinsics: Intrinsics, levels: int) -> list[Intrinsics]:
    """Intrinsics of each pyramid level (level 0 first)."""
    out = [intrinsics]
    for _ in range(1, levels):
        out.append(out[-1].scaled(0.5))
    return out


def _crop_even(x: torch.Tensor) -> torch.Tensor:
    """Crop the last two dims of ...xHxW to even sizes (the pyramid halves them exactly)."""
    h, w = x.shape[-2], x.shape[-1]
    return x[..., : h - h % 2, : w - w % 2]


def downsample_depth(depth: torch.Tensor, max_rel_jump: float = 0.03) -> torch.Tensor:
    """Halve an HxW depth map (metres, 0 = none) by validity-aware 2x2 averaging.

    A coarse pixel is the mean of the valid depths in its block; it is set to 0 (none) when the
    block straddles a depth discontinuity (max - min > ``max_rel_jump`` * mean), because the
    average of a foreground and a background depth is a point on neither surface.
    """
    d = _crop_even(depth).to(torch.float32)
    # The four pixels of every 2x2 block as four strided quarter-size images: a handful of
    # elementwise kernels (3x faster on a CPU than four 2x2 pooling passes).
    a, b, c, e = d[0::2, 0::2], d[0::2, 1::2], d[1::2, 0::2], d[1::2, 1::2]
    va, vb, vc, ve = a > 0, b > 0, c > 0, e > 0
    count = va.to(torch.float32) + vb + vc + ve
    mean = (a + b + c + e) / count.clamp(min=1.0)
    big = torch.maximum(torch.maximum(a, b), torch.maximum(c, e))
    # Minimum over valid pixels: invalid ones are lifted above every real depth first (one
    # where per pixel instead of a negate, multiply and add).
    lift = torch.tensor(1.0e9, dtype=torch.float32, device=d.device)
    small = torch.minimum(
        torch.minimum(torch.where(va, a, lift), torch.where(vb, b, lift)), torch.minimum(torch.where(vc, c, lift), torch.where(ve, e, lift))
    )
    ok = (count > 0) & (big - small <= max_rel_jump * mean)
    return mean * ok


def downsample_intensity(image: torch.Tensor, valid: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Halve an HxW intensity image with a separable [1 3 3 1]/8 binomial filter (stride 2).

    ``valid`` (HxW bool, optional) marks pixels that hold data (rendered model images have holes):
    the filter is then a normalised convolution over valid pixels only. Returns (image, valid) at
    the coarse level; a coarse pixel is valid when at least half of its filter weight was valid.
    """
    x = _crop_even(image)[None, None].to(torch.float32)
    k1 = torch.tensor([1.0, 3.0, 3.0, 1.0], dtype=torch.float32, device=image.device) / 8.0
    k = (k1[:, None] * k1[None, :])[None, None]
    if valid is None:
        y = F.conv2d(F.pad(x, (1, 1, 1, 1), mode="replicate"), k, stride=2)[0, 0]
        return y, torch.ones_like(y, dtype=torch.bool)
    m = _crop_even(valid)[None, None].to(torch.float32)
    num = F.conv2d(F.pad(x * m, (1, 1, 1, 1)), k, stride=2)[0, 0]
    den = F.conv2d(F.pad(m, (1, 1, 1, 1)), k, stride=2)[0, 0]
    ok = den >= 0.5
    return torch.where(ok, num / den.clamp(min=1e-6), torch.zeros_like(num)), ok


def backproject_torch(depth: torch.Tensor, intrinsics: Intrinsics) -> torch.Tensor:
    """HxWx3 camera-frame vertex map (metres) from an HxW depth map; depth 0 gives (0, 0, 0)."""
    return vertex_planes(depth, intrinsics).permute(1, 2, 0).contiguous()


def vertex_planes(depth: torch.Tensor, intrinsics: Intrinsics) -> torch.Tensor:
    """3xHxW camera-frame vertex map (x, y, z planes, metres) from an HxW depth map (0 = none).

    Per-component planes keep every later per-pixel operation a contiguous 2-D kernel.
    """
    h, w = depth.shape
    dev = depth.device
    # Ray directions (x/z per column, y/z per row): one broadcast product per plane.
    xr = (torch.arange(w, dtype=torch.float32, device=dev) - intrinsics.cx) / intrinsics.fx
    yr = (torch.arange(h, dtype=torch.float32, device=dev) - intrinsics.cy) / intrinsics.fy
    d = depth.to(torch.float32)
    out = torch.empty((3, h, w), dtype=torch.float32, device=dev)
    torch.mul(d, xr[None, :], out=out[0])
    torch.mul(d, yr[:, None], out=out[1])
    out[2] = d
    return out


def normals_from_vertices(vertex: torch.Tensor, valid: torch.Tensor, max_rel_jump: float = 0.05) -> tuple[torch.Tensor, torch.Tensor]:
    """Unit normals (HxWx3, same frame as ``vertex``) by central differences, facing the camera.

    The normal at a pixel is (V[u+1] - V[u-1]) x (V[v+1] - V[v-1]), sign-flipped to point towards
    the camera origin (normal . vertex < 0), which makes it independent of the sign of fy.
    Returns (normal, valid) where a pixel is valid only when its four neighbours are valid and lie
    within ``max_rel_jump`` * depth of it (no normals across depth discontinuities).
    """
    n, ok = normal_planes(vertex.permute(2, 0, 1), valid, max_rel_jump)
    return n.permute(1, 2, 0).contiguous(), ok


def normal_planes(vertex: torch.Tensor, valid: torch.Tensor, max_rel_jump: float = 0.05) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`normals_from_vertices` on 3xHxW planes: returns (3xHxW unit normals, HxW valid);
    invalid pixels have a zero normal."""
    _, h, w = vertex.shape
    n = torch.zeros((3, h, w), dtype=torch.float32, device=vertex.device)
    ok = torch.zeros((h, w), dtype=torch.bool, device=vertex.device)
    if h < 3 or w < 3:
        return n, ok
    V = vertex.contiguous()
    du = V[:, 1:-1, 2:] - V[:, 1:-1, :-2]
    dv = V[:, 2:, 1:-1] - V[:, :-2, 1:-1]
    c = V[:, 1:-1, 1:-1]
    nb_valid = valid[1:-1, 1:-1] & valid[1:-1, 2:] & valid[1:-1, :-2] & valid[2:, 1:-1] & valid[:-2, 1:-1]
    lim = (2 * max_rel_jump * c[2].abs()) ** 2 + 1e-18
    near = ((du * du).sum(0) < lim) & ((dv * dv).sum(0) < lim)
    cx = du[1] * dv[2] - du[2] * dv[1]
    cy = du[2] * dv[0] - du[0] * dv[2]
    cz = du[0] * dv[1] - du[1] * dv[0]
    norm = torch.sqrt(cx * cx + cy * cy + cz * cz)
    good = nb_valid & near & (norm > 1e-12)
    # Unit length, facing the camera, zero where not good: one scale factor per pixel.
    facing = cx * c[0] + cy * c[1] + cz * c[2]
    scale = (1.0 - 2.0 * (facing > 0)) * good / norm.clamp(min=1e-12)
    torch.mul(cx, scale, out=n[0, 1:-1, 1:-1])
    torch.mul(cy, scale, out=n[1, 1:-1, 1:-1])
    torch.mul(cz, scale, out=n[2, 1:-1, 1:-1])
    ok[1:-1, 1:-1] = good
    return n, ok


def sobel_gradients(image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Image derivatives d/du and d/dv (per pixel) of an HxW image by the 3x3 Sobel operator / 8
    (replicated border)."""
    x = F.pad(image[None, None].to(torch.float32), (1, 1, 1, 1), mode="replicate")[0, 0]
    # Separable: central difference along one axis, [1 2 1] smoothing along the other.
    dx = x[:, 2:] - x[:, :-2]
    dy = x[2:, :] - x[:-2, :]
    gu = (dx[:-2] + dx[2:] + 2.0 * dx[1:-1]) * 0.125
    gv = (dy[:, :-2] + dy[:, 2:] + 2.0 * dy[:, 1:-1]) * 0.125
    return gu, gv


def fill_holes(image: torch.Tensor, valid: torch.Tensor, passes: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """(image, valid) with the invalid pixels of an HxW image that have a valid 3x3 neighbour set
    to the mean of those neighbours, ``passes`` times (each pass reaches one pixel farther); valid
    pixels keep their value. For rendered model images, whose point render leaves holes."""
    x = image.to(torch.float32)
    v = valid
    ones = torch.ones((1, 1, 3, 3), dtype=torch.float32, device=image.device)
    for _ in range(passes):
        vf = v.to(torch.float32)
        num = F.conv2d((x * vf)[None, None], ones, padding=1)[0, 0]
        den = F.conv2d(vf[None, None], ones, padding=1)[0, 0]
        new = ~v & (den > 0)
        x = torch.where(new, num / den.clamp(min=1.0), x)
        v = v | new
    return x, v


def erode_valid(valid: torch.Tensor, radius: int = 1) -> torch.Tensor:
    """Shrink a bool mask by ``radius`` pixels (a pixel stays True only if its square neighbourhood is)."""
    h, w = valid.shape
    k = 2 * radius + 1
    x = F.pad(valid[None, None].to(torch.uint8), (radius,) * 4, value=0)[0, 0].bool()
    # Separable AND: along rows, then along columns.
    rows = x[:, 0:w]
    for i in range(1, k):
        rows = rows & x[:, i : i + w]
    out = rows[0:h]
    for i in range(1, k):
        out = out & rows[i : i + h]
    return out


def to_tensor(array: np.ndarray | torch.Tensor, device: torch.device | str = "cpu") -> torch.Tensor:
    """A numpy array or tensor as a tensor on ``device`` (no copy when already there)."""
    if isinstance(array, torch.Tensor):
        return array.to(device)
    return torch.from_numpy(np.ascontiguousarray(array)).to(device)
