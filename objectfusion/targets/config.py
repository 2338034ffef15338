"""Parameters of the target maps (paper §3.3-3.4, Algorithms 1-2)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class TargetMapConfig:
    # IoU (eq. 7) a same-label pair must exceed to be rewarded in MIX. The paper gives none; chosen by
    # the sweep in bench/bench_targets.py on the four synthetic presets.
    iou_threshold: float = 0.5
    # theta_conf of eq. 8: factor raising the mean score of a rewarded pair (capped at 1). Paper: 1.06.
    theta_conf: float = 1.06
    # theta_pun of eq. 9: factor decaying the score of an unmatched box. Paper: 0.94.
    theta_pun: float = 0.94
    # Boxes whose score falls below this are dropped from the maps (Algorithm 1 step 2), score units.
    removal_threshold: float = 0.3
    # A global target in view is reported as a fused detection of the frame when its score is >= this.
    output_score_threshold: float = 0.5
    # A target is reported only after it has been matched (rewarded) at least this many times;
    # 0 reports a target from its first detection.
    min_confirmations: int = 1
    # A target is reported only while a CNN box has confirmed it within the last this-many processed
    # frames before the current one (0: only when confirmed in this frame; -1: no limit). Bridges
    # detector misses without letting a stale prediction (a target that moved) linger.
    max_unconfirmed_frames: int = 2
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
