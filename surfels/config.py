"""Tunable parameters of the surfel engine: map, fusion and the SLAM front object.

Every field has a default that follows ElasticFusion (Whelan et al., RSS 2015 / IJRR 2016) unless
its comment says otherwise. Units are stated per field. The application composes these dataclasses
into its YAML configuration; nothing here reads files.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from surfels.motion_mask import MotionMaskConfig
from surfels.keyframes import KeyframeConfig
from surfels.loop_closure import LoopClosureConfig
from surfels.relocalisation import RelocalisationConfig
from surfels.tracking import TrackingConfig
from surfels.tracking_quality import TrackingQualityConfig


@dataclass
class MapConfig:
    """The surfel map's storage and its active / inactive split."""

    # Rows allocated up front (surfels); the map grows geometrically beyond this.
    initial_capacity: int = 65536
    # Capacity multiplier when the map is full (> 1); 1.5 keeps amortised O(1) appends.
    growth_factor: float = 1.5
    # A surfel not updated within this many frames becomes inactive (EF: 200 frames).
    active_window: int = 200
    # Confidence at which a surfel counts as stable (EF: 10; the sum of per-observation weights <= 1).
    confidence_threshold: float = 10.0
    # An unstable surfel (confidence below the threshold) older than this many frames is removed
    # (EF removes them after its time window). Frames.
    unstable_window: int = 50
    # With known poses (slam.pose_source = ground_truth) fusion associates measurements with the
    # whole map, not only the active area: the split exists to keep drifted old surface apart
    # until a loop closure aligns it, and known poses do not drift. Without this every revisit
    # after active_window frames lays another copy of the surface (bench_soak, a 600-frame lap
    # played again and again at 160x120: 30.9k / 43.9k / 53.4k surfels after 500 / 1000 / 1500
    # frames with the active area alone, 30.5k / 36.3k / 38.8k with the whole map).
    known_poses_fuse_whole_map: bool = True


@dataclass
class FusionConfig:
    """Measurement preprocessing and ElasticFusion's surfel fusion."""

    # Depths outside [depth_min, depth_max] are ignored. Metres.
    depth_min: float = 0.1
    depth_max: float = 4.0
    # Bilateral-filter the depth before computing normals (cv2.bilateralFilter); positions always
    # come from the raw depth, as in EF.
    bilateral_filter: bool = True
    # Bilateral filter window diameter in pixels.
    bilateral_diameter: int = 5
    # Bilateral filter range sigma in metres (depth differences much larger than this do not mix).
    bilateral_sigma_depth: float = 0.03
    # Bilateral filter spatial sigma in pixels.
    bilateral_sigma_space: float = 4.5
    # Neighbours farther than this fraction of the depth are a discontinuity: no normal there.
    normal_max_rel_jump: float = 0.05
    # Initial-confidence fall-off sigma in units of the normalised radial pixel distance (EF: 0.6).
    confidence_sigma: float = 0.6
    # Surfel radius = sqrt(2) * z / f / |n_z|, capped at this multiple of sqrt(2) * z / f (EF: 2).
    radius_cap: float = 2.0
    # Association: a model surfel matches a measurement when their camera-frame depths differ by
    # less than assoc_depth_abs + assoc_depth_rel * z. Metres (EF uses a fixed 0.05 m; a
    # depth-proportional tolerance follows the Kinect's noise, which grows with z).
    assoc_depth_abs: float = 0.01
    # Depth-proportional part of the association tolerance (fraction of the measured depth).
    assoc_depth_rel: float = 0.02
    # Association: maximum angle between the measured and the model normal. Degrees (EF: ~28.6).
    assoc_normal_angle_deg: float = 30.0
    # Association search window half-size in pixels of the point-rendered index map (EF searches a
    # 4x4 window of a 4x super-sampled map, about one pixel). A point render at the map's own
    # density leaves about half of its pixels empty (centres collide), so a 3x3 window misses ~10 %
    # of the measurements that a surfel explains; 2 = 5x5 window (on TUM fr1/xyz it keeps the map
    # ~30 % smaller at the same ATE).
    assoc_window: int = 2
    # Averaging is applied only when the new radius <= (1 + delta) * the surfel's radius (EF: 0.5).
    radius_delta: float = 0.5
    # Remove unstable surfels that the live depth sees through (in front of the measured surface).
    free_space_removal: bool = True
    # A surfel is in free space when it is nearer than the measured depth by more than this
    # absolute margin (metres) plus free_space_rel times the measured depth.
    free_space_margin: float = 0.03
    free_space_rel: float = 0.02
    # Also remove *stable* surfels that the live depth saw through in this many frames without
    # re-observing them (surfels.free_space: an object that moved leaves its old place; a single
    # frame's misregistration never removes anything). 0 = only unstable surfels are removed.
    free_space_stable_frames: int = 5
    # Create new surfels only at every n-th pixel in each direction (1 = full resolution, as EF).
    new_surfel_stride: int = 1
    # Frames wider than this (pixels) are preprocessed and fused after halving their resolution
    # until they fit (validity- and edge-aware 2x2 depth averaging, 2x2 colour averaging): a
    # 640x480 frame is fused at 320x240, which makes fusion, cleaning and the map about 4x cheaper
    # (the map holds ~4x fewer, 2x larger surfels). 0 = always fuse at full resolution, as EF does.
    max_fuse_width: int = 320


