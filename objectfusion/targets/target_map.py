"""The global target map and its per-frame update, Algorithm 1 of the paper (§3.3-3.4).

Reading of Algorithm 1 implemented here (the paper leaves these points open):

* Targets are anchored in 3D: each keeps a world-frame centre (running mean of its box-centre
  back-projections, or the centre set by the labelling stage) and, once the labelling stage gives
  it one, a world-axis-aligned 3D extent. "Projecting Map_global into the current perspective"
  (step 1) projects that 3D box, or, without an extent, the centre with the last box's size scaled by
  the depth ratio. Targets outside the image, behind the camera, or hidden (measured depth in front
  of them) form Map_tmp. A predicted target whose place the camera sees through (measured depth
  behind it: it moved away) still takes part in MIX but is not reported unless a CNN box confirms it.
* predict (step 5, eq. 10-15) needs the NEXT processed frame's pose, unknown when frame k is
  processed. So it is split: at the end of update k each in-view box of Map_global is anchored
  (patch-mean depth back-projection with frame k's depth and pose, eq. 10-12); at the start of
  update k+1 the anchors are projected with the new pose (eq. 13-15), giving Map_slam^k.
* Every in-view target enters a frame's fusion exactly once as a geometric prediction: through
  Map_slam^k (step 4) when it was in view in the previous processed frame and its prediction
  stays in view, otherwise through its step-1 projection in Map_local (targets re-entering the view,
  or hidden last time). Entering twice (both maps hold the same targets) would reward every target
  against itself each frame, and an undetected target's score would then grow instead of decay.
* A CNN box is punished (theta_pun) once, after both MIX calls where it can find its target
  (step 2 against Map_local, step 4 against Map_slam^k): so theta_pun_A = 1 in step 2 and the
  punishment of CNN boxes that matched nothing (new targets) is applied after step 4. Boxes of
  Map_global that are not CNN boxes were judged in step 2 or are Map_tmp, so theta_pun_B = 1 in
  step 4. Unconfirmed Map_local and Map_slam boxes get theta_pun; Map_tmp gets 1 (paper).
* The fused detections of a frame (the evaluated output) are the in-view Map_global boxes after
  step 4 whose score is >= ``output_score_threshold``, whose target has been confirmed (rewarded
  with a CNN box) at least ``min_confirmations`` times, and whose target a CNN box created or
  confirmed within the last ``max_unconfirmed_frames`` processed frames. The paper reports by score
  alone; with theta_pun = 0.94 a stale target (a single false positive, or the old place of an
  object that moved) would then stay reported for ~8 processed frames. The last two rules are this
  project's; bench/bench_targets.py measures each.
* Classes (this project's, ``classes.py``): MIX associates boxes whose labels are compatible
  (``association``: same label, same confusion set, or any), and each target keeps a class
  distribution fused from the detections that confirm it (``class_fusion``); its class (and
  the label of its boxes) is the distribution's mode.
* Confirmation (``confirmation``): "score" is the paper's rule above. "visibility" counts, per
  target, the views in which it should be visible (its labelled surfels appear in the render of
  the map at the view's pose -- passed in by the pipeline as ``rendered_fraction`` -- or,
  without surfels, its projection is in view and not hidden by the measured depth) and the
  views in which a CNN box confirmed it; a target is reported once that seen rate (a running /
  exponential mean over ``seen_window`` views) reaches ``min_seen_rate`` (instead of the score
  threshold; confirmations and ``max_unconfirmed_frames`` still apply) and removed when it
  falls below ``remove_seen_rate`` after ``min_views_to_remove`` views. The fused score is still
  rewarded and punished, but removes only targets never confirmed (one-off false positives).
* Merging (``merge_overlapping``, called after the labelling stage set 3D extents): two targets
  whose 3D boxes have an IoU of at least ``merge_min_iou`` and whose classes are compatible
  become one (the older id); their class evidence and counts are added.
* Ids: a rewarded pair keeps the older (smaller) id; the younger target of a merged pair is
  deleted. New targets get ids from the map's own counter. A target that never got a 3D anchor
  (no valid depth even in the widened patch, no stored centre) can be neither predicted nor
  projected: it is reported in its own frame and deleted at the next one.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Mapping, Sequence

import numpy as np

from detection.types import Detection
from detection.vocabulary import class_name
from objectfusion.targets.boxes import Box, boxes_xywh
from objectfusion.targets.classes import (
    ClassGroups,
    class_distribution,
    class_mode,
    merge_class_evidence,
    new_class_evidence,
    update_class_evidence,
)
from objectfusion.targets.config import TargetMapConfig
from objectfusion.targets.mix import mix, punish, reward
from objectfusion.targets.pieces import overlapping_pieces
from objectfusion.targets.size_prior import implausible_boxes, parse_class_sizes
from objectfusion.targets.surfel_match import surfel_matches
from objectfusion.targets.prediction import (
    BoxAnchors,
    anchor_boxes,
    clip_boxes,
    depth_check,
    project_3d_boxes,
    project_anchors,
    world_to_camera,
)
from surfels.camera import Intrinsics


@dataclass
class Target:
    """One global target, anchored in the world.

    id: stable track id. class_name / class_id: its label. score: fused confidence in [0, 1].
    center_w: (3,) world-frame centre in metres, or None when never anchored.
    extent: (3,) full size of its world-axis-aligned 3D box in metres (from the labelling stage), or None.
    last_seen: index of the last processed frame in which the target was in view.
    box: its last in-view 2D box not cut by the image border (pixels of the frame it was seen in;
    a box cut by the border replaces it only while the target has no 3D centre).
    box_depth: depth (metres, camera z) of its centre in the frame of ``box``; nan when unknown.
    first_seen: index of the frame that created it. n_confirmations: times rewarded with a CNN box.
    last_confirmed: index of the last frame in which a CNN box created or confirmed it.
    n_center_obs: observations averaged into center_w. n_surfels: surfels of its instance (labelling).
    geometry_from_surfels: center_w / extent come from the labelling stage and are not overwritten
    by box back-projections.
    class_evidence: (80,) fused class evidence (``classes.py``; class_name / class_id are its mode).
    n_views: processed frames in which the target should have been visible or was detected;
    seen_rate: running / exponential mean over those views of "a CNN box confirmed it" (0..1).
    """

    id: int
    class_name: str
    class_id: int
    score: float
    center_w: np.ndarray | None
    extent: np.ndarray | None
    last_seen: int
    box: Box
    box_depth: float = float("nan")
    first_seen: int = -1
    n_confirmations: int = 0
    last_confirmed: int = -1
    n_center_obs: int = 0
    n_surfels: int = 0
    geometry_from_surfels: bool = False
    class_evidence: np.ndarray | None = None
    n_views: int = 0
    seen_rate: float = 0.0
    # the box the merge test uses (world centre (3,), full extent (3,), metres) when it differs
    # from center_w / extent: the largest connected piece of the target's surfels
    # (``geometry_component_in_association`` false); None: center_w / extent
    merge_center_w: np.ndarray | None = None
    merge_extent: np.ndarray | None = None
    # [[target id, frames], ...] sorted by id: the targets confirmed by CNN boxes (each by its own)
    # in the same processed frame as this one, and in how many frames (``merge_exclusive``)
    together: list = field(default_factory=list)

    def class_distribution(self) -> dict[str, float]:
        """The fused class distribution as {class name: probability}, classes with evidence only
        (histogram) or above 1e-3 (bayes), most probable first."""
        if self.class_evidence is None:
            return {self.class_name: 1.0}
        p = class_distribution(self.class_evidence)
        order = np.argsort(-p, kind="stable")
        return {class_name(int(c)): float(p[c]) for c in order if p[c] > 1e-3 and self.class_evidence[c] > 0}


@dataclass
class _PendingPrediction:
    """Map_slam^{k+1} anchored at frame k, waiting for the next processed frame's pose."""

    boxes: list[Box]
    anchors: BoxAnchors
    frame_index: int


