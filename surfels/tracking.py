"""Frame-to-model camera tracking: joint point-to-plane ICP + photometric (RGB) alignment.

ElasticFusion's tracker (Whelan et al. 2015, after KinectFusion and DVO): the live RGB-D frame is
aligned to the map rendered at the previous pose (:class:`surfels.records.MapRender`), coarse to
fine over an image pyramid, by Gauss-Newton on se(3).

Geometry of one iteration (all in the *render camera* frame ``r``, the frame of ``model.T_wc``,
which keeps coordinates near the origin and the 6x6 system well scaled):

- ``T_rc`` maps live-camera points into the render camera (initially ``inv(model.T_wc) @ T_init``).
- Projective data association: live vertex ``p = T_rc p_live`` is projected with the render
  intrinsics; the model vertex ``q`` and normal ``n`` at that pixel are its partner. Pairs farther
  apart than ``dist_threshold_m`` or whose normals differ by more than ``normal_threshold_deg``
  are rejected.
- ICP residual ``r = n . (p - q)`` (metres); Jacobian for the left update ``T_rc <- exp(xi) T_rc``
  with ``xi = (v, w)``: ``dp = v + w x p`` so ``J = [n, p x n]``.
- Photometric residual ``r = I_model(pi(p)) - I_live(u)`` (intensity in [0, 1]), sampling the
  model intensity and its Sobel gradient bilinearly; ``g = grad(I) . dpi/dp`` and ``J = [g, p x g]``.
  Only ICP inliers take part (they are the pixels that see the same surface, i.e. not occluded).
- Both terms are normalised by a robust (MAD) estimate of their residual's standard deviation and
  Huber-weighted, then combined as ``H = icp_weight * H_icp + H_rgb`` (ElasticFusion weighs ICP
  10:1 over RGB). The 6x6 system is accumulated in float32 by one matrix product and solved in
  float64.

Failure detection: too little live depth, too few inliers, an ill-conditioned system (a
direction the data do not constrain, e.g. sliding along a single plane with ICP alone), or an
implausible jump from the initial guess. A failed frame returns ``ok=False``, a ``reason`` and
``T_wc = T_init`` (the raw estimate is in ``stats["T_wc_estimate"]``), so the caller can skip fusion.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
import torch
import torch.nn.functional as F

from surfels.camera import Intrinsics
from surfels.pyramid import (
    downsample_depth,
    downsample_intensity,
    erode_valid,
    fill_holes,
    intensity_from_rgb,
    level_intrinsics,
    normal_planes,
    sobel_gradients,
    to_tensor,
    vertex_planes,
)
from surfels.records import MapRender
from surfels.trajectory import rotation_angle_deg, scaled_motion


@dataclass
class TrackingConfig:
    """Every tunable parameter of the frame-to-model tracker."""

    # Number of pyramid levels (level 0 = full resolution, each next level halves width and height).
    # ElasticFusion uses 3 (640, 320, 160 pixels wide). Here 2: with tracking capped at 320 pixels
    # (max_track_width) a third level is 80x60, where a Gauss-Newton step costs about as much fixed
    # overhead as a 160x120 one and adds nothing measurable: on TUM fr1/xyz (250 frames, also
    # with every 3rd / 5th frame only, i.e. 3x / 5x faster motion) and on the synthetic loop the
    # ATE is the same to 0.05 mm, and tracking is about 15 % faster.
    pyramid_levels: int = 2
    # Gauss-Newton iterations per level, indexed by level (level 0 = finest first; ElasticFusion: 10, 5, 4).
    iterations: tuple[int, ...] = (10, 5)
    # Finest level that is used: 0 = full resolution; 1 stops at half resolution (about 4x faster; the
    # CPU preset is pyramid_levels=3, iterations=(10, 10, 5), finest_level=1, which
    # max_track_width below applies by itself to frames wider than 320 pixels). Entries of
    # `iterations` for levels finer than this are ignored.
    finest_level: int = 0
    # Use the photometric (RGB) term in addition to point-to-plane ICP.
    use_rgb: bool = True
    # Weigh each ICP residual by the inverse variance of its live depth under the Kinect axial
    # noise model sigma(z) = icp_noise_a + icp_noise_b * (z - icp_noise_z0)^2 (Nguyen, Izadi and
    # Lovell 2012; Khoshelham and Elberink 2012 find the same quadratic growth): a point at 3 m is
    # about 10x noisier than one at 1 m, so near surfaces constrain the pose more. The robust
    # (MAD) scale and the Huber test then act on the whitened residuals. Off = every inlier weighs
    # the same (ElasticFusion). Measured (SurfelSLAM, 1 torch thread): TUM fr1/xyz 250 frames
    # 13.99 vs 14.17 mm ATE (with the TUM default intrinsics 525 px: 14.28 vs 14.95 mm); noisy
    # synthetic loop 0.30 vs 0.31 mm; no measurable time.
    icp_depth_noise_weighting: bool = True
    # Constant part of the axial noise model above (metres; Nguyen et al. 2012: 0.0012).
    icp_noise_a: float = 0.0012
    # Quadratic coefficient of the axial noise model (1/m; Nguyen et al. 2012: 0.0019).
    icp_noise_b: float = 0.0019
    # Depth of the smallest axial noise (metres; Nguyen et al. 2012: 0.4).
    icp_noise_z0: float = 0.4
    # Weight of the (noise-normalised) ICP term relative to the RGB term (ElasticFusion: 10).
    icp_weight: float = 10.0
    # Maximum distance (metres) between an associated live and model point.
    dist_threshold_m: float = 0.1
    # Maximum angle (degrees) between associated live and model normals.
    normal_threshold_deg: float = 30.0
    # Huber threshold in units of the residual's robust standard deviation (1.345 = 95 % efficiency).
    huber_k: float = 1.345
    # Lower bound (metres) on the ICP residual scale used for normalisation (sensor noise floor).
    icp_sigma_floor_m: float = 0.0005
    # Also bound the ICP residual scale from below by what the depth noise model predicts for one
    # live point (icp_noise_* at 1 m, the unit of the whitened residuals, divided by 2^l at a
    # pyramid level averaged from 4^l raw pixels), with icp_depth_noise_weighting on. The
    # measured (MAD) scale normalises the term, but a live point is never more certain than its
    # sensor: a residual spread below the sensor's noise means the live depth agrees with the
    # model by construction (the same quantisation terraces and noise the model was fused from,
    # seen again from nearly the same pose), and weighting ICP by that agreement locks the pose
    # to the previous one. Measured (bench/bench_noisy_tracking.py, where the MAD fell to the old
    # 0.5 mm floor against the model's 1.9 mm), position error with / without: noisy 'single'
    # 320x240 max 10.8 / 13.9 mm (mean 4.8 / 6.1), 'multi' 320x240 30 frames mean 3.0 / 7.6 mm,
    # 'single' 640x480 mean 1.3 / 1.2 mm; TUM fr1/xyz 250 frames 12.34 / 12.34 mm ATE. Off by
    # default: it costs a little elsewhere (bench_fast_rotation 'multi' 6.72 vs 6.37 mm, 'single'
    # 13.64 vs 13.82 mm but 5 failed frames vs 0; exact noise-free frames track less tightly, the
    # moving-box scene of tests/test_dynamic.py 4.3 vs < 3 mm), so turn it on for noisy input
    # tracked at its own low resolution.
    icp_sigma_noise_floor: bool = False
    # Lower bound (intensity, [0, 1]) on the RGB residual scale used for normalisation.
    rgb_sigma_floor: float = 0.004
    # Photometric residuals larger than this (intensity, [0, 1]) are treated as outliers.
    rgb_max_residual: float = 0.3
    # Live depths outside [depth_min_m, depth_max_m] (metres) are ignored.
    depth_min_m: float = 0.1
    depth_max_m: float = 4.0
    # Compute the live normals from a bilateral-filtered copy of the depth (cv2.bilateralFilter,
    # window 5 px, range sigma 3 cm, space sigma 4.5 px as surfels.config.FusionConfig), the
    # vertices from the raw depth, as ElasticFusion does for its measurements: point-to-plane
    # residuals and the normal-angle test read the normals, whose noise grows as depth noise /
    # pixel spacing. Off = normals from the raw depth. CPU only (the filter is OpenCV's).
    live_normals_bilateral: bool = False
    # Before ICP + RGB, estimate the rotation alone photometrically on the coarsest level
    # (surfels.rotation_prealign, as ElasticFusion's implementation does): fast rotation moves the
    # image farther than projective ICP association reaches from the constant-velocity guess,
    # while a pure rotation is found from intensity on every pixel, whatever its depth. Applied
    # only when it lowers the photometric error, so slow motion keeps its initial guess.
    # Measured (bench/bench_fast_rotation.py, +-30 deg yaw sweep peaking at 96 deg/s, 120 frames
    # 320x240, 'multi' seed 0): 6.4 vs 13.7 mm ATE with the depth-noise ICP weights, 13.8 vs
    # 866 mm without them (there the turn is taken for a sideways move and never recovered);
    # 'single' seed 1: 13.8 vs 35.7 mm; TUM fr1/xyz 13.98 (with the noise weighting) vs 13.99 mm; noisy synthetic loop 0.30 vs
    # 0.30 mm; tracking time unchanged within the noise of the shared machine. Needs use_rgb.
    rotation_prealign: bool = True
    # Gauss-Newton iterations of the pre-alignment (3 parameters; it stops earlier once a step
    # turns the camera by less than 1e-4 rad).
    prealign_iterations: int = 10
    # Pyramid levels below the coarsest tracked one that the pre-alignment starts on (each halves
    # the image and blurs it: a photometric solve converges from about a quarter of the shortest
    # wavelength left, so coarser levels reach farther). 2: from 160x120 down to 40x30 for
    # 640x480 frames.
    prealign_extra_levels: int = 2
    # Where a frame's colour and depth images were taken at different instants (their own
    # timestamps, RGBDFrame.extras "color_timestamp" / "depth_timestamp"; TUM fr1/fr2's Kinect
    # streams are not synchronised and the benchmark pairs images up to 20 ms apart), compare the
    # colour image from where the camera was when it took it: the photometric term moves each
    # live point by the constant-velocity motion over the colour-minus-depth time gap
    # (surfels.tracking.color_time_motion) before projecting it, while ICP and the estimated pose
    # stay at the depth instant (the frame's timestamp by default, dataset.timestamp). Otherwise
    # the photometric term pulls the depth-instant pose towards the colour instant. No effect
    # where the stamps agree (synthetic scenes, registered RealSense frames). Off by default: on
    # the TUM sample it changes the ATE by 0.01 mm and costs about 7 ms of tracking per frame
    # (bench/bench_slam_stages.py --variant, same run: 100.6 vs 93.3 ms); try it on fast motion.
    color_time_compensation: bool = False
    # Fill the holes of the rendered model's intensity image before the photometric term reads
    # it, by this many passes of a 3x3 mean over the valid neighbours (normalised convolution;
    # geometry, i.e. ICP, is untouched). The prediction is a point render, one pixel per surfel
    # (render.splat_max 0): at the finest tracked level a third to a half of its pixels hold no
    # surfel (TUM sample 320x240: 36-56 % valid), and the Sobel gradient needs a valid 3x3
    # neighbourhood, which leaves 0.3-8 % of the pixels to the photometric term there (coarser
    # levels fill their holes when they are downsampled). One pass leaves 90 % of the pixels to
    # it. Off (0) by default: on the TUM sample's frames 0-149 the ATE moves 13.20 -> 13.18 mm
    # with 1 or 2 passes (bench/bench_slam_stages.py --frames 150 --variant, same run), no gain
    # worth a default; the photometric term's weight at the finest level does not limit the ATE there.
    model_photo_fill: int = 0
    # Initial pose for the next frame: "constant_velocity" (repeat the last motion) or "identity" (last pose).
    init: Literal["constant_velocity", "identity"] = "constant_velocity"
    # A frame with fewer valid depth pixels than this (at full resolution) fails with "no depth".
    min_depth_pixels: int = 1000
    # Failure thresholds on the final (finest-level) ICP inliers: absolute count and fraction of valid live pixels.
    min_inliers: int = 500
    min_inlier_ratio: float = 0.1
    # Failure thresholds on the motion away from the initial guess (metres, degrees).
    max_translation_jump_m: float = 0.3
    max_rotation_jump_deg: float = 30.0
    # Failure threshold on the condition number of the (Jacobi-scaled) 6x6 normal equations.
    max_condition_number: float = 1.0e5
    # Stop iterating a level when the update is smaller than this (norm of the se(3) vector, m / rad).
    # Superseded by the two per-part tests below (which stop earlier with their defaults); kept
    # because old configs set it.
    convergence_eps: float = 1.0e-6
    # Stop iterating a level when the Gauss-Newton update moves the camera by less than this
    # (metres) AND rotates it by less than convergence_rotation_rad: further steps change the pose
    # by far less than the sensor resolves, so easy frames use fewer iterations. 0 = never.
    # 2e-4 m / 2e-4 rad (a point 2 m away moves 0.4 mm) against 1e-4: one iteration fewer per
    # frame on average, the same ATE (TUM fr1/xyz 250 frames 16.07 vs 16.09 mm; every 5th frame
    # 16.3 vs 16.3 mm; noisy synthetic loop 0.31 vs 0.32 mm).
    convergence_translation_m: float = 2.0e-4
    # Rotation part of the test above (radians).
    convergence_rotation_rad: float = 2.0e-4
    # Torch intra-op threads to use (process-wide setting, applied at construction); 0 = leave as is.
    num_threads: int = 0
    # Resolution cap of the finest tracked level (pixels of image width); 0 = off. When the
    # finest level is wider than this, the whole schedule moves down by as many levels as needed
    # (one more pyramid level, finest_level + 1 and the first entry of `iterations` repeated per
    # step), so 640x480 frames are tracked at 320x240 with pyramid_levels=3,
    # iterations=(10, 10, 5), finest_level=1: about 3x faster on a CPU than at 640x480, and the
    # same ATE on TUM fr1/xyz (16.6 vs 16.7 mm over 250 frames, measured with EF's 3-level
    # schedule). Frames of at most this width are unaffected.
    max_track_width: int = 320

    def __post_init__(self) -> None:
        if self.pyramid_levels < 1:
            raise ValueError(f"TrackingConfig.pyramid_levels must be >= 1, got {self.pyramid_levels}")
        if len(self.iterations) < self.pyramid_levels:
            raise ValueError(
                f"TrackingConfig.iterations needs one entry per level ({self.pyramid_levels}), got {self.iterations}"
            )
        if not 0 <= self.finest_level < self.pyramid_levels:
            raise ValueError(f"TrackingConfig.finest_level must be in [0, {self.pyramid_levels - 1}], got {self.finest_level}")
        if self.init not in ("constant_velocity", "identity"):
            raise ValueError(f"TrackingConfig.init must be 'constant_velocity' or 'identity', got {self.init!r}")
        if self.icp_weight < 0:
            raise ValueError(f"TrackingConfig.icp_weight must be >= 0, got {self.icp_weight}")
        if self.max_track_width < 0:
            raise ValueError(f"TrackingConfig.max_track_width must be >= 0 (0 = off), got {self.max_track_width}")

    def for_width(self, width: int) -> "TrackingConfig":
        """This schedule for frames ``width`` pixels wide: moved down by whole pyramid levels until
        the finest level is at most ``max_track_width`` wide (see that field); self when no move
        is needed."""
        shift = 0
        if self.max_track_width > 0:
            while width / 2 ** (self.finest_level + shift) > self.max_track_width:
                shift += 1
        if shift == 0:
            return self
        return replace(
            self,
            pyramid_levels=self.pyramid_levels + shift,
            iterations=(self.iterations[0],) * shift + tuple(self.iterations),
            finest_level=self.finest_level + shift,
            max_track_width=0,
        )


@dataclass
class TrackingResult:
    """Outcome of tracking one live frame.

    T_wc: 4x4 float64 camera-to-world pose of the live frame (``T_init`` when ``ok`` is False).
    ok: whether the pose is trustworthy (fuse the frame only when True).
    reason: "" when ok, else one of "no depth", "no model", "too few inliers", "singular system",
        "implausible jump".
    stats: inliers, inlier_ratio (inliers / live depth pixels), associated (live points that
        projected onto a rendered surfel), icp_rmse_m, rgb_rmse, rgb_pixels, iterations,
        condition_number, min_eigenvalue (of the Jacobi-scaled system), translation_jump_m,
        rotation_jump_deg, ms, T_wc_estimate.
    """

    T_wc: np.ndarray
    ok: bool
    reason: str = ""
    stats: dict = field(default_factory=dict)


# --------------------------------------------------------------------------------------------
# SE(3) helpers (float64 numpy)


def _hat(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """4x4 rigid transform exp(xi) for xi = (v, w): translation part v (m), rotation vector w (rad)."""
    v, w = np.asarray(xi[:3], dtype=np.float64), np.asarray(xi[3:], dtype=np.float64)
    theta = float(np.linalg.norm(w))
    K = _hat(w)
    if theta < 1e-10:
        R = np.eye(3) + K
        V = np.eye(3) + 0.5 * K
    else:
        a = math.sin(theta) / theta
        b = (1.0 - math.cos(theta)) / theta**2
        c = (theta - math.sin(theta)) / theta**3
        R = np.eye(3) + a * K + b * (K @ K)
        V = np.eye(3) + b * K + c * (K @ K)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = V @ v
    return T


def predict_initial_pose(prev_poses: list[np.ndarray] | np.ndarray, mode: str = "constant_velocity") -> np.ndarray:
    """Initial guess of the next T_wc from the previous poses (oldest first).

    "identity": the last pose (no motion). "constant_velocity": the last pose moved once more by
    the last inter-frame motion (expressed in the camera frame), ``T_k-1 @ (inv(T_k-2) @ T_k-1)``.
    With fewer than two poses both give the last pose (the identity matrix when there is none).
    """
    if mode not in ("constant_velocity", "identity"):
        raise ValueError(f"predict_initial_pose: mode must be 'constant_velocity' or 'identity', got {mode!r}")
    if len(prev_poses) == 0:
        return np.eye(4)
    last = np.asarray(prev_poses[-1], dtype=np.float64)
    if mode == "identity" or len(prev_poses) < 2:
        return last.copy()
    before = np.asarray(prev_poses[-2], dtype=np.float64)
    return last @ (np.linalg.inv(before) @ last)


def color_time_motion(prev_poses: list[np.ndarray] | np.ndarray, prev_stamps: list[float] | np.ndarray, t_depth: float,
                      t_color: float, max_gap_s: float = 0.2) -> np.ndarray | None:
    """Where the camera was when the colour image was taken, in the camera frame at the depth
    image's instant (4x4 ``T_dc``), under the constant-velocity model of
    :func:`predict_initial_pose`: the motion between the last two poses (``prev_poses``, oldest
    first, at ``prev_stamps`` seconds) scaled to ``t_color - t_depth`` seconds (rotation vector and
    translation scaled alike; exact to first order, and the gaps are a fraction of a frame).

    None when it cannot be known or does not matter: fewer than two poses, equal stamps, or the
    last two poses more than ``max_gap_s`` apart (no velocity worth extrapolating).
    """
    dt = float(t_color) - float(t_depth)
    if len(prev_poses) < 2 or dt == 0.0:
        return None
    span = float(prev_stamps[-1]) - float(prev_stamps[-2])
    if not 0.0 < span <= max_gap_s:
        return None
    M = _rigid_inverse(np.asarray(prev_poses[-2], dtype=np.float64)) @ np.asarray(prev_poses[-1], dtype=np.float64)
    return scaled_motion(M, dt / span)


def _project(T_rc: np.ndarray, Kp: np.ndarray, vertex: torch.Tensor):
    """One product for the live points ``vertex`` (3 x N, live camera frame) seen by the render
    camera at ``T_rc``: returns (A, P, 1/z, uv). A (5 x 4) is [R | t] over ``Kp`` [R | t] (Kp: the
    2 x 3 rows fx 0 cx / 0 fy cy); P (5 x N) the points in the render camera frame (rows 0-2) and
    the numerators fx x + cx z, fy y + cy z (rows 3-4); uv (2 x N) their pixel coordinates."""
    Rt = np.concatenate([T_rc[:3, :3], T_rc[:3, 3:4]], axis=1)
    A = torch.as_tensor(np.concatenate([Rt, Kp @ Rt]), dtype=torch.float32, device=vertex.device)
    P = torch.addmm(A[:, 3:], A[:, :3], vertex)
    inv_z = P[2].clamp(min=1e-6).reciprocal_()
    return A, P, inv_z, P[3:5] * inv_z


def _rigid_inverse(T: np.ndarray) -> np.ndarray:
    Ti = np.eye(4)
    Ti[:3, :3] = T[:3, :3].T
    Ti[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return Ti


# --------------------------------------------------------------------------------------------
# Per-level data


@dataclass
class _LiveLevel:
    """Live frame at one pyramid level: only the pixels with valid depth and normal (camera frame).

    Stored as rows (3 x N): per-component contiguous vectors keep every per-point operation a
    fast 1-D kernel (torch reductions over a trailing dimension of size 3 are slow on CPU).
    """

    vertex: torch.Tensor  # 3 x N metres
    normal: torch.Tensor  # 3 x N unit
    intensity: torch.Tensor | None  # N float [0, 1] (None without the RGB term)
    n_depth: int  # valid depth pixels at this level
    image: torch.Tensor | None = None  # HxW intensity of every pixel at this level (None without RGB)
    # N: sigma(1 m) / sigma(z) per point, the ICP residual's whitening factor relative to a point
    # 1 m away under the depth noise model (None without TrackingConfig.icp_depth_noise_weighting).
    icp_whiten: torch.Tensor | None = None
    # Lower bound (metres, whitened units) of the ICP residual scale at this level.
    icp_sigma_floor: float = 0.0


@dataclass
class _ModelLevel:
    """Rendered model at one pyramid level, in the render camera frame.

    ``table`` holds per pixel the vertex (rows 0-2) and normal (rows 3-5) of a grid padded by one
    pixel on every side: 6 x ((H + 2) * (W + 2)). Border pixels and pixels without a surfel hold a
    vertex far away (so the distance test rejects them without a separate validity lookup) and a
    zero normal (so their Jacobian rows vanish); projections outside the image are clamped onto
    the border. ``photo`` is 1 x 4 x H x W: intensity, fx * dI/du, fy * dI/dv (the image gradient
    already scaled by the focal lengths, as the Jacobian needs it) and gradient validity.
    """

    intrinsics: Intrinsics
    table: torch.Tensor
    photo: torch.Tensor | None


_FAR = 1.0e6  # metres: "no surfel here"
# The robust residual scale is the median of at most this many residuals (a fixed stride through
# the level's points): the median of 5k samples is within about 2 % of the full one (its standard
# error is 1.25 sigma / sqrt(n)), which moves the Huber weights by as little.
_SIGMA_SAMPLES = 5000


def _robust_sigma(r: torch.Tensor, mask: torch.Tensor, floor: float) -> float:
    """1.4826 * median(|r|) over masked residuals (on a strided subset of ~5k (_SIGMA_SAMPLES)), at least ``floor``."""
    step = max(1, r.numel() // _SIGMA_SAMPLES)
    vals = r[::step][mask[::step]].abs()
    if vals.numel() == 0:
        return floor
    return max(floor, 1.4826 * float(vals.median()))


def _huber_weights_(abs_r: torch.Tensor, sigma: float, k: float, scale: float, mask: torch.Tensor) -> torch.Tensor:
    """In place on ``abs_r`` (|residuals|): scale * Huber IRLS weight (1 inside k*sigma, k*sigma/|r|
    outside), 0 where ``mask`` is False."""
    return abs_r.reciprocal_().mul_(k * sigma * scale).clamp_(max=scale).mul_(mask)


def _fill_cross_(out: torch.Tensor, p: torch.Tensor, a: torch.Tensor) -> None:
    """out (3 x N, written in place) = p x a for 3 x N p and a (six fused kernels, no temporaries)."""
    torch.mul(p[1], a[2], out=out[0]).addcmul_(p[2], a[1], value=-1.0)
    torch.mul(p[2], a[0], out=out[1]).addcmul_(p[0], a[2], value=-1.0)
    torch.mul(p[0], a[1], out=out[2]).addcmul_(p[1], a[0], value=-1.0)


def _weighted_gram(M: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """(M * w) M^T for the 7 x N matrix M = [J | r]^T: J^T W J, J^T W r and r^T W r in one product."""
    return torch.mm(M * w, M.T)


class FrameToModelTracker:
    """Aligns live RGB-D frames to a rendered surfel map (see module docstring for the method).

    ``intrinsics`` are those of the live frames. The model's own intrinsics (``model.intrinsics``)
    are used to project into the render, so the render may have another resolution.
    """

    def __init__(self, intrinsics: Intrinsics, config: TrackingConfig | None = None):
        self.intrinsics = intrinsics
        # The effective schedule for this camera's width (see TrackingConfig.max_track_width).
        self.config = (config or TrackingConfig()).for_width(intrinsics.width)
        if self.config.num_threads > 0:
            torch.set_num_threads(self.config.num_threads)
        self._live_intrinsics = level_intrinsics(intrinsics, self.config.pyramid_levels)
        self._rays: dict = {}  # (level, device) -> pixel rays of the pre-alignment (a cache)

    # ---------------------------------------------------------------- pyramids

    def _live_pyramid(self, depth: torch.Tensor, intensity: torch.Tensor | None, start: int = 0) -> list[_LiveLevel]:
        """Live levels from depth / intensity given at pyramid level ``start`` (<= finest_level)."""
        cfg = self.config
        levels = []
        d, img = depth, intensity
        for lvl in range(cfg.pyramid_levels):
            if lvl > start:
                d = downsample_depth(d)
                if img is not None:
                    img, _ = downsample_intensity(img)
            if lvl < cfg.finest_level:
                levels.append(None)
                continue
            dvalid = d > 0
            vert = vertex_planes(d, self._live_intrinsics[lvl])
            if cfg.live_normals_bilateral and d.device.type == "cpu":
                from surfels.preprocess import bilateral_filter_depth

                d_s = torch.from_numpy(bilateral_filter_depth(d.numpy(), 5, 0.03, 4.5))
                nrm, keep = normal_planes(vertex_planes(d_s, self._live_intrinsics[lvl]), dvalid)
            else:
                nrm, keep = normal_planes(vert, dvalid)  # keep implies valid depth here and at the 4 neighbours
            idx = keep.reshape(-1).nonzero().squeeze(1)
            vsel = vert.reshape(3, -1).index_select(1, idx)
            levels.append(
                _LiveLevel(
                    vertex=vsel,
                    normal=nrm.reshape(3, -1).index_select(1, idx),
                    intensity=None if img is None else img.reshape(-1).index_select(0, idx),
                    n_depth=int(dvalid.sum()),
                    image=img,
                    icp_whiten=self._icp_whiten(vsel[2]) if cfg.icp_depth_noise_weighting else None,
                    icp_sigma_floor=self._icp_sigma_floor(lvl),
                )
            )
        return levels

    def _prealign(self, live: _LiveLevel, mdl: _ModelLevel, T_rc: np.ndarray, lvl: int):
        """Rotation pre-alignment (surfels.rotation_prealign) of the live image at level ``lvl``."""
        from surfels.rotation_prealign import prealign_coarse_to_fine

        cfg = self.config
        return prealign_coarse_to_fine(live.image, self._live_intrinsics[lvl], mdl.photo, mdl.intrinsics, T_rc[:3, :3],
                                       extra_levels=cfg.prealign_extra_levels, iterations=cfg.prealign_iterations,
                                       rays_cache=self._rays, huber_k=cfg.huber_k, sigma_floor=cfg.rgb_sigma_floor,
                                       max_residual=cfg.rgb_max_residual)

    def _icp_sigma_floor(self, lvl: int) -> float:
        """Lower bound (metres) of the ICP residual scale at pyramid level ``lvl``: icp_sigma_floor_m,
        and with icp_sigma_noise_floor (and the depth-noise weighting) the noise model's sigma at
        1 m over 2^lvl (a level-l point is the mean of 4^l raw depths)."""
        cfg = self.config
        floor = cfg.icp_sigma_floor_m
        if cfg.icp_sigma_noise_floor and cfg.icp_depth_noise_weighting:
            ref = cfg.icp_noise_a + cfg.icp_noise_b * (1.0 - cfg.icp_noise_z0) ** 2
            floor = max(floor, ref / 2.0**lvl)
        return floor

    def _icp_whiten(self, z: torch.Tensor) -> torch.Tensor:
        """sigma(1 m) / sigma(z) for camera-frame depths z (metres) under the axial noise model
        of TrackingConfig.icp_depth_noise_weighting: relative to a point 1 m away, so the ICP
        residual scale (and its floor, icp_sigma_floor_m) keeps its meaning in metres at 1 m."""
        cfg = self.config
        ref = cfg.icp_noise_a + cfg.icp_noise_b * (1.0 - cfg.icp_noise_z0) ** 2
        sig = (z - cfg.icp_noise_z0).square_().mul_(cfg.icp_noise_b).add_(cfg.icp_noise_a)
        return sig.reciprocal_().mul_(ref)

    def model_level(self, model: MapRender) -> int:
        """The pyramid level whose resolution ``model`` was rendered at (0 = the live frames').

        A model rendered at ``intrinsics.scaled(0.5 ** l)`` for some l <= ``finest_level`` (see
        :meth:`render_intrinsics`) serves levels l and coarser directly, with no full-resolution
        render. A render of any other size is level 0 of its own pyramid (its intrinsics are used
        to project into it).
        """
        mw, mh = model.intrinsics.width, model.intrinsics.height
        for lvl, K in enumerate(self._live_intrinsics[: self.config.finest_level + 1]):
            if (K.width, K.height) == (mw, mh):
                return lvl
        return 0

    def render_intrinsics(self) -> Intrinsics:
        """Intrinsics of the coarsest model render that loses nothing: the finest tracked level's."""
        return self._live_intrinsics[self.config.finest_level]

    def _model_pyramid(self, model: MapRender, device: torch.device) -> list[_ModelLevel]:
        cfg = self.config
        base = self.model_level(model)
        T_rw = _rigid_inverse(np.asarray(model.T_wc, dtype=np.float64))
        R = torch.as_tensor(T_rw[:3, :3], dtype=torch.float32, device=device)
        h, w = model.index.shape
        # In the render camera frame, as 3 x H x W planes: the vertices from the render's depth
        # (its camera-frame z along each pixel ray), the normals by one matrix product.
        vert = vertex_planes(model.depth.to(device=device, dtype=torch.float32), model.intrinsics).reshape(3, -1)
        nrm = R @ model.normal.to(device=device, dtype=torch.float32).reshape(-1, 3).T
        # Pixels with no surfel or a degenerate normal never associate.
        img_valid = model.index.to(device) >= 0
        valid = img_valid.reshape(-1) & ((nrm * nrm).sum(0) > 0.25)
        vert, nrm, valid = vert.reshape(3, h, w), nrm.reshape(3, h, w), valid.reshape(h, w)
        img = intensity_from_rgb(model.color.to(device)) if cfg.use_rgb else None
        Ks = [None] * base + level_intrinsics(model.intrinsics, cfg.pyramid_levels - base)
        levels = [None] * base
        for lvl in range(base, cfg.pyramid_levels):
            if lvl > base:
                # Geometry: plain 2x subsampling keeps real surface samples (no averaging across
                # occlusion edges) and costs nothing; the coarse lookup is off by half a fine pixel,
                # which only changes which nearby sample a point associates with.
                s = slice(0, (vert.shape[1] // 2) * 2, 2), slice(0, (vert.shape[2] // 2) * 2, 2)
                vert, nrm, valid = vert[:, s[0], s[1]], nrm[:, s[0], s[1]], valid[s]
                if img is not None:
                    img, img_valid = downsample_intensity(img, img_valid)
            if lvl == base and img is not None and cfg.model_photo_fill > 0:
                img, img_valid = fill_holes(img, img_valid, cfg.model_photo_fill)
            if lvl < cfg.finest_level:
                levels.append(None)
                continue
            K = Ks[lvl]
            lh, lw = valid.shape
            table = torch.empty((6, lh + 2, lw + 2), dtype=torch.float32, device=device)
            table[:3] = _FAR
            table[3:] = 0.0
            table[:3, 1:-1, 1:-1] = torch.where(valid, vert, _FAR)
            torch.mul(nrm, valid, out=table[3:, 1:-1, 1:-1])
            photo = None
            if img is not None:
                gu, gv = sobel_gradients(img)
                gvalid = erode_valid(img_valid, 1)
                photo = torch.stack([img, gu * K.fx, gv * K.fy, gvalid.to(torch.float32)])[None]
            levels.append(_ModelLevel(intrinsics=K, table=table.reshape(6, -1), photo=photo))
        return levels

    # ---------------------------------------------------------------- one Gauss-Newton step

    def _linearise(self, live: _LiveLevel, mdl: _ModelLevel, T_rc: np.ndarray, T_dc: np.ndarray | None = None):
        """Normal equations of the current estimate at one level. Returns (H, g, stats); H is None
        when fewer than 6 pairs associate. stats hold 0-dim tensors where a float is costly
        (see :meth:`_final_stats`). T_dc: the colour camera at its capture instant in the
        live (depth) camera's frame (see :meth:`track`'s ``color_motion``), or None (same instant)."""
        cfg = self.config
        dev = live.vertex.device
        K = mdl.intrinsics
        W, Hh = K.width, K.height
        n_pts = live.vertex.shape[1]

        # One product gives the live points in the render camera frame (rows 0-2) and the
        # numerators of their projection, fx x + cx z and fy y + cy z (rows 3-4).
        Kp = np.array([[K.fx, 0.0, K.cx], [0.0, K.fy, K.cy]])
        A, P, inv_z, uv = _project(T_rc, Kp, live.vertex)  # uv: 2 x N pixel coordinates in the render
        p, pz = P[:3], P[2]
        # Nearest pixel, clamped onto the table's one-pixel border (which never associates);
        # points behind the camera go to border pixel 0.
        uvi = uv.round().clamp_(min=-1.0)
        uvi[0].clamp_(max=W)
        uvi[1].clamp_(max=Hh)
        lin = torch.add(uvi[0], uvi[1], alpha=W + 2).add_(W + 3).mul_(pz > 1e-6).to(torch.int64)

        Q = mdl.table.index_select(1, lin)  # 6 x N model vertex and normal at the projected pixel
        n = Q[3:6]
        diff = p - Q[:3]
        M = torch.empty((7, n_pts), dtype=torch.float32, device=dev)  # [J | r]^T of the ICP term
        r_icp = torch.sum(diff * n, 0, out=M[6])
        Rl = A[:3, :3]
        cos_thr = math.cos(math.radians(cfg.normal_threshold_deg))
        inlier = ((diff * diff).sum(0) < cfg.dist_threshold_m**2) & (((Rl @ live.normal) * n).sum(0) > cos_thr)
        n_in = int(inlier.sum())
        # Points that landed on a rendered surfel at all (inliers or not): the denominator of the
        # inlier fraction the failure test (surfels.tracking_quality) reads.
        stats = {"inliers": n_in, "associated": (Q[0] < 0.5 * _FAR).sum()}
        if n_in < 6:
            return None, None, stats

        stats["icp_sq_sum"] = torch.dot(r_icp * inlier, r_icp)
        if live.icp_whiten is None:
            sig_icp = _robust_sigma(r_icp, inlier, live.icp_sigma_floor)
            # Rejected pairs keep their (finite) Jacobian rows: a weight of 0 removes them.
            w_icp = _huber_weights_(r_icp.abs(), sig_icp, cfg.huber_k, cfg.icp_weight / sig_icp**2, inlier)
        else:
            # Whitened residuals r * whiten: scale and Huber test on those, and the weight of the
            # unwhitened row carries whiten^2 (the relative inverse variance).
            r_white = r_icp * live.icp_whiten
            sig_icp = _robust_sigma(r_white, inlier, live.icp_sigma_floor)
            w_icp = _huber_weights_(r_white.abs_(), sig_icp, cfg.huber_k, cfg.icp_weight / sig_icp**2, inlier)
            w_icp.mul_(live.icp_whiten).mul_(live.icp_whiten)
        M[:3] = n
        _fill_cross_(M[3:6], p, n)
        A77 = _weighted_gram(M, w_icp)

        if mdl.photo is not None:
            if T_dc is not None:
                # The colour image was taken at another instant than the depth: a live pixel's
                # intensity belongs to its point seen from the camera at that instant, i.e. moved
                # by T_dc first (the pixel's depth stands in for the depth at the colour instant).
                _, P, inv_z, uv = _project(T_rc @ T_dc, Kp, live.vertex)
                p = P[:3]
            # Bilinear samples of model intensity and (focal-scaled) gradient at the projected
            # live points; only ICP inliers take part (a weight of 0 for the rest).
            grid = torch.empty((1, 1, n_pts, 2), dtype=torch.float32, device=dev)
            torch.mul(uv.T, torch.tensor([2.0 / max(W - 1, 1), 2.0 / max(Hh - 1, 1)], device=dev), out=grid[0, 0])
            grid.sub_(1.0)
            s = F.grid_sample(mdl.photo, grid, mode="bilinear", padding_mode="zeros", align_corners=True)[0, :, 0]
            Mr = torch.empty((7, n_pts), dtype=torch.float32, device=dev)
            r_rgb = torch.sub(s[0], live.intensity, out=Mr[6])
            abs_rgb = r_rgb.abs()
            ok_rgb = inlier & (s[3] > 0.999) & (abs_rgb < cfg.rgb_max_residual)
            n_rgb = int(ok_rgb.sum())
            stats["rgb_pixels"] = n_rgb
            if n_rgb >= 6:
                sig_rgb = _robust_sigma(r_rgb, ok_rgb, cfg.rgb_sigma_floor)
                stats["rgb_sq_sum"] = torch.dot(r_rgb * ok_rgb, r_rgb)
                w_rgb = _huber_weights_(abs_rgb, sig_rgb, cfg.huber_k, 1.0 / sig_rgb**2, ok_rgb)
                # grad(I) . dpi/dp for pi(p) = (fx x/z + cx, fy y/z + cy):
                # (fx Iu / z, fy Iv / z, -(fx Iu x + fy Iv y) / z^2).
                torch.mul(s[1:3], inv_z, out=Mr[:2])
                torch.mul(Mr[0], p[0], out=Mr[2]).addcmul_(Mr[1], p[1]).mul_(inv_z).neg_()
                _fill_cross_(Mr[3:6], p, Mr[:3])
                A77 = A77 + _weighted_gram(Mr, w_rgb)
        A77 = A77.to(torch.float64).cpu().numpy()
        return A77[:6, :6], A77[:6, 6], stats

    @staticmethod
    def _final_stats(last: dict) -> dict:
        """Floats of the last linearisation's statistics (RMSEs over its inliers)."""
        out = {"inliers": last.get("inliers", 0), "rgb_pixels": last.get("rgb_pixels", 0),
               "associated": int(last.get("associated", 0))}
        out["icp_rmse_m"] = math.sqrt(float(last["icp_sq_sum"]) / out["inliers"]) if "icp_sq_sum" in last else float("nan")
        out["rgb_rmse"] = math.sqrt(float(last["rgb_sq_sum"]) / out["rgb_pixels"]) if "rgb_sq_sum" in last else float("nan")
        return out

    # ---------------------------------------------------------------- public API

    def track(self, depth: np.ndarray, color: np.ndarray, model: MapRender, T_init: np.ndarray, level: int = 0,
              color_motion: np.ndarray | None = None) -> TrackingResult:
        """Estimate the live frame's T_wc by aligning it to ``model``, starting from ``T_init``.

        depth: HxW float32 metres (0 = none); color: HxWx3 uint8 RGB, both of the live frame and of
        the size given by the tracker's intrinsics. model: the map rendered from ``model.T_wc``.
        T_init: 4x4 initial guess of the live T_wc (see :func:`predict_initial_pose`).
        level: the live frame may instead be given already halved ``level`` times (2x2 block
            means, e.g. the frame fusion downsampled; :func:`surfels.preprocess.downsample_frame`),
            which skips the tracker's own downsampling; ``level`` must not exceed the finest
            tracked level (``config.finest_level``), since nothing finer can be recovered.
        color_motion: 4x4 pose of the camera at the colour image's capture instant in the camera
            frame at the depth image's (``T_dc``), for sensors whose colour and depth are not
            taken together (TUM fr1/fr2: 10-20 ms apart); see :func:`color_time_motion`. The
            estimated pose is the depth instant's; the photometric term compares the colour
            image from where the camera was when it took it. None = same instant.
        """
        t0 = time.perf_counter()
        cfg = self.config
        T_init = np.asarray(T_init, dtype=np.float64)
        if T_init.shape != (4, 4):
            raise ValueError(f"track: T_init must be 4x4, got {T_init.shape}")
        if not 0 <= level <= cfg.finest_level:
            raise ValueError(f"track: level must be in [0, finest_level={cfg.finest_level}], got {level}")
        K_in = self._live_intrinsics[level]
        exp_shape = (K_in.height, K_in.width)
        if tuple(depth.shape) != exp_shape:
            raise ValueError(f"track: depth must be {exp_shape[0]}x{exp_shape[1]} (the intrinsics), got {tuple(depth.shape)}")
        if tuple(color.shape) != exp_shape + (3,):
            raise ValueError(f"track: color must be {exp_shape[0]}x{exp_shape[1]}x3 RGB, got {tuple(color.shape)}")
        device = model.vertex.device

        def fail(reason: str, stats: dict, T_est: np.ndarray | None = None) -> TrackingResult:
            stats["ms"] = (time.perf_counter() - t0) * 1e3
            stats["T_wc_estimate"] = T_est if T_est is not None else T_init.copy()
            return TrackingResult(T_wc=T_init.copy(), ok=False, reason=reason, stats=stats)

        # A copy (nan_to_num) with non-finite and out-of-range depths set to 0 (NaN fails both tests).
        d = torch.nan_to_num(to_tensor(depth, device).to(torch.float32), nan=0.0, posinf=0.0, neginf=0.0)
        d.mul_((d >= cfg.depth_min_m) & (d <= cfg.depth_max_m))
        n_depth = int((d > 0).sum()) * 4**level  # counted at full resolution, as min_depth_pixels is
        if n_depth < cfg.min_depth_pixels:
            return fail("no depth", {"depth_pixels": n_depth})
        if int((model.index >= 0).sum()) < cfg.min_inliers:
            return fail("no model", {"depth_pixels": n_depth})

        intensity = intensity_from_rgb(to_tensor(color, device)) if cfg.use_rgb else None
        live = self._live_pyramid(d, intensity, level)
        mdl = self._model_pyramid(model, device)

        T_dc = None if color_motion is None else np.asarray(color_motion, dtype=np.float64)
        if T_dc is not None and np.allclose(T_dc, np.eye(4), rtol=0.0, atol=1e-9):
            T_dc = None
        T_rw = _rigid_inverse(np.asarray(model.T_wc, dtype=np.float64))
        T_rc = T_rw @ T_init
        prealign = None
        coarse = cfg.pyramid_levels - 1
        if cfg.rotation_prealign and cfg.use_rgb and mdl[coarse] is not None and mdl[coarse].photo is not None:
            prealign = self._prealign(live[coarse], mdl[coarse], T_rc, coarse)
            T_rc[:3, :3] = prealign.R_rc
        iterations = 0
        H = None
        last = {}
        for lvl in range(cfg.pyramid_levels - 1, cfg.finest_level - 1, -1):
            for _ in range(cfg.iterations[lvl]):
                H, g, last = self._linearise(live[lvl], mdl[lvl], T_rc, T_dc)
                iterations += 1
                if H is None:
                    return fail("too few inliers", {"inliers": last["inliers"], "level": lvl, "iterations": iterations})
                xi = self._solve(H, g)
                T_rc = se3_exp(xi) @ T_rc
                if np.linalg.norm(xi) < cfg.convergence_eps or (
                    np.linalg.norm(xi[:3]) < cfg.convergence_translation_m and np.linalg.norm(xi[3:]) < cfg.convergence_rotation_rad
                ):
                    break

        T_wc = np.asarray(model.T_wc, dtype=np.float64) @ T_rc
        # Re-orthonormalise (accumulated float round-off) via SVD.
        U, _, Vt = np.linalg.svd(T_wc[:3, :3])
        T_wc[:3, :3] = U @ Vt
        delta = np.linalg.inv(T_init) @ T_wc
        finest = live[cfg.finest_level]
        last = self._final_stats(last)
        stats = {
            "inliers": last["inliers"],
            "inlier_ratio": last["inliers"] / max(finest.n_depth, 1),
            "icp_rmse_m": last["icp_rmse_m"],
            "rgb_rmse": last["rgb_rmse"],
            "rgb_pixels": last["rgb_pixels"],
            "associated": last["associated"],
            "iterations": iterations,
            "condition_number": self._condition_number(H),
            "min_eigenvalue": self._min_eigenvalue(H),
            "translation_jump_m": float(np.linalg.norm(delta[:3, 3])),
            "rotation_jump_deg": rotation_angle_deg(delta[:3, :3]),
        }
        if prealign is not None:
            stats["prealign_applied"] = prealign.applied
            stats["prealign_iterations"] = prealign.iterations
        if stats["inliers"] < cfg.min_inliers or stats["inlier_ratio"] < cfg.min_inlier_ratio:
            return fail("too few inliers", stats, T_wc)
        if not stats["condition_number"] <= cfg.max_condition_number:
            return fail("singular system", stats, T_wc)
        if stats["translation_jump_m"] > cfg.max_translation_jump_m or stats["rotation_jump_deg"] > cfg.max_rotation_jump_deg:
            return fail("implausible jump", stats, T_wc)
        stats["ms"] = (time.perf_counter() - t0) * 1e3
        stats["T_wc_estimate"] = T_wc
        return TrackingResult(T_wc=T_wc, ok=True, reason="", stats=stats)

    # ---------------------------------------------------------------- linear algebra

    @staticmethod
    def _jacobi_scaled(H: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """D H D with D = diag(H)^-1/2 (unit-free: metres and radians weigh alike), and D."""
        dg = np.sqrt(np.maximum(np.diag(H), 1e-300))
        D = 1.0 / dg
        return H * D[:, None] * D[None, :], D

    def _solve(self, H: np.ndarray, g: np.ndarray) -> np.ndarray:
        """Gauss-Newton step -H^-1 g; directions the data do not constrain (eigenvalues below
        max / max_condition_number of the scaled system) are left unchanged instead of exploding."""
        Hs, D = self._jacobi_scaled(H)
        evals, evecs = np.linalg.eigh(Hs)
        keep = evals > evals[-1] / self.config.max_condition_number
        inv = np.where(keep, 1.0 / np.where(keep, evals, 1.0), 0.0)
        xs = -(evecs * inv) @ (evecs.T @ (D * g))
        return D * xs

    def _min_eigenvalue(self, H: np.ndarray | None) -> float:
        """Smallest eigenvalue of the Jacobi-scaled 6x6 system (unit diagonal, so the eigenvalues
        sum to 6): 1 when the six directions are constrained independently, 0 when one is not
        constrained at all. Unit-free, unlike the raw system's eigenvalues (m^-2 vs rad^-2)."""
        if H is None:
            return 0.0
        Hs, _ = self._jacobi_scaled(H)
        return float(max(np.linalg.eigvalsh(Hs)[0], 0.0))

    def _condition_number(self, H: np.ndarray | None) -> float:
        if H is None:
            return float("inf")
        Hs, _ = self._jacobi_scaled(H)
        evals = np.linalg.eigvalsh(Hs)
        return float(evals[-1] / evals[0]) if evals[0] > 0 else float("inf")
