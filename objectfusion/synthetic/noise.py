"""Kinect-like depth and colour noise.

Depth model (structured-light sensors such as Kinect v1 / Xtion):
- axial noise sigma(z) = a + b * (z - z0)^2 metres (Nguyen, Izadi & Lovell 2012, 3DIMPVT);
- disparity quantisation: the sensor measures disparity d = f * baseline / z in steps of
  ``disparity_step_px`` (1/8 px), so depth comes in steps that grow with z^2;
- missing values: outside [min_range, max_range], at grazing incidence, in a band around depth
  discontinuities (where the projector pattern is occluded or smeared), and a few at random.
"""

from __future__ import annotations

import cv2
import numpy as np

from objectfusion.synthetic.config import DepthNoiseConfig


def axial_sigma(z: np.ndarray, cfg: DepthNoiseConfig) -> np.ndarray:
    """Standard deviation of the depth noise (metres) at depth z (metres)."""
    return cfg.sigma_a + cfg.sigma_b * (z - cfg.sigma_z0) ** 2


def depth_edges(depth: np.ndarray, relative_jump: float, band_px: int) -> np.ndarray:
    """HxW bool: pixels whose (2*band_px+1)^2 neighbourhood spans more than ``relative_jump`` * depth.

    depth: HxW float32 metres, 0 = none (treated as a discontinuity against its neighbours).
    """
    k = np.ones((2 * band_px + 1, 2 * band_px + 1), np.uint8)
    big = np.where(depth > 0, depth, np.float32(1e4)).astype(np.float32, copy=False)
    hi = cv2.dilate(big, k)
    lo = cv2.erode(big, k)
    # hi - lo > jump * lo, as hi > (1 + jump) lo: one pass and one temporary fewer
    lo *= np.float32(1.0 + relative_jump)
    return hi > lo


class SamplePool:
    """A block of random samples drawn once; each frame reads a window of it at a random offset.

    Drawing 1.2 million random samples per frame costs more than the rest of the noise model;
    windows at independent random offsets are statistically the same for a sensor model and
    keep every frame reproducible from (seed, index).
    """

    def __init__(self, samples: np.ndarray):
        self.samples = samples

    def window(self, rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
        n = int(np.prod(shape))
        if n > self.samples.size:
            raise ValueError(f"noise pool of {self.samples.size} samples is smaller than the {n} requested")
        start = int(rng.integers(0, self.samples.size - n + 1))
        return self.samples[start : start + n].reshape(shape)


class GaussianPool(SamplePool):
    """``size`` standard-normal float32 samples."""

    def __init__(self, rng: np.random.Generator, size: int):
        super().__init__(rng.standard_normal(int(size), dtype=np.float32))


class UniformPool(SamplePool):
    """``size`` float32 samples uniform in [0, 1)."""

    def __init__(self, rng: np.random.Generator, size: int):
        super().__init__(rng.random(int(size), dtype=np.float32))


class QuantisedGaussianPool(SamplePool):
    """``size`` int8 samples round(sigma * N(0, 1)) (saturated to +-127): colour noise of ``sigma``
    8-bit levels, ready to add to a uint8 image."""

    def __init__(self, rng: np.random.Generator, size: int, sigma: float):
        self.sigma = float(sigma)
        gauss = rng.standard_normal(int(size), dtype=np.float32)
        super().__init__(np.clip(np.rint(gauss * np.float32(sigma)), -127, 127).astype(np.int8))


def noisy_depth(depth: np.ndarray, cos_incidence: np.ndarray, focal_px: float, rng: np.random.Generator,
                cfg: DepthNoiseConfig, pool: GaussianPool | None = None, uniform_pool: UniformPool | None = None) -> np.ndarray:
    """Kinect-like measurement of an exact depth map.

    depth: HxW float32 metres along the optical axis, 0 = no surface. cos_incidence: HxW cosine
    of the angle between the viewing ray and the surface normal. focal_px: focal length in pixels
    (sign ignored only for the disparity magnitude). pool / uniform_pool: optional sources of the
    Gaussian / uniform samples (default: drawn from ``rng``). Returns HxW float32 metres, 0 = missing.
    """
    f32 = np.float32
    z = depth.astype(np.float32, copy=False)
    valid = (z >= f32(cfg.min_range)) & (z <= f32(cfg.max_range))
    valid &= cos_incidence >= f32(np.cos(np.radians(cfg.grazing_angle_deg)))
    if cfg.edge_dropout > 0 or cfg.random_dropout > 0:
        # one uniform sample per pixel decides both kinds of dropout
        p_random = f32(cfg.random_dropout)
        if cfg.edge_dropout > 0:
            drop_p = np.where(depth_edges(z, cfg.edge_relative_jump, cfg.edge_band_px), f32(cfg.edge_dropout), p_random)
        else:
            drop_p = p_random
        uniform = rng.random(z.shape, dtype=np.float32) if uniform_pool is None else uniform_pool.window(rng, z.shape)
        valid &= uniform >= drop_p
    gauss = rng.standard_normal(z.shape, dtype=np.float32) if pool is None else pool.window(rng, z.shape)
    sigma = z - f32(cfg.sigma_z0)
    sigma *= sigma
    sigma *= f32(cfg.sigma_b)
    sigma += f32(cfg.sigma_a)
    noisy = sigma * gauss
    noisy += z
    if cfg.disparity_step_px > 0:
        # disparity in steps: d = round(f b / (z step)) step, z = f b / d
        bf_step = f32(abs(focal_px) * cfg.baseline / cfg.disparity_step_px)
        with np.errstate(divide="ignore", invalid="ignore"):
            steps = np.rint(bf_step / noisy)
            noisy = bf_step / steps
    valid &= noisy > 0  # also false for nan; inf (zero disparity steps) is beyond max_range below
    valid &= noisy < f32(np.inf)
    return np.where(valid, noisy, f32(0.0))


def noisy_color(color: np.ndarray, sigma: float, rng: np.random.Generator,
                pool: GaussianPool | QuantisedGaussianPool | None = None) -> np.ndarray:
    """HxWx3 uint8 colour with additive Gaussian noise of ``sigma`` intensity levels (rounded, saturated).

    pool: optional source of the samples: a GaussianPool, or (fastest) a QuantisedGaussianPool
    drawn for this ``sigma``."""
    if sigma <= 0:
        return color
    if isinstance(pool, QuantisedGaussianPool):
        if pool.sigma != float(sigma):
            raise ValueError(f"colour noise pool was drawn for sigma {pool.sigma}, asked for {sigma}")
        noise = pool.window(rng, color.shape)
    else:
        gauss = rng.standard_normal(color.shape, dtype=np.float32) if pool is None else pool.window(rng, color.shape)
        noise = np.rint(gauss * np.float32(sigma)).astype(np.int16)
    return cv2.add(color, noise, dtype=cv2.CV_8U)  # computed in a wider type, saturated to 0..255
