"""Rotation-only photometric pre-alignment of a live frame to the model prediction (SO(3)).

ElasticFusion's released implementation (an SO(3) step before its ICP + RGB solve; the papers do
not describe it) first estimates the rotation between two images on a coarse pyramid level and
starts the full solve from it: under fast rotation the constant-velocity guess can be several degrees off, which
at 160x120 is already farther than projective ICP association reaches. A pure rotation about the
camera centre maps pixels by the homography ``K R K^-1`` whatever their depth, so the rotation can
be found from intensity alone, on every pixel (no depth needed), in a few Gauss-Newton steps of a
3-parameter problem.

Here the second image is the model rendered at the previous pose (the render the tracker aligns
to), not the previous live frame, so nothing is kept between frames. Geometry (in the render
camera frame ``r``, as in :mod:`surfels.tracking`): live pixel ``x`` has ray ``p = K_live^-1 x``;
its rotated ray ``q = R_rc p`` projects to ``u = pi(q)`` in the render; the residual is
``I_model(u) - I_live(x)``. For the left update ``R <- exp(w) R``, ``dq = w x q``, so the Jacobian
row is ``q x a`` with ``a = grad(I_model) . dpi/dq`` (the photometric Jacobian of the tracker).
Residuals are normalised by their robust (MAD) scale and Huber-weighted.

The result is applied only when it lowers the photometric RMSE over the pixels valid both before
and after (a wrong pre-alignment must never be worse than the constant-velocity guess).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from surfels.camera import Intrinsics
from surfels.pyramid import downsample_intensity, erode_valid, sobel_gradients


@dataclass
class PrealignResult:
    """R_rc: 3x3 float64 rotation of the live camera in the render camera frame (the input when
    not ``applied``). applied: whether the estimate lowered the photometric error. rmse_before /
    rmse_after: photometric RMSE (intensity in [0, 1]) over the pixels valid in both; iterations."""

    R_rc: np.ndarray
    applied: bool
    rmse_before: float
    rmse_after: float
    iterations: int


def _so3_exp(w: np.ndarray) -> np.ndarray:
    theta = float(np.linalg.norm(w))
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if theta < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + math.sin(theta) / theta * K + (1.0 - math.cos(theta)) / theta**2 * (K @ K)


def pixel_rays(intrinsics: Intrinsics, device: torch.device | str = "cpu") -> torch.Tensor:
    """3 x (H*W) float32 rays ``K^-1 (u, v, 1)`` of every pixel (row-major), z = 1."""
    h, w = intrinsics.height, intrinsics.width
    xr = (torch.arange(w, dtype=torch.float32, device=device) - intrinsics.cx) / intrinsics.fx
    yr = (torch.arange(h, dtype=torch.float32, device=device) - intrinsics.cy) / intrinsics.fy
    rays = torch.ones((3, h, w), dtype=torch.float32, device=device)
    rays[0] = xr[None, :]
    rays[1] = yr[:, None]
    return rays.reshape(3, -1)


def _sample(photo: torch.Tensor, K: Intrinsics, q: torch.Tensor):
    """Model samples at the projections of rays q (3 x N): (intensity, fx dI/du, fy dI/dv,
    valid, u, v, 1/z), each N."""
    inv_z = q[2].clamp(min=1e-6).reciprocal()
    u = q[0] * inv_z * K.fx + K.cx
    v = q[1] * inv_z * K.fy + K.cy
    grid = torch.stack([u * (2.0 / max(K.width - 1, 1)) - 1.0, v * (2.0 / max(K.height - 1, 1)) - 1.0], dim=1)
    s = F.grid_sample(photo, grid[None, None], mode="bilinear", padding_mode="zeros", align_corners=True)[0, :, 0]
    valid = (s[3] > 0.999) & (q[2] > 1e-6)
    return s[0], s[1], s[2], valid, inv_z


def prealign_rotation(live_image: torch.Tensor, rays: torch.Tensor, photo: torch.Tensor, model_K: Intrinsics,
                      R_init: np.ndarray, iterations: int = 10, huber_k: float = 1.345, sigma_floor: float = 0.004,
                      max_residual: float = 0.3, min_pixels: int = 200, eps_rad: float = 1.0e-4,
                      accept: bool = True) -> PrealignResult:
    """Rotation ``R_rc`` that aligns the live intensity to the model's, starting from ``R_init``.

    live_image: H x W float32 live intensity in [0, 1] at the level of ``rays`` (3 x H*W, from
    :func:`pixel_rays` of the live intrinsics at that level). photo: 1 x 4 x h x w model image
    (intensity, fx dI/du, fy dI/dv, gradient validity; the tracker's ``_ModelLevel.photo``) with
    intrinsics ``model_K``. R_init: 3x3 initial rotation of the live camera in the render frame.
    Residuals above ``max_residual`` are outliers; fewer than ``min_pixels`` valid pixels stop the
    solve (the input is returned, not applied). accept=False skips the final accept test (the
    estimate is returned as applied, its RMSEs NaN): for the coarse levels of
    :func:`prealign_coarse_to_fine`, whose result is tested once at the end.
    """
    R0 = np.asarray(R_init, dtype=np.float64)
    R = R0.copy()
    live = live_image.reshape(-1).to(torch.float32)
    dev = live.device
    n_iter = 0
    first_valid = None  # set on the first iteration (only whether any pixel was usable matters)
    for _ in range(max(0, iterations)):
        q = torch.as_tensor(R, dtype=torch.float32, device=dev) @ rays
        I, gx, gy, valid, inv_z = _sample(photo, model_K, q)
        r = I - live
        ok = valid & (r.abs() < max_residual)
        if first_valid is None:
            first_valid = ok
        n_ok = int(ok.sum())
        if n_ok < min_pixels:
            break
        sigma = max(sigma_floor, 1.4826 * float(r[ok].abs().median()))
        w = (huber_k * sigma / r.abs().clamp(min=1e-12)).clamp(max=1.0) * ok / sigma**2
        # a = grad(I) . dpi/dq; row = q x a.
        ax, ay = gx * inv_z, gy * inv_z
        az = -(ax * q[0] + ay * q[1]) * inv_z
        J = torch.stack([q[1] * az - q[2] * ay, q[2] * ax - q[0] * az, q[0] * ay - q[1] * ax])
        Jw = J * w
        H = (Jw @ J.T).to(torch.float64).cpu().numpy()
        g = (Jw @ r).to(torch.float64).cpu().numpy()
        n_iter += 1
        try:
            step = -np.linalg.solve(H + 1e-9 * np.trace(H) * np.eye(3), g)
        except np.linalg.LinAlgError:
            break
        R = _so3_exp(step) @ R
        if float(np.linalg.norm(step)) < eps_rad:
            break
    if first_valid is None or n_iter == 0:
        return PrealignResult(R0, False, float("nan"), float("nan"), n_iter)
    if not accept:
        return PrealignResult(R, True, float("nan"), float("nan"), n_iter)
    out = _accept(live, rays, photo, model_K, R0, R, max_residual, min_pixels)
    out.iterations = n_iter
    return out


def _accept(live: torch.Tensor, rays: torch.Tensor, photo: torch.Tensor, model_K: Intrinsics, R0: np.ndarray,
            R: np.ndarray, max_residual: float, min_pixels: int) -> PrealignResult:
    """R when it lowers the photometric RMSE against R0 over the pixels valid under both, else R0."""
    live = live.reshape(-1).to(torch.float32)
    dev = live.device

    def residuals(Rm: np.ndarray):
        q = torch.as_tensor(Rm, dtype=torch.float32, device=dev) @ rays
        I, _, _, valid, _ = _sample(photo, model_K, q)
        r = I - live
        return r, valid & (r.abs() < max_residual)

    r0, m0 = residuals(R0)
    r1, m1 = residuals(R)
    both = m0 & m1
    n = int(both.sum())
    if n < min_pixels:
        return PrealignResult(R0, False, float("nan"), float("nan"), 0)
    e0 = math.sqrt(float((r0[both] ** 2).mean()))
    e1 = math.sqrt(float((r1[both] ** 2).mean()))
    # The common pixel set favours neither; also demand that the estimate keeps most of the
    # initially valid pixels in view (a rotation that slides the image off the render "explains"
    # fewer pixels better).
    applied = e1 < e0 and int(m1.sum()) >= 0.5 * int(m0.sum())
    return PrealignResult(R if applied else R0, applied, e0, e1, 0)


def model_photo(image: torch.Tensor, valid: torch.Tensor, K: Intrinsics) -> torch.Tensor:
    """1 x 4 x H x W model image of an HxW intensity with validity: (intensity, fx dI/du,
    fy dI/dv, gradient validity), the layout :func:`prealign_rotation` samples."""
    gu, gv = sobel_gradients(image)
    return torch.stack([image, gu * K.fx, gv * K.fy, erode_valid(valid, 1).to(torch.float32)])[None]


def prealign_coarse_to_fine(live_image: torch.Tensor, live_K: Intrinsics, photo: torch.Tensor, model_K: Intrinsics,
                            R_init: np.ndarray, extra_levels: int = 2, iterations: int = 10, stop_level: int = 1,
                            rays_cache: dict | None = None, **kwargs) -> PrealignResult:
    """:func:`prealign_rotation` coarse to fine over ``extra_levels`` further halvings of both
    images (the [1 3 3 1] binomial pyramid of surfels.pyramid, which also blurs: the basin of a
    photometric solve is about a quarter of the shortest wavelength left in the image), from the
    coarsest up to level ``stop_level`` (0 = the given images; 1 by default: the caller's ICP +
    RGB solve refines at the given level anyway, and one level up costs a quarter as much). Each
    level starts from the previous level's estimate; one accept test at ``stop_level`` (a lower
    photometric error than ``R_init``) decides whether the result is used.
    rays_cache: optional dict to keep the per-level pixel rays between calls."""
    lives, Kls, photos, Kms = [live_image], [live_K], [photo], [model_K]
    img, valid = photo[0, 0], photo[0, 3] > 0.5
    for _ in range(max(0, extra_levels)):
        if min(lives[-1].shape) < 16:
            break
        lives.append(downsample_intensity(lives[-1])[0])
        Kls.append(Kls[-1].scaled(0.5))
        img, valid = downsample_intensity(img, valid)
        Kms.append(Kms[-1].scaled(0.5))
        photos.append(model_photo(img, valid, Kms[-1]))
    stop = min(max(0, stop_level), len(lives) - 1)
    R0 = np.asarray(R_init, dtype=np.float64)
    R = R0
    n_iter = 0
    for lvl in range(len(lives) - 1, stop - 1, -1):
        res = prealign_rotation(lives[lvl], _rays(Kls[lvl], lives[lvl].device, rays_cache), photos[lvl], Kms[lvl], R,
                                iterations=iterations, accept=False, **kwargs)
        n_iter += res.iterations
        R = res.R_rc
    final = _accept(lives[stop], _rays(Kls[stop], live_image.device, rays_cache), photos[stop], Kms[stop], R0, R,
                    kwargs.get("max_residual", 0.3), kwargs.get("min_pixels", 200))
    final.iterations = n_iter
    return final


def _rays(K: Intrinsics, device, cache: dict | None) -> torch.Tensor:
    if cache is None:
        return pixel_rays(K, device)
    key = (K.width, K.height, K.fx, K.fy, K.cx, K.cy, str(device))
    if key not in cache:
        cache[key] = pixel_rays(K, device)
    return cache[key]
