"""Parameters of the target maps (paper §3.3-3.4, Algorithms 1-2)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal


def _default_confusion_sets() -> list[list[str]]:
    # Classes NanoDet / SSD call one object by on real desk frames (TUM fr1: a monitor is "tv"
    # 17 times and "laptop" 30 times in 63 frames); see objectfusion/targets/classes.py.
    return [["tv", "laptop"], ["cup", "bowl", "vase", "wine glass"], ["chair", "couch", "bench"],
            ["book"], ["keyboard", "remote", "cell phone"]]


def _default_class_sizes() -> list[str]:
    # Longest dimension (metres) an object of each class can have, for small objects whose size is
    # not in doubt; generous (a large mug, a long bottle, an ergonomic keyboard).
    return ["mouse=0.25", "cell phone=0.3", "remote=0.35", "scissors=0.4", "cup=0.35", "wine glass=0.35",
            "bottle=0.6", "keyboard=0.8", "fork=0.4", "knife=0.5", "spoon=0.4", "toothbrush=0.35",
            "apple=0.25", "orange=0.25", "banana=0.4"]


@dataclass
class TargetMapConfig:
    # IoU (eq. 7) a same-label pair must exceed to be rewarded in MIX. The paper gives none; chosen by
    # the sweep in bench/bench_targets.py on the four synthetic presets.
    iou_threshold: float = 0.5
    # A pair with IoU <= iou_threshold is still associated when each box's centre lies inside the
    # other and their IoU exceeds this: the box of a small object (a mouse, ~30 px) loses half its
    # IoU to a few pixels of prediction error, and a missed association makes a duplicate
    # target. >= iou_threshold disables (the paper's rule).
    centre_match_min_iou: float = 0.2
    # ... only for pairs of boxes both smaller than this (square root of the area, pixels): the
    # shifted duplicate of a large box has its centre inside it too (synthetic multi scene, fused
    # P 0.978 with this limit at 48 px, 0.938 without). Pixels.
    centre_match_max_px: float = 48.0
    # A pair with IoU <= iou_threshold is also associated when at least this fraction of the
    # smaller box lies inside the larger and their IoU exceeds ``contain_match_min_iou``: a desk
    # whose labelled surfels are only the part not hidden by chairs projects a box inside its
    # detection, and the missed association made a second desk target. > 1 disables. Unitless.
    # Off by default: on the real TUM sample it added three false targets (12 -> 15 static
    # entries: a laptop over the front monitor, a far laptop, a second chair) and on the unseen
    # orbit 9001 it lowered fused F 0.853 -> 0.812; 0.9 is the value it was tried with.
    contain_match_min: float = 2.0
    # ... and only when their IoU exceeds this (a small box inside a large one of a compatible
    # class is not taken for it). Unitless, [0, 1).
    contain_match_min_iou: float = 0.25
    # theta_conf of eq. 8: factor raising the mean score of a rewarded pair (capped at 1). Paper: 1.06.
    theta_conf: float = 1.06
    # theta_pun of eq. 9: factor decaying the score of an unmatched box. Paper: 0.94.
    theta_pun: float = 0.94
    # Boxes whose score falls below this are dropped from the maps (Algorithm 1 step 2), score units.
    removal_threshold: float = 0.3
    # A global target in view is reported as a fused detection of the frame when its score is >= this.
    output_score_threshold: float = 0.5
    # A target is reported only after it has been matched (rewarded) at least this many times;
    # 0 reports a target from its first detection. 2 (was 1): a shifted duplicate box confirmed
    # once by chance is not reported (bench_targets multi, "visibility": fused P 0.922 -> 0.978).
    min_confirmations: int = 2
    # A target is reported only while a CNN box has confirmed it within the last this-many processed
    # frames before the current one (0: only when confirmed in this frame; -1: no limit). Bridges
    # detector misses without letting a stale prediction (a target that moved) linger.
    max_unconfirmed_frames: int = 2
    # CNN boxes wider and higher in metres (box size in pixels times the depth at its centre over
    # the focal length) than the longest dimension their class can have are dropped before MIX:
    # "class=metres" entries (COCO-80 names), classes not listed are never dropped
    # (objectfusion/targets/size_prior.py). TUM sample: a 0.65 x 0.7 m "scissors" over a monitor.
    class_max_size_m: list[str] = field(default_factory=_default_class_sizes)
    # Half-size (pixels) of the square patch whose mean valid depth back-projects a box centre (§3.4).
    depth_patch_radius_px: int = 3
    # The patch is widened (radius doubled) up to this half-size (pixels) when it holds no valid depth.
    max_depth_patch_radius_px: int = 16
    # A predicted / projected box counts as in view when at least this fraction of its area is inside
    # the image; less and the target is kept out of view (Map_tmp).
    min_visible_fraction: float = 0.3
    # A box within this many pixels of the image border counts as cut by it: its centre and size are
    # not used to re-anchor the target in 3D (the object extends beyond the image).
    border_margin_px: float = 2.0
    # Targets closer than this to the camera plane (metres) count as behind the camera.
    min_depth_m: float = 0.1
    # A projected target whose centre is hidden by measured depth more than this many metres in front
    # of it counts as occluded: it is kept (Map_tmp) but neither punished nor reported. <= 0 disables.
    occlusion_margin_m: float = 0.15
    # A predicted target whose centre is seen through -- measured depth more than this many metres
    # behind it -- is absent from where it should be (it moved, or the prediction is off): it is
    # punished if no CNN box confirms it and is not reported. <= 0 disables.
    free_space_margin_m: float = 0.3
    # Running average of a target's world centre: the newest observation gets weight at least
    # 1 / (this + 1), so a target that moves is followed (observation count is capped here).
    center_max_weight: int = 8
    # Which labels MIX may associate: "exact" (same label, the paper), "confusion_sets" (same
    # label or both in one set of ``confusion_sets``: geometry first, a monitor called tv, then
    # laptop, stays one target), "any" (class-agnostic, geometry only).
    association: Literal["exact", "confusion_sets", "any"] = "confusion_sets"
    # Groups of class names (COCO-80) the detector confuses for one object (association
    # "confusion_sets"); a name in no group is compatible with itself only.
    confusion_sets: list[list[str]] = field(default_factory=_default_confusion_sets)
    # How a target's class distribution fuses the classes of the detections that confirm it:
    # "histogram" (score-weighted counts, normalised) or "bayes" (SemanticFusion's recursive
    # Bayesian update with likelihood = score for the detected class). The target's class is the
    # mode. The histogram is the default: on real frames a wrong label at a high score should not
    # outvote many right ones (a product of likelihoods lets few confident frames dominate).
    class_fusion: Literal["histogram", "bayes"] = "histogram"
    # How targets are confirmed and removed: "score" (the paper: reported while the fused score
    # is >= output_score_threshold, removed below removal_threshold) or "visibility" (reported
    # once seen in at least ``min_seen_rate`` of the views in which it should be visible -- from
    # the render of the map when the pipeline gives one -- and removed when that rate falls below
    # ``remove_seen_rate``; the score no longer decides). "visibility" does not depend on the
    # detector's score scale (NanoDet's scores on real frames are 0.35-0.6).
    confirmation: Literal["score", "visibility"] = "visibility"
    # Views (processed frames in which the target should be visible, or was detected) over which
    # the seen rate is averaged: a running mean over the first this-many views, then an
    # exponential average with weight 1 / this (a target that moved away is removed in time).
    # Long: NanoDet misses the TUM front monitor in 18 processed frames in a row while it is in
    # plain view (a window of 12 removed it); a moved object is caught by free_space_margin_m.
    seen_window: int = 50
    # "visibility": a target is reported once its seen rate is >= this. Unitless, [0, 1].
    min_seen_rate: float = 0.25
    # "visibility": a target judged on at least ``min_views_to_remove`` views is removed when its
    # seen rate falls below this. Unitless, [0, 1].
    remove_seen_rate: float = 0.1
    min_views_to_remove: int = 6
    # "visibility": a target with surfels counts as visible in a view when at least this fraction
    # of its labelled surfels appear in the render of the map at the view's pose (in the image and
    # in front of everything else). Unitless, [0, 1].
    min_rendered_fraction: float = 0.2
    # Two targets are merged into one (the older id survives) when the 3D IoU (intersection over
    # union of volumes) of their boxes is at least this and their classes are compatible
    # (``association``). Physically separate objects do not overlap. IoU, not intersection over
    # the smaller box: a surfel box swollen by a few wrongly labelled surfels contains its
    # neighbours (synthetic multi scene: chairs round a table were merged, chair IoU 0.61 -> 0.42).
    # Unitless, (0, 1]; > 1 disables.
    merge_min_iou: float = 0.4
    # A target is also merged into a compatible one when at least this fraction of its 3D box lies
    # inside the other's and it has at most ``fragment_max_surfel_ratio`` of the other's surfels:
    # a fragment (a few surfels of the monitor labelled by a second, smaller box) inside the object.
    # Unitless, (0, 1]; > 1 disables.
    fragment_min_contained: float = 0.8
    fragment_max_surfel_ratio: float = 0.2
    # Two compatible targets whose 3D boxes overlap partly (neither mostly inside the other) are
    # also merged when, along every axis, their union is at most (1 + this) times the longer of
    # the two: pieces of one object (TUM sample: a chair's back and seat, a monitor's top edge
    # labelled by a box that slid up), see objectfusion/targets/pieces.py. Two objects of a kind
    # side by side double the union along the axis between them. Unitless; < 0 disables.
    # Off by default: with 0.25 the TUM chair is one target instead of three, but on synthetic
    # scenes the merged targets cost fused F (bench/bench_generalisation.py: project multi seed 0
    # 0.966 -> 0.946, potted plant IoU 0.63 -> 0.51; evaluation walkby 9001 0.819 -> 0.754).
    piece_max_growth: float = -1.0
    # Two compatible targets whose 3D boxes overlap are also merged when at least
    # ``exclusive_min_contained`` of the smaller box lies inside the other and they were rarely
    # both confirmed by CNN boxes in one processed frame: a detector sees two objects as two boxes
    # in the same frame (two chairs at a table, two books side by side), while one object that
    # became two targets (its box matched neither the target's projection nor, later, each
    # other) is confirmed by one box at a time, now as the one target, now as the other.
    merge_exclusive: bool = True
    # "Rarely": in at most this fraction of the frames in which the less often detected of the two
    # had a CNN box (its creation and confirmations). A real detector sometimes gives one object
    # two boxes (TUM sample: a chair's back and its top, both boxed in 2 of the 6 frames of the
    # smaller piece). Unitless, [0, 1]; 0: never together.
    exclusive_max_together: float = 0.5
    # Unitless, (0, 1]: fraction of the smaller 3D box inside the other for ``merge_exclusive``.
    exclusive_min_contained: float = 0.1
    # A target's 3D box (association, merge, objects.json) comes from the largest connected piece
    # of its labelled surfels: voxels of this size in metres, touching voxels (26-neighbourhood)
    # connected, so gaps under about one voxel are bridged (objectfusion/labelling/
    # target_components.py). Stray surfels far away (a box that slid onto the wall behind) no
    # longer swell the box: TUM sample, a chair box 3.6 m wide. 5 cm: about the largest gap inside
    # one object (a monitor's screen and stand) at the map's surfel spacing. <= 0 disables.
    geometry_component_voxel: float = 0.05
    # Where the one-piece box is used: true (default), for association (the target's projected
    # 3D box), merge and objects.json; false, for merge and objects.json only, association
    # projecting the trimmed box of all the target's labelled surfels. An object whose surfels
    # fall into two pieces (a plant's pot and leaves) projects as half its size when only the
    # largest piece counts, and its detections then start new targets: project multi seed 0
    # (bench/bench_generalisation.py) fused F 0.944 with true, 0.954 with false (0.968 without
    # the one-piece rule); but false does worse on the evaluation scenes (orbit 9000 fused F
    # 0.896 -> 0.884, mean IoU 0.785 -> 0.771; walkby 9001 0.811 -> 0.803, 0.641 -> 0.630) and on
    # the TUM sample (four chair targets instead of three, the mouse not listed).
    geometry_component_in_association: bool = True
    # objects.json lists a target only when at least this many surfels carry it: one or two
    # labelled surfels are a labelling accident, not an object. Count.
    min_object_surfels: int = 20
    # ... unless the target's last 2D box is small: then it needs this fraction of the box's area
    # in pixels at the fusion resolution (at most one surfel per map pixel per view), but at least
    # ``min_object_surfels_floor`` (objectfusion/targets/listing.py). A mouse box of 11 x 22 px at
    # 640 x 480 covers ~60 map pixels at 320 x 240; its labelled part is under 20 surfels.
    # Unitless fraction; <= 0: every target needs ``min_object_surfels``.
    min_object_fill: float = 0.25
    # The fewest surfels any listed target has, however small its box. Count.
    min_object_surfels_floor: int = 5
    # A CNN box that matched no target's projected box (IoU, centres) confirms the target whose
    # labelled surfels make up at least this share of the pixels inside the box that show targets
    # of compatible classes, in the render of the map at the frame's pose (and ``surfel_match_min_fill`` of all its pixels), when
    # its class is compatible and no other box confirmed it in the frame: a target whose surfels
    # cover only part of its object (a plant half hidden by a table) projects a box too small to
    # match, and each detection started a new target (objectfusion/targets/surfel_match.py).
    # Unitless, (0, 1]; > 1 disables (projection and IoU only, the paper).
    surfel_match_min_share: float = 0.6
    # ... and the target's pixels fill at least this fraction of the box's pixels. Unitless, [0, 1].
    surfel_match_min_fill: float = 0.15
    # ... and the detection and the target's projected box have at least this IoU: the detection
    # is at the target's place (a second monitor seen partly over the first one's surfels is not
    # taken for it). Unitless, [0, 1).
    surfel_match_min_iou: float = 0.25
    # objects.json lists a target only when its seen rate (``seen_rate``: the share of the views
    # in which it should have been visible -- rendered from the map -- where a CNN box confirmed
    # it) is at least this: the fused boxes of a frame need ``min_seen_rate``, an object of the
    # final map must have been confirmed consistently. Duplicates (a piece of a chair or desk
    # labelled by a box that slid) and false objects are confirmed by a minority of their views.
    # TUM sample: the true desk objects 0.48-0.94, the false far cup 0.28, a second chair 0.35,
    # a second desk 0.25, a false book 0.21 (objectfusion/targets/listing.py). Unitless, [0, 1];
    # 0 lists every target.
    list_min_seen_rate: float = 0.4
