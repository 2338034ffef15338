"""Tunable parameters of semantic labelling (paper §3.5, Algorithms 3-4, eq. 16-18) and of
segmentation by reprojection. Units are stated per field. Nothing here reads files: the
application composes these dataclasses into its YAML configuration.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal


@dataclass
class RansacConfig:
    """The paper's modified RANSAC: 3-point plane samples seeded at the box border."""

    # Plane hypotheses evaluated (all at once, vectorised). Count.
    iterations: int = 48
    # A point closer than this to a plane is its inlier. Metres.
    distance_threshold_m: float = 0.012
    # Width of the border band, as a fraction of the box's shorter side: points whose pixel lies
    # within this band of the box edge seed the 3-point samples. Unitless.
    border_band_fraction: float = 0.15
    # ... but at least this many pixels wide. Pixels.
    border_band_min_px: float = 3.0
    # The best plane is removed only if its inliers are at least this fraction of the points in
    # the box (otherwise there is no dominant plane and nothing is removed). Unitless, [0, 1].
    min_inlier_fraction: float = 0.10
    # Rank hypotheses by their inliers among the border-band points (then among all points); False
    # ranks by all points only (the plain "most inliers" rule).
    score_on_border: bool = True
    # Refit the winning plane by least squares (SVD) on its inliers, then recount inliers.
    refine: bool = True
    # Fewer points than this in the box: no plane search. Count.
    min_points: int = 12


@dataclass
class ClusterConfig:
    """Algorithm 4: Euclidean clustering with a Kd-tree, keep the largest cluster."""

    # Two points closer than this are neighbours (same cluster). Metres. The labeller raises it
    # to ``spacing_factor`` x the measured spacing of its sample grid when that is larger.
    radius_m: float = 0.02
    # Effective radius >= this multiple of the 3D spacing between adjacent grid samples, taken at
    # the quantile ``spacing_quantile`` of the horizontal and vertical neighbour distances.
    spacing_factor: float = 1.5
    spacing_quantile: float = 0.75
    # A largest cluster smaller than this is no object: the box labels nothing. Count (samples).
    min_cluster_size: int = 8
    # Which cluster is the object: "largest" (the paper's Algorithm 4) or "box_fit" (most points
    # x squared IoU of the cluster's pixel rectangle with the box: an intruding neighbour that
    # covers only part of the box loses to the object that spans it). See clustering.box_fit_cluster_mask.
    selection: Literal["largest", "box_fit"] = "box_fit"
    # Also join 4-neighbours of the labeller's sample grid whose surfels are closer than this
    # (surfaces at a grazing angle are sampled sparsely in 3D but densely in the image). Metres;
    # 0 disables (pure Kd-tree radius clustering).
    grid_edge_max_m: float = 0.08
    # Kd-tree used for the radius queries: "scipy" (cKDTree.query_pairs + connected components,
    # fastest here) or "open3d" (PointCloud.cluster_dbscan with min_points=1, the same clusters).
    backend: Literal["scipy", "open3d"] = "scipy"


@dataclass
class LabellingConfig:
    """Per-surfel label fusion (eq. 16-18) and the per-box surfel selection (Algorithm 3)."""

    # eq. 18: lambda grows by (1 + theta) on a label match and shrinks by (1 - theta) on a
    # mismatch. The paper's value is 0.96. Unitless, [0, 1).
    theta_lambda: float = 0.96
    # lambda is clamped to [lambda_min, lambda_max] so one long run cannot freeze a surfel
    # (1 / (1 - 0.96) = 25). Unitless.
    lambda_min: float = 0.04
    lambda_max: float = 25.0
    # Which label's probability eq. 17 scales by lambda: "new" = the label this frame reports
    # (a mismatch damps contradicting evidence: hysteresis), "old" = the surfel's label before the
    # update (a mismatch weakens the history label). See label_fusion.apply_lambda.
    lambda_target: Literal["new", "old"] = "new"
    # Likelihood of the background label for surfels inside a box but outside the object (the
    # remaining mass is spread evenly over the 80 classes). Unitless, (0, 1).
    background_evidence: float = 0.7
    # The box's class likelihood is its detector score, clipped to [score_min, score_max]; the
    # rest is spread evenly over the other labels (background included). Unitless.
    score_min: float = 0.3
    score_max: float = 0.95
    # Explicit (label, probability) pairs kept per surfel (the rest of the mass is uniform over
    # the other labels). 4 -> 4 uint8 ids + 4 float16 probabilities. Count, 1..81.
    top_k: int = 4
    # No label's probability falls below this: keeps every surfel able to change its mind.
    probability_floor: float = 1e-5
    # Box sample grid: at most this many samples per box go through RANSAC and clustering; the
    # other pixels of the box inherit the decision of their grid sample. Count.
    max_samples_per_box: int = 600
    # A pixel inherits its grid sample's decision only when its surfel lies within this multiple
    # of the cluster radius of the sample's surfel; otherwise it is left unlabelled. Unitless.
    inherit_radius_factor: float = 1.5
    # Boxes are shrunk by this many pixels on each side before use (detector boxes are loose).
    box_shrink_px: float = 0.0
    # Seed of the labeller's random generator (RANSAC samples).
    seed: int = 0
    ransac: RansacConfig = field(default_factory=RansacConfig)
    cluster: ClusterConfig = field(default_factory=ClusterConfig)


@dataclass
class SegmentationConfig:
    """Class / instance masks by reprojection of the labelled map (global or active render)."""

    # A surfel whose most probable label has probability below this counts as background /
    # unlabelled in the masks. Unitless, [0, 1].
    min_probability: float = 0.5
    # A surfel whose lambda is below this counts as unlabelled (its label keeps contradicting).
    min_lambda: float = 0.0