@dataclass
class TargetMapStats:
    """Counts from the last update (for logs / summaries)."""

    n_detections: int = 0
    n_local: int = 0
    n_tmp: int = 0
    n_slam: int = 0
    n_targets: int = 0
    n_output: int = 0
    n_new: int = 0
    n_removed: int = 0


@dataclass
class TargetMapTotals:
    """What each rule did over a whole run (counts of targets).

    created: new targets; removed_score: removed because the fused score fell below
    removal_threshold; removed_seen_rate: removed because their seen rate fell too low
    ("visibility"); removed_unanchored: never anchored in 3D; merged: absorbed by an overlapping
    target (``merge_overlapping``); confirmed_reports / score_reports: fused boxes reported;
    implausible: CNN boxes dropped as larger than their class can be (``class_max_size_m``).
    """

    created: int = 0
    removed_score: int = 0
    removed_seen_rate: int = 0
    removed_unanchored: int = 0
    merged: int = 0
    reports: int = 0
    implausible: int = 0  # CNN boxes dropped: larger in metres than their class can be
    surfel_matches: int = 0  # CNN boxes associated through the rendered surfels (surfel_match.py)
    # (frame index, target id, what): "created", "removed: score", "removed: seen rate",
    # "removed: unanchored", "merged into N"
    events: list = field(default_factory=list)

    def log(self, frame: int, target_id: int, what: str) -> None:
        self.events.append((int(frame), int(target_id), what))