@dataclass
class RenderConfig:
    """How the map is rendered for tracking (the model prediction), and for other views."""

    # Tracking prediction: splat each surfel over its projected radius (kernel up to
    # (2*splat_max+1)^2 pixels) so the prediction has no holes; 0 renders one pixel per surfel.
    # 0 by default: with fusion and tracking both at 320x240 the map holds about one surfel per
    # tracked pixel, and tracking against the surfel centres alone is as accurate as against the
    # splatted discs (TUM fr1/xyz 250 frames: 16.05 vs 15.97 mm ATE; noisy synthetic loop 0.32 vs
    # 0.59 mm; every 5th TUM frame 16.3 vs 16.3 mm) while the render costs about half as much.
    # ElasticFusion splats (1).
    splat_max: int = 0
    # Splat half-size of renders made to be looked at or read per pixel (an application's
    # reprojected masks, the viewer): these must be hole-free. Pixels.
    view_splat_max: int = 1
    # In the prediction, surfels below the map's confidence threshold are drawn only where no
    # stable surfel covers the pixel (EF predicts from stable surfels only; this keeps the first
    # frames, which have no stable surfel yet, trackable).
    stable_first: bool = True
    # Render the tracking prediction at the resolution of the tracker's finest pyramid level
    # (tracking.finest_level; 320x240 for 640x480 frames at level 1) instead of full resolution:
    # the tracker never reads finer pixels, and the render's per-pixel work drops 4x per level.
    track_at_finest_level: bool = True


@dataclass
class SLAMConfig:
    """The SurfelSLAM front object: render -> track -> fuse -> clean, per frame."""

    map: MapConfig = field(default_factory=MapConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    # Frame-to-model tracker parameters (its ``init`` field picks the motion model).
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    # Motion mask (surfels.motion_mask): pixels of moving objects are left out of tracking (which
    # is re-solved without them) and out of fusion.
    motion_mask: MotionMaskConfig = field(default_factory=MotionMaskConfig)
    # Per-frame trust decision on the tracked pose, and when the system counts as lost.
    quality: TrackingQualityConfig = field(default_factory=TrackingQualityConfig)
    # Keyframe database (fern codes + keypoints) built from tracked frames, for relocalisation.
    keyframes: KeyframeConfig = field(default_factory=KeyframeConfig)
    # Relocalisation while lost: candidates from the keyframe database, verified against the map.
    relocalisation: RelocalisationConfig = field(default_factory=RelocalisationConfig)
    # Local and global loop closure (surfels.loop_closure): the live frame registered against the
    # inactive model; an accepted closure deforms the map, the pose history and the keyframes.
    loop_closure: LoopClosureConfig = field(default_factory=LoopClosureConfig)
    # Where poses come from: "tracking" (frame-to-model ICP + RGB) or "ground_truth" (fuse with
    # frame.gt_pose, e.g. mapping with motion-capture poses; frames without gt_pose fail).
    pose_source: Literal["tracking", "ground_truth"] = "tracking"
    # The first frame's pose: "identity" or "ground_truth" (frame.gt_pose when present).
    initial_pose: Literal["identity", "ground_truth"] = "identity"
    # Torch device of the map and the per-frame tensors: "cpu" or "cuda" (when available).
    device: str = "cpu"
    # Remove unstable / free-space surfels every this many frames (1 = every frame).
    clean_every: int = 1

    def __post_init__(self) -> None:
        if self.pose_source not in ("tracking", "ground_truth"):
            raise ValueError(f"SLAMConfig.pose_source must be 'tracking' or 'ground_truth', got {self.pose_source!r}")
        if self.initial_pose not in ("identity", "ground_truth"):
            raise ValueError(f"SLAMConfig.initial_pose must be 'identity' or 'ground_truth', got {self.initial_pose!r}")
