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
    # After the dominant plane, remove up to this many further planes (0 = the paper's single
    # plane). An object often touches two support surfaces at once: a chair pushed against a
    # table shows the floor AND the table top around its box, a laptop the wall behind it and the
    # table top under it; left in, the second surface glues the object to its neighbour in the
    # clustering (the chair's backrest to the table top), and the laptop's table top, once
    # removed, makes its box "stand on" the table's (LabellingConfig.support_fraction) so that
    # the laptop's base is not given to the table. An extra plane removes only its inliers
    # connected in the image to its inliers in the ring outside the box (not the band where it
    # merely cuts the object). Synthetic multi scene: mean IoU 0.859 -> 0.903. Count.
    extra_planes: int = 1
    # Hypotheses per extra plane, each three nearby points (within the band width) of the ring
    # outside the box that no earlier plane explains. Count.
    extra_iterations: int = 24
    # An extra-plane sample is used only when its three pixels span a triangle of at least this
    # fraction of (band width)^2 (twice the area, in pixels^2): three pixels on one image line
    # span a plane through the camera centre that holds that whole pixel line at any depth (seen
    # edge-on, it wins the ring count without being any surface). Unitless.
    extra_min_pixel_area_fraction: float = 0.1
    # An extra plane is removed only when its inliers (among the points no earlier plane took)
    # are at least this fraction of the points in the ring just outside the box: a support
    # surface continues outside the box, a face of the object itself (a laptop's base in its
    # tight box) does not. Unitless, [0, 1].
    extra_plane_min_ring_fraction: float = 0.05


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
    # "box_fit" also keeps, besides the best cluster, every other cluster of the box with at least
    # this fraction of the best one's in-box points and at least ``union_min_contained`` of its
    # points inside the box: an object whose visible parts do not touch in 3D (a chair whose seat
    # and backrest are separated in the image by the table edge in front of them) is kept whole;
    # parts of neighbours swept in are given back by LabellingConfig.overlap_rule. 0 disables
    # (one cluster, as in the paper). 0.08 (was 0.3): a chair's back leg, whose top is hidden
    # under the seat, is a part of its own holding only ~5% of the chair's samples (synthetic
    # multi scene: chair IoU +0.015, table unchanged). Unitless, [0, 1].
    union_min_ratio: float = 0.08
    union_min_contained: float = 0.8
    # "box_fit" weighs each cluster by w**2, w = exclusive_floor + (1 - exclusive_floor) x the
    # fraction of its in-box points whose pixel lies in no other box (boxes that contain this
    # one excepted): an occluder in front of the object, covered by its own box, is not taken for
    # the object. 1 disables. Unitless, [0, 1].
    exclusive_floor: float = 0.1
    # Union members need at least this exclusive fraction. Unitless, [0, 1].
    union_min_exclusive: float = 0.1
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
    # A surfel that several boxes select as their object takes one box's evidence:
    # "smaller_box" (the box of smaller area wins: a cup's box inside the table's), or
    # "nearest_core" (a box nested in another still wins over it; otherwise the box whose object
    # core -- its selected surfels in no other box that does not contain it -- lies nearest in
    # 3D: touching objects are split where they meet, and an occluder in front of an object,
    # swept into that object's box, goes back to its own box). See labeller.resolve_observations.
    overlap_rule: Literal["smaller_box", "nearest_core"] = "nearest_core"
    # A box counts as nested in another when at least this fraction of its area lies inside it.
    # Unitless, (0, 1].
    nested_fraction: float = 0.9
    # A box "stands on" another (and wins over it like a nested box) when at least this fraction
    # of the surfels it labels background are the other box's object (its support plane is the
    # other object's top). Unitless, (0, 1].
    support_fraction: float = 0.5
    # At most this many core surfels per box go into the nearest-core Kd-tree (evenly subsampled).
    # Count.
    core_max_points: int = 1500
    # Which surfels a box's background evidence (its pixels outside the object: the removed
    # support plane, neighbours swept in) may update: "all" (the paper), or "own_class": only
    # surfels whose current label is background / none or the box's own class. A box says "not
    # my object" about those pixels, not "no object": the desk top under a keyboard's box or
    # inside a chair's box is the desk's, and erasing it whenever the desk's own box is missing
    # from a frame left desks half labelled. Wrong labels of class c are still removed by the
    # boxes of class c. See labeller.SemanticLabeller.apply.
    background_scope: Literal["all", "own_class"] = "own_class"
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