class GlobalTargetMap:
    """Map_global with Algorithm 1's update per processed frame. See the module docstring."""

    def __init__(self, config: TargetMapConfig | None = None) -> None:
        self.config = config or TargetMapConfig()
        self._targets: dict[int, Target] = {}
        self._next_id = 1  # 0 means "no target" in instance masks and surfel labels
        self._pending: _PendingPrediction | None = None
        self._initialised = False
        self._processed: list[int] = []  # indices of the latest processed frames (output rule)
        self._expected: set[int] = set()  # targets projected in view and not hidden this frame
        self._frame = -1  # index of the frame being processed (event log)
        self.groups = ClassGroups(self.config.association, self.config.confusion_sets)
        self._max_size = parse_class_sizes(self.config.class_max_size_m)
        self.stats = TargetMapStats()
        self.totals = TargetMapTotals()

    # ------------------------------------------------------------------ public API
    @property
    def targets(self) -> list[Target]:
        """All global targets, by id."""
        return [self._targets[i] for i in sorted(self._targets)]

    def target(self, target_id: int) -> Target:
        if target_id not in self._targets:
            raise KeyError(f"GlobalTargetMap: no target with id {target_id} (known: {sorted(self._targets)})")
        return self._targets[target_id]

    def __len__(self) -> int:
        return len(self._targets)

    def set_geometry(self, target_id: int, center_w: np.ndarray, extent: np.ndarray | None, n_surfels: int,
                     merge_box: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """Give a target the 3D geometry found by the labelling stage: world centre (3,) metres,
        full extent (3,) metres of its world-axis-aligned box (or None), and its surfel count.
        Later projections of the target (step 1) use the 3D box. merge_box: (centre (3,), extent
        (3,)) metres, the box the merge test uses instead (None: the same box)."""
        t = self.target(target_id)
        c = _finite3(center_w, "center_w")
        if extent is not None:
            t.extent = _finite3(extent, "extent", non_negative=True)
        t.center_w = c
        t.n_surfels = int(n_surfels)
        t.geometry_from_surfels = True
        if merge_box is None:
            t.merge_center_w = t.merge_extent = None
        else:
            t.merge_center_w = _finite3(merge_box[0], "merge_box centre")
            t.merge_extent = _finite3(merge_box[1], "merge_box extent", non_negative=True)

    def update(
        self,
        detections: Sequence[Detection],
        depth: np.ndarray,
        T_wc: np.ndarray,
        intrinsics: Intrinsics,
        frame_index: int,
        rendered_fraction: Mapping[int, float] | None = None,
        rendered_instances: np.ndarray | None = None,
    ) -> list[Box]:
        """Algorithm 1 for one processed frame.

        detections: the CNN boxes of this frame (pixels). depth: HxW float metres (0 = none) of the
        same frame. T_wc: its 4x4 camera-to-world pose. rendered_fraction: optional {target id:
        fraction of its labelled surfels that the render of the map at T_wc shows}: the rendered
        visibility that "visibility" confirmation uses for targets with surfels. rendered_instances:
        optional HxW int target id of the front-most labelled surfel per pixel of that render (0 =
        none, the map's resolution), for the association of unmatched CNN boxes through the
        surfels they show (``surfel_match_*``). Returns the fused detections of this frame:
        in-view global targets (boxes clipped to the image, with ``target_id``) that pass the output
        rule (see module docstring), ordered by target id.
        """
        self._check_inputs(depth, T_wc, intrinsics)
        cfg = self.config
        boxes = self._plausible([Box.from_detection(d) for d in detections if d.score >= cfg.removal_threshold],
                                depth, intrinsics, frame_index)
        n_before = len(self._targets)
        self._expected = set()
        self._frame = frame_index
        compat = self.groups.matrix
        if not self._initialised:
            # Map_slam^0 = Map_global = boxes
            self._initialised = True
            glob = list(boxes)
            n_local = n_tmp = n_slam = 0
        else:
            slam = self._slam_prediction(depth, T_wc, intrinsics)  # Map_slam^k
            covered = {b.target_id for b in slam}
            local, tmp = self._project_global(covered, depth, T_wc, intrinsics)  # (1)
            n_local, n_tmp, n_slam = len(local), len(tmp), len(slam)
            th, conf, pun = cfg.iou_threshold, cfg.theta_conf, cfg.theta_pun
            # "visibility": the score removes only never-confirmed targets (in _commit_ids)
            rm = cfg.removal_threshold if cfg.confirmation == "score" else 0.0
            cm, cpx = cfg.centre_match_min_iou, cfg.centre_match_max_px
            ct = (cfg.contain_match_min, cfg.contain_match_min_iou)
            local = mix(boxes, local, th, conf, 1.0, pun, rm, compat, cm, cpx, *ct)  # (2) CNN boxes judged after (4)
            glob = mix(tmp, local, th, conf, 1.0, 1.0, rm, compat, cm, cpx, *ct)  # (3) theta = 1: keep targets out of view
            glob = mix(slam, glob, th, conf, pun, 1.0, rm, compat, cm, cpx, *ct)  # (4)
            glob = self._match_by_surfels(glob, rendered_instances, T_wc, intrinsics)
            # deferred punishment of CNN boxes that found no target in (2) or (4): new targets
            glob = [punish(b, pun) if b.target_id < 0 else b for b in glob]
            glob = [b for b in glob if b.score >= rm]
        n_new = sum(1 for b in glob if b.target_id < 0)
        glob = self._commit_ids(glob, frame_index)
        glob = self._judge_visibility(glob, rendered_fraction)
        in_view = [b for b in glob if b.in_view]
        targets = [self._targets[b.target_id] for b in in_view]
        anchors = anchor_boxes(boxes_xywh(in_view), depth, T_wc, intrinsics, cfg.depth_patch_radius_px,
                               cfg.max_depth_patch_radius_px, fallback_centers_w=self._centers(targets))
        cut = self._cut_by_border(in_view, intrinsics)
        self._commit_geometry(in_view, targets, anchors, cut, T_wc, frame_index)
        self._pending = self._anchor_prediction(in_view, targets, anchors, cut, T_wc, frame_index)  # (5)
        self._processed.append(frame_index)
        del self._processed[: -(cfg.max_unconfirmed_frames + 1 if cfg.max_unconfirmed_frames >= 0 else 1)]
        out = [b for b in glob if b.in_view and self._reportable(self._targets[b.target_id], b)]
        out.sort(key=lambda b: b.target_id)
        self.totals.reports += len(out)
        self.stats = TargetMapStats(
            n_detections=len(boxes), n_local=n_local, n_tmp=n_tmp, n_slam=n_slam,
            n_targets=len(self._targets), n_output=len(out), n_new=n_new,
            n_removed=n_before + n_new - len(self._targets),
        )
        return out

    def _match_by_surfels(self, glob: list[Box], instances: np.ndarray | None, T_wc: np.ndarray,
                          intr: Intrinsics) -> list[Box]:
        """CNN boxes that MIX left unmatched confirm the target whose labelled surfels the render
        shows inside them (``surfel_match.py``), when no other box confirmed it this frame. The pair
        keeps the CNN box's geometry: the target's projected box failed the overlap test, it is the
        part of the object its surfels cover. The overlap test uses each target's projection even
        when step (1) judged it hidden (a plant half behind a table: its centre pixel shows the
        table), since the render shows its surfels in the box."""
        cfg = self.config
        if instances is None or cfg.surfel_match_min_share > 1:
            return glob
        new = [k for k, b in enumerate(glob) if b.target_id < 0 and b.observed]
        free = [k for k, b in enumerate(glob) if b.target_id in self._targets and not b.observed]
        if not new or not free:
            return glob
        inst = np.asarray(instances)
        tb = [glob[k] for k in free]
        xywh, _, _, ok = self._project_targets([self._targets[b.target_id] for b in tb], T_wc, intr)
        tb = [b.with_(x_left=p[0], y_top=p[1], width=p[2], height=p[3]) if o else b for b, p, o in zip(tb, xywh, ok)]
        pairs = surfel_matches([glob[k] for k in new], tb, inst, inst.shape[1] / intr.width,
                               inst.shape[0] / intr.height, self.groups.matrix, cfg.surfel_match_min_share,
                               cfg.surfel_match_min_fill, cfg.surfel_match_min_iou,
                               labels={t.id: t.class_name for t in self._targets.values()})
        out, gone = list(glob), set()
        for i, j in pairs:
            d, t = glob[new[i]], glob[free[j]]
            out[new[i]] = reward(d, t, cfg.theta_conf).with_(x_left=d.x_left, y_top=d.y_top, width=d.width, height=d.height)
            gone.add(free[j])
            self.totals.surfel_matches += 1
        return [b for k, b in enumerate(out) if k not in gone]

    def _plausible(self, boxes: list[Box], depth: np.ndarray, intr: Intrinsics, frame_index: int) -> list[Box]:
        """The CNN boxes whose metric size their class can have (``class_max_size_m``, see
        ``size_prior.py``); the others are dropped before MIX and counted in ``totals``."""
        if not boxes or not self._max_size:
            return boxes
        cfg = self.config
        bad = implausible_boxes(boxes_xywh(boxes), [b.label for b in boxes], depth, intr, self._max_size,
                                cfg.depth_patch_radius_px, cfg.max_depth_patch_radius_px)
        self.totals.implausible += int(bad.sum())
        return [b for b, x in zip(boxes, bad) if not x]

    def _reportable(self, t: Target, b: Box) -> bool:
        """The output rule: score, confirmations, and a CNN confirmation within the latest
        ``max_unconfirmed_frames`` + 1 processed frames (this one included)."""
        cfg = self.config
        if t.n_confirmations < cfg.min_confirmations:
            return False
        if cfg.confirmation == "visibility":
            if t.seen_rate < cfg.min_seen_rate:
                return False
        elif b.score < cfg.output_score_threshold:
            return False
        # both rules: a stale box (no CNN box for a while) is not reported, so it labels no surfels
        return cfg.max_unconfirmed_frames < 0 or t.last_confirmed >= self._processed[0]

    # ------------------------------------------------------------------ steps
    def _slam_prediction(self, depth: np.ndarray, T_wc: np.ndarray, intr: Intrinsics) -> list[Box]:
        """Map_slam^k: project the previous frame's anchored boxes with this frame's pose (eq. 13-15)."""
        p = self._pending
        if p is None or len(p.boxes) == 0:
            return []
        cfg = self.config
        xywh, z_p, ok = project_anchors(p.anchors, T_wc, intr, cfg.min_depth_m)
        clipped, frac = clip_boxes(np.nan_to_num(xywh), intr)
        keep = ok & (frac >= cfg.min_visible_fraction)
        hidden, absent = depth_check(depth, np.nan_to_num(xywh), z_p, z_p, cfg.depth_patch_radius_px,
                                     cfg.occlusion_margin_m, cfg.free_space_margin_m)
        keep &= ~hidden  # hidden targets are left to step (1), which keeps them in Map_tmp
        out = []
        for i in np.flatnonzero(keep):
            b = p.boxes[i]
            t = self._targets.get(b.target_id)
            if t is None:  # merged away or removed since
                continue
            x, y, w, h = clipped[i]
            self._expected.add(t.id)
            # an absent target (seen through) takes part in MIX but is reported only if a CNN box confirms it
            out.append(Box(x, y, w, h, t.score, t.class_name, t.class_id, t.id, in_view=not absent[i]))
        return out

    def _project_global(self, covered: set[int], depth: np.ndarray, T_wc: np.ndarray, intr: Intrinsics) -> tuple[list[Box], list[Box]]:
        """Step (1): Map_local (in view) and Map_tmp (out of view, behind, occluded or unanchored)
        from the targets that Map_slam^k does not cover."""
        cfg = self.config
        targets = [t for t in self.targets if t.id not in covered]
        if not targets:
            return [], []
        xywh, z, r, ok = self._project_targets(targets, T_wc, intr)
        clipped, frac = clip_boxes(np.nan_to_num(xywh), intr)
        in_view = ok & (frac >= cfg.min_visible_fraction)
        hidden, absent = depth_check(depth, np.nan_to_num(xywh), z - r, z + r, cfg.depth_patch_radius_px,
                                     cfg.occlusion_margin_m, cfg.free_space_margin_m)
        hidden &= in_view
        in_view &= ~hidden
        local, tmp = [], []
        for i, t in enumerate(targets):
            if in_view[i]:
                x, y, w, h = clipped[i]
                self._expected.add(t.id)
                # an absent target (seen through) takes part in MIX but is reported only if confirmed
                local.append(Box(x, y, w, h, t.score, t.class_name, t.class_id, t.id, in_view=not absent[i]))
            elif t.center_w is None:
                # never anchored in 3D (no valid depth) and no longer carried by Map_slam: it cannot
                # be projected, so it is dropped (a new detection starts a new target)
                del self._targets[t.id]
                self.totals.removed_unanchored += 1
                self.totals.log(self._frame, t.id, "removed: unanchored")
            elif ok[i] and not hidden[i]:
                # out of the image: its unclipped projection can only overlap boxes at the border
                x, y, w, h = xywh[i]
                tmp.append(Box(x, y, w, h, t.score, t.class_name, t.class_id, t.id, in_view=False))
            else:
                # behind the camera or hidden: a zero-size box never overlaps anything
                tmp.append(Box(-1.0, -1.0, 0.0, 0.0, t.score, t.class_name, t.class_id, t.id, in_view=False))
        return local, tmp

    def _project_targets(self, targets: list[Target], T_wc: np.ndarray, intr: Intrinsics) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """2D boxes of targets in the view of ``T_wc``: the 3D box when an extent is known, else the
        centre with the last box's size scaled by box_depth / z. Returns (xywh, z of the centre,
        r = half the 3D box diagonal (0 without extent; the surface at the centre pixel lies within
        z +- r), ok)."""
        n = len(targets)
        xywh = np.full((n, 4), np.nan)
        z = np.full(n, np.nan)
        r = np.zeros(n)
        ok = np.zeros(n, dtype=bool)
        centers = np.array([t.center_w if t.center_w is not None else (np.nan,) * 3 for t in targets], dtype=np.float64)
        has_c = np.isfinite(centers).all(axis=1)
        has_e = np.array([t.extent is not None for t in targets]) & has_c
        if has_e.any():
            ext = np.array([t.extent for t, e in zip(targets, has_e) if e], dtype=np.float64)
            b3, z3, ok3 = project_3d_boxes(centers[has_e], ext, T_wc, intr, self.config.min_depth_m)
            xywh[has_e], z[has_e], ok[has_e] = b3, z3, ok3
            r[has_e] = 0.5 * np.linalg.norm(ext, axis=1)
        rest = has_c & ~has_e
        if rest.any():
            sizes = np.array([[t.box.width, t.box.height] for t, r in zip(targets, rest) if r])
            box_z = np.array([t.box_depth for t, r in zip(targets, rest) if r])
            anchors = BoxAnchors(centers[rest], box_z, sizes, np.isfinite(box_z) & (box_z > 0))
            b2, z2, ok2 = project_anchors(anchors, T_wc, intr, self.config.min_depth_m)
            xywh[rest], z[rest], ok[rest] = b2, z2, ok2
        return xywh, z, r, ok

    def _commit_ids(self, glob: list[Box], frame_index: int) -> list[Box]:
        """New targets for unassigned boxes (fresh ids), confirmation counts, scores, and deletion
        of targets that were removed (score) or merged into an older one."""
        cfg = self.config
        out: list[Box] = []
        for b in glob:
            if b.target_id < 0:
                tid = self._next_id
                self._next_id += 1
                b = b.with_(target_id=tid)
                self._targets[tid] = Target(tid, b.label, b.class_id, b.score, None, None, frame_index, b,
                                            first_seen=frame_index, class_evidence=new_class_evidence(cfg.class_fusion))
                self.totals.created += 1
                self.totals.log(frame_index, tid, "created")
            elif b.observed:
                self._targets[b.target_id].n_confirmations += 1
            t = self._targets[b.target_id]
            if b.observed:
                t.last_confirmed = frame_index
                self._add_class_evidence(t, b.obs_class_id, b.obs_score)
            t.score = b.score
            if b.label != t.class_name:  # boxes carry their target's fused class
                b = b.with_(label=t.class_name, class_id=t.class_id)
            out.append(b)
        self._note_together([b.target_id for b in out if b.observed])
        alive = {b.target_id for b in out}
        for tid in [i for i in self._targets if i not in alive]:
            del self._targets[tid]
            self.totals.removed_score += 1
            self.totals.log(frame_index, tid, "removed: score")
        return out

    def _note_together(self, ids: list[int]) -> None:
        """Record that the targets ``ids`` were confirmed in the same frame (each by its own box)."""
        ids = sorted(set(ids))
        if len(ids) < 2:
            return
        for i in ids:
            t = self._targets[i]
            t.together = _add_counts(t.together, [[j, 1] for j in ids if j != i])

    def _add_class_evidence(self, t: Target, class_id: int, score: float) -> None:
        """Fuse one detection's class into the target's distribution; its class becomes the mode."""
        if t.class_evidence is None:
            t.class_evidence = new_class_evidence(self.config.class_fusion)
        t.class_evidence = update_class_evidence(t.class_evidence, class_id, score, self.config.class_fusion)
        mode = class_mode(t.class_evidence, t.class_id)
        if mode != t.class_id and mode >= 0:
            t.class_id, t.class_name = mode, class_name(mode)

    def _judge_visibility(self, glob: list[Box], rendered_fraction: Mapping[int, float] | None) -> list[Box]:
        """Seen-rate bookkeeping of every target, and ("visibility") the removal of never-confirmed
        targets whose score fell below removal_threshold and of targets seen too rarely.

        A target should be visible when its labelled surfels appear in the render (fraction >=
        min_rendered_fraction, when ``rendered_fraction`` is given and the target has surfels),
        otherwise when its projection was in view and not hidden this frame. A detected target
        counts as visible whatever the projection says."""
        cfg = self.config
        seen = {b.target_id for b in glob if b.observed}
        drop: set[int] = set()
        for t in self._targets.values():
            if rendered_fraction is not None and t.geometry_from_surfels:
                expected = rendered_fraction.get(t.id, 0.0) >= cfg.min_rendered_fraction
            else:
                expected = t.id in self._expected
            if t.id in seen or expected:
                t.n_views += 1
                w = 1.0 / min(t.n_views, max(1, cfg.seen_window))
                t.seen_rate += w * ((1.0 if t.id in seen else 0.0) - t.seen_rate)
            if cfg.confirmation != "visibility":
                continue
            if t.n_confirmations == 0 and t.score < cfg.removal_threshold:
                drop.add(t.id)
                self.totals.removed_score += 1
                self.totals.log(self._frame, t.id, "removed: score")
            elif t.n_views >= cfg.min_views_to_remove and t.seen_rate < cfg.remove_seen_rate:
                drop.add(t.id)
                self.totals.removed_seen_rate += 1
                self.totals.log(self._frame, t.id, "removed: seen rate")
        for tid in drop:
            del self._targets[tid]
        return [b for b in glob if b.target_id not in drop]

    def merge_overlapping(self) -> dict[int, int]:
        """Merge targets whose 3D boxes (extents from the labelling stage) have an IoU of at least
        ``merge_min_iou`` (or one is a fragment inside the other: ``fragment_min_contained`` of
        its box inside, at most ``fragment_max_surfel_ratio`` of the other's surfels) and whose
        classes are compatible
        (``association``). The older (smaller) id survives and takes the other's class evidence,
        confirmations and views. Returns {removed id: surviving id} (the caller relabels the
        surfels of removed ids). Pairs are taken by decreasing overlap, so chains resolve."""
        cfg = self.config
        if cfg.merge_min_iou > 1:
            return {}
        ts = [t for t in self.targets if t.extent is not None and t.center_w is not None and t.geometry_from_surfels]
        if len(ts) < 2:
            return {}
        c = np.array([t.center_w if t.merge_center_w is None else t.merge_center_w for t in ts])
        # 5 mm of padding: a flat object (a book) has a 3D box of (almost) zero volume
        e = np.maximum(np.array([t.extent if t.merge_extent is None else t.merge_extent for t in ts]), 0.01)
        lo, hi = c - e / 2, c + e / 2
        inter = np.clip(np.minimum(hi[:, None], hi[None]) - np.maximum(lo[:, None], lo[None]), 0, None).prod(axis=2)
        vol = e.prod(axis=1)
        overlap = inter / (vol[:, None] + vol[None] - inter)
        # fragments: most of the smaller box inside the other, few surfels relative to it
        n = np.array([max(t.n_surfels, 1) for t in ts], dtype=np.float64)
        small_in = inter / np.minimum(vol[:, None], vol[None])
        ratio = np.minimum(n[:, None], n[None]) / np.maximum(n[:, None], n[None])
        fragment = (small_in >= cfg.fragment_min_contained) & (ratio <= cfg.fragment_max_surfel_ratio)
        pieces = overlapping_pieces(lo, hi, inter, small_in, cfg.piece_max_growth, cfg.fragment_min_contained)
        exclusive = self._never_together(ts) & (small_in >= cfg.exclusive_min_contained) & (inter > 0)
        ok = ((overlap >= cfg.merge_min_iou) | fragment | pieces | exclusive) & self.groups.matrix([t.class_name for t in ts], [t.class_name for t in ts])
        ok &= np.triu(np.ones_like(ok), 1).astype(bool)
        overlap = np.maximum(overlap, np.where(fragment | pieces | exclusive, small_in, 0.0))
        merged: dict[int, int] = {}
        pi, pj = np.nonzero(ok)
        by_overlap = np.argsort(-overlap[pi, pj], kind="stable")
        for i, j in zip(pi[by_overlap], pj[by_overlap]):
            ta, tb = ts[i], ts[j]
            if ta.id in merged or tb.id in merged:
                continue
            keep, gone = (ta, tb) if ta.id < tb.id else (tb, ta)
            self._absorb(keep, gone)
            merged[gone.id] = keep.id
            del self._targets[gone.id]
            self.totals.merged += 1
            self.totals.log(self._frame, gone.id, f"merged into {keep.id}")
        return merged

    def _never_together(self, ts: list[Target]) -> np.ndarray:
        """(N, N) bool for ``merge_exclusive``: targets i and j were each confirmed by CNN boxes
        but rarely both in one processed frame (in at most ``exclusive_max_together`` of the frames
        of the less often boxed one); all False when the rule is off."""
        n = len(ts)
        if not self.config.merge_exclusive:
            return np.zeros((n, n), dtype=bool)
        row = {t.id: k for k, t in enumerate(ts)}
        together = np.zeros((n, n))
        for k, t in enumerate(ts):
            for j, c in t.together:
                if j in row:
                    together[k, row[j]] = c
        # frames with a CNN box: its creating box and its confirmations
        boxes = np.array([t.n_confirmations + 1 if t.last_confirmed >= 0 else 0 for t in ts], dtype=np.float64)
        fewer = np.minimum(boxes[:, None], boxes[None])
        rare = np.maximum(together, together.T) <= self.config.exclusive_max_together * fewer
        return rare & (fewer > 0) & ~np.eye(n, dtype=bool)

    def _absorb(self, keep: Target, gone: Target) -> None:
        """``keep`` takes ``gone``'s evidence and counts (one object seen as two targets)."""
        rule = self.config.class_fusion
        a = keep.class_evidence if keep.class_evidence is not None else new_class_evidence(rule)
        b = gone.class_evidence if gone.class_evidence is not None else new_class_evidence(rule)
        keep.class_evidence = merge_class_evidence(a, b, rule)
        mode = class_mode(keep.class_evidence, keep.class_id)
        if mode >= 0:
            keep.class_id, keep.class_name = mode, class_name(mode)
        # both were judged in (mostly) the same views: the object was seen when either was
        keep.seen_rate = max(keep.seen_rate, gone.seen_rate)
        keep.n_views = max(keep.n_views, gone.n_views)
        keep.n_confirmations += gone.n_confirmations + 1  # gone's creating detection confirms keep
        keep.last_confirmed = max(keep.last_confirmed, gone.last_confirmed)
        keep.score = max(keep.score, gone.score)
        keep.first_seen = min(keep.first_seen, gone.first_seen)
        keep.together = [p for p in _add_counts(keep.together, gone.together) if p[0] not in (keep.id, gone.id)]

    def _commit_geometry(self, boxes: list[Box], targets: list[Target], anchors: BoxAnchors, cut: np.ndarray,
                         T_wc: np.ndarray, frame_index: int) -> None:
        """Boxes and world centres of the in-view targets. A CNN-confirmed box refreshes its target's
        centre (running mean of back-projected box centres, newest weight >= 1/(center_max_weight+1)).
        A box cut by the image border has a biased centre and a shrunken size: it leaves the target's
        full box and centre alone (so its projection stays right when it re-enters)."""
        if not boxes:
            return
        cfg = self.config
        centers = self._centers(targets)
        has_c = np.isfinite(centers).all(axis=1)
        observed = np.array([b.observed for b in boxes])
        surfel = np.array([t.geometry_from_surfels for t in targets])
        keep_old = cut & has_c  # these keep box and centre
        upd = observed & anchors.valid & ~surfel & ~keep_old
        n = np.minimum(np.array([t.n_center_obs for t in targets]), cfg.center_max_weight)[:, None]
        mean = np.where(has_c[:, None], (n * np.nan_to_num(centers) + anchors.centers_w) / (n + 1), anchors.centers_w)
        new_c = np.where(upd[:, None], mean, centers)
        has_new = np.isfinite(new_c).all(axis=1)
        z_c = world_to_camera(T_wc, np.nan_to_num(new_c))[:, 2]
        for i, (b, t) in enumerate(zip(boxes, targets)):
            t.last_seen = frame_index
            if keep_old[i]:
                continue
            t.box = b
            if upd[i]:
                t.center_w = new_c[i].copy()
                t.n_center_obs += 1
            # depth of the (averaged) centre, so the box size and the centre stay consistent
            if has_new[i]:
                t.box_depth = float(z_c[i])
            elif anchors.valid[i]:
                t.box_depth = float(anchors.z[i])

    def _anchor_prediction(self, boxes: list[Box], targets: list[Target], anchors: BoxAnchors, cut: np.ndarray,
                           T_wc: np.ndarray, frame_index: int) -> _PendingPrediction:
        """Step (5), first half: Map_slam^{k+1} anchored in 3D (eq. 10-12) from the in-view boxes.

        A box cut by the image border is anchored at its target's world centre with the target's
        full box size instead (its own centre pixel is not the object's centre)."""
        cfg = self.config
        idx = [i for i in np.flatnonzero(cut) if targets[i].center_w is not None and np.isfinite(targets[i].box_depth)]
        if idx:
            c = np.array([targets[i].center_w for i in idx])
            z = world_to_camera(T_wc, c)[:, 2]
            size = np.array([[targets[i].box.width, targets[i].box.height] for i in idx])
            bz = np.array([targets[i].box_depth for i in idx])
            ok = z > cfg.min_depth_m
            idx_ok = np.asarray(idx)[ok]
            anchors.centers_w[idx_ok] = c[ok]
            anchors.z[idx_ok] = z[ok]
            anchors.size_px[idx_ok] = size[ok] * (bz[ok] / z[ok])[:, None]
            anchors.valid[idx_ok] = True
        return _PendingPrediction(list(boxes), anchors, frame_index)

    @staticmethod
    def _centers(targets: list[Target]) -> np.ndarray:
        """(N, 3) world centres of targets, nan rows where none."""
        return np.array([t.center_w if t.center_w is not None else (np.nan,) * 3 for t in targets],
                        dtype=np.float64).reshape(-1, 3)

    def _cut_by_border(self, boxes: list[Box], intr: Intrinsics) -> np.ndarray:
        """(N,) bool: the box touches the image border (within ``border_margin_px``)."""
        if not boxes:
            return np.zeros(0, dtype=bool)
        xywh = boxes_xywh(boxes)
        m = self.config.border_margin_px
        return ((xywh[:, 0] <= m) | (xywh[:, 1] <= m) | (xywh[:, 0] + xywh[:, 2] >= intr.width - m)
                | (xywh[:, 1] + xywh[:, 3] >= intr.height - m))

    @staticmethod
    def _check_inputs(depth: np.ndarray, T_wc: np.ndarray, intr: Intrinsics) -> None:
        if not isinstance(depth, np.ndarray) or depth.ndim != 2:
            raise ValueError(f"GlobalTargetMap.update: depth must be an HxW array of metres, got {getattr(depth, 'shape', type(depth))}")
        if depth.shape != (intr.height, intr.width):
            raise ValueError(f"GlobalTargetMap.update: depth is {depth.shape[1]}x{depth.shape[0]} but intrinsics are {intr.width}x{intr.height}")
        T = np.asarray(T_wc)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise ValueError(f"GlobalTargetMap.update: T_wc must be a finite 4x4 camera-to-world matrix, got shape {T.shape}")


def _add_counts(a: list, b: list) -> list:
    """Two [[id, count], ...] lists added up, sorted by id."""
    out: dict[int, int] = {}
    for i, c in list(a) + list(b):
        out[int(i)] = out.get(int(i), 0) + int(c)
    return [[i, out[i]] for i in sorted(out)]


def _finite3(v, what: str, non_negative: bool = False) -> np.ndarray:
    """``v`` as a (3,) float64 array; ValueError unless 3 finite (non-negative) numbers."""
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.isfinite(a).all() or (non_negative and (a < 0).any()):
        kind = "non-negative numbers (metres)" if non_negative else "finite numbers"
        raise ValueError(f"set_geometry: {what} must be 3 {kind}, got {v!r}")
    return a


# ---------------------------------------------------------------------- checkpoint state
# Explicit, JSON-safe state (numbers, strings, lists, numpy arrays): a checkpoint stores it
# without pickling and validates it field by field when it is read back.

def box_state(b: Box) -> dict:
    """A Box as a JSON-safe dict (checkpoints)."""
    return {f.name: getattr(b, f.name) for f in fields(Box)}


def box_from_state(d: dict) -> Box:
    """The Box of :func:`box_state`."""
    return Box(**{f.name: d[f.name] for f in fields(Box)})


def _vec_or_none(v) -> np.ndarray | None:
    return None if v is None else np.asarray(v, dtype=np.float64).reshape(3)


def target_map_state(tm: GlobalTargetMap) -> dict:
    """The state of ``tm`` between two updates (targets, id counter, pending prediction, output rule)."""
    targets = []
    for t in tm.targets:
        d = {f.name: getattr(t, f.name) for f in fields(Target)}
        d["box"] = box_state(t.box)
        targets.append(d)
    pending = None
    if tm._pending is not None:
        p = tm._pending
        pending = {"boxes": [box_state(b) for b in p.boxes], "frame_index": int(p.frame_index),
                   "anchors": {f.name: np.asarray(getattr(p.anchors, f.name)) for f in fields(BoxAnchors)}}
    return {"targets": targets, "next_id": int(tm._next_id), "pending": pending,
            "initialised": bool(tm._initialised), "processed": [int(i) for i in tm._processed]}


def load_target_map_state(tm: GlobalTargetMap, state: dict) -> None:
    """Restore :func:`target_map_state` into ``tm``; raises ValueError/KeyError/TypeError on a malformed state."""
    targets: dict[int, Target] = {}
    # The merge box and the together counts came after the first checkpoints: older ones lack them.
    added_later = {"merge_center_w": None, "merge_extent": None, "together": []}
    for d in state["targets"]:
        d = {**added_later, **d}
        kw = {f.name: d[f.name] for f in fields(Target)}
        kw["box"] = box_from_state(d["box"])
        kw["together"] = [[int(i), int(c)] for i, c in d["together"]]
        for k in ("center_w", "extent", "merge_center_w", "merge_extent"):
            kw[k] = _vec_or_none(d[k])
        t = Target(**kw)
        targets[int(t.id)] = t
    pending = None
    if state["pending"] is not None:
        p = state["pending"]
        a = p["anchors"]
        anchors = BoxAnchors(**{f.name: np.asarray(a[f.name]) for f in fields(BoxAnchors)})
        boxes = [box_from_state(b) for b in p["boxes"]]
        if len(anchors.valid) != len(boxes):
            raise ValueError(f"target map state: {len(boxes)} pending boxes but {len(anchors.valid)} anchors")
        pending = _PendingPrediction(boxes, anchors, int(p["frame_index"]))
    tm._targets = targets
    tm._next_id = int(state["next_id"])
    tm._pending = pending
    tm._initialised = bool(state["initialised"])
    tm._processed = [int(i) for i in state["processed"]]
