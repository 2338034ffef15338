"""The ObjectFusion pipeline (the paper's Fig. 2), one frame at a time.

Per frame: SLAM step (track + fuse). Frames selected by
:mod:`objectfusion.semantic_stage.frame_selection` (keyframes, or every n-th frame) go to the
semantic stage (:mod:`objectfusion.semantic_stage.worker`) with a render snapshot of the map at
their pose (:mod:`objectfusion.semantic_stage.render_snapshot`): the detector runs, its boxes are fused with the target maps using the pose and depth of the frame it
was computed on (Algorithms 1-2), and the labeller picks the surfels of the snapshot each box
labels (Algorithms 3-4), inline or on a worker thread. Each finished result is applied on the
loop's thread at a frame boundary: the observations are fused into the surfels' labels (eq.
16-18), and the snapshot's index maps give that frame's class and instance masks, by the paper's
two strategies: "global" (the whole map) and "active" (the active area only).

The pipeline is a thin loop: each stage is one object with its own config, and the stages do not
call each other. Every stage's time per frame goes into ``timings``.
"""

from __future__ import annotations

import time
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from detection.scheduling import DetectionScheduler
from detection.tiling import find_tiled
from detection.types import Detection
from detection.vocabulary import class_name
from surfels.camera import Intrinsics, RGBDFrame
from surfels.slam import FrameResult, SurfelSLAM

from objectfusion.config import RunConfig, slam_config
from objectfusion.dynamic.class_prior import ClassPriorMasker
from objectfusion.dynamic.paths import DynamicTracks
from objectfusion.dynamic.labelling_view import hide_dynamic_pixels, over_moving_pixels, paint_dynamic_objects
from objectfusion.image_scale import scale_boxes, upsample_nearest
from objectfusion.labelling.labeller import SemanticLabeller, map_target_geometries
from objectfusion.labelling.map_channels import ensure_label_channels, label_state, surfel_positions
from objectfusion.labelling.visibility import (labelled_instances, relabel_instances, rendered_instance_image,
                                               rendered_target_fractions)
from objectfusion.labelling.segmentation import segment_render
from objectfusion.semantic_stage.frame_selection import FrameSelector
from objectfusion.thread_priority import priority_lowering
from objectfusion.labelling.surfel_ids import SurfelIds
from objectfusion.semantic_stage.render_snapshot import LabelFollowUp, take_view
from objectfusion.semantic_stage.worker import SemanticJob, SemanticResult, SemanticWorker
from objectfusion.targets.boxes import Box
from objectfusion.targets.listing import is_listed, min_listed_surfels
from objectfusion.targets.map_deformation import apply_map_deformation
from objectfusion.targets.target_map import (GlobalTargetMap, box_from_state, box_state, load_target_map_state,
                                             target_map_state)

_WORKER_COUNTERS = ("submitted", "dropped_busy")


def _core_box(g) -> tuple[np.ndarray, np.ndarray]:
    """(centre (3,), extent (3,)) world metres of a TargetGeometry's trimmed box."""
    return 0.5 * (g.core_min + g.core_max), g.core_max - g.core_min


@dataclass
class ProcessedFrame:
    """The result of one frame that went through detection, target fusion and labelling.

    index/timestamp/source_index identify the frame the detector saw; raw: the detector's boxes
    (after the class filter); fused: the fused detections with target ids; masks: class masks
    (HxW uint8, class id + 1) and instance masks (HxW int32 target id) per strategy; dynamic: the
    moving targets (people, pets, ...) with their box and world position.
    """

    index: int
    timestamp: float
    source_index: int
    raw: list[Detection]
    fused: list[Box]
    class_masks: dict[str, np.ndarray] = field(default_factory=dict)
    instance_masks: dict[str, np.ndarray] = field(default_factory=dict)
    # dynamic-class targets of this frame (objectfusion.dynamic.paths.DynamicTracks.update records)
    dynamic: list[dict] = field(default_factory=list)
    color: Optional[np.ndarray] = None  # the frame's HxWx3 RGB image (for thumbnails)


class _TimestampIdentity:
    """Makes a replay/simulated detector look frames up by timestamp, when the run reads a subset
    (start/stride) and the pipeline's frame indices are not the dataset's."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.name = getattr(inner, "name", "detector")
        self.classes = getattr(inner, "classes", ())

    def detect(self, rgb, frame_index=None, timestamp=None):
        return self.inner.detect(rgb, frame_index=None, timestamp=timestamp)


class ObjectFusionPipeline:
    """SLAM + detection + target maps + semantic labelling, frame by frame.

    detector: any ``detection`` detector, or None for geometry only (SLAM, no labels).
    segmentation_strategies: which masks to produce per processed frame ("global", "active").
    """

    def __init__(self, config: RunConfig, intrinsics: Intrinsics, detector=None,
                 segmentation_strategies: tuple[str, ...] = ("global", "active"), by_timestamp: bool = False) -> None:
        self.config = config
        self.intrinsics = intrinsics
        self.slam = SurfelSLAM(slam_config(config), intrinsics)
        self.scheduler: Optional[DetectionScheduler] = None
        self.targets = GlobalTargetMap(config.targets)
        self.selector: Optional[FrameSelector] = None
        self.worker: Optional[SemanticWorker] = None
        # Stable surfel ids for snapshots used after the map changed (asynchronous mode only).
        self.surfel_ids: Optional[SurfelIds] = None
        if detector is not None:
            d = config.detection
            # Selection and threading are the semantic worker's; the scheduler filters and tags.
            self.scheduler = DetectionScheduler(_TimestampIdentity(detector) if by_timestamp else detector,
                                                every_n=1, asynchronous=False, allow=d.allow, deny=d.deny)
            self.selector = FrameSelector(d, intrinsics)
            self.worker = SemanticWorker(self.scheduler, self.targets, intrinsics, d.asynchronous,
                                         follow_up=self._observe,
                                         on_start=priority_lowering(config.runtime.semantic_nice))
            self.surfel_ids = SurfelIds() if d.asynchronous else None
        self.labeller = SemanticLabeller(config.labelling)
        # Pixels of detected people, pets, ... are left out of tracking and fusion (issue 12).
        self.class_prior = ClassPriorMasker(config.dynamic)
        self.dynamic_tracks = DynamicTracks(config.dynamic)
        self.strategies = segmentation_strategies
        self.timings: dict[str, list[float]] = defaultdict(list)
        self.tracking_failures: list[tuple[int, str]] = []
        self._target_scores: dict[int, float] = {}
        if detector is not None:
            ensure_label_channels(self.slam.map, config.labelling.top_k)

    # ------------------------------------------------------------------------------------------

    def step(self, frame: RGBDFrame) -> tuple[FrameResult, list[ProcessedFrame]]:
        """Process one frame; returns the SLAM result and the frames whose detections finished now."""
        t0 = time.perf_counter()
        prior = self.class_prior.mask(frame.depth, frame.index) if self.scheduler is not None else None
        prior_ms = (time.perf_counter() - t0) * 1e3
        t0 = time.perf_counter()
        result = self.slam.step(frame, dynamic_mask=prior)
        # A loop closure deformed the map: targets' 3D anchors move with their surfels.
        for deformation in self.slam.pop_deformations():
            labelled = self.slam.map.has_channel("label_instance")
            apply_map_deformation(self.targets, deformation, label_state(self.slam.map).instance if labelled else None)
        self.timings["slam_ms"].append((time.perf_counter() - t0) * 1e3)
        for key, value in result.stats.items():
            if key.startswith("ms_"):
                self.timings[f"slam.{key[3:]}_ms"].append(float(value))
        # Cost of the dynamic-scene handling: the class-prior mask plus the engine's motion mask
        # and re-solve (also inside slam_ms).
        self.timings["dynamic_ms"].append(prior_ms + float(result.stats.get("ms_dynamic", 0.0)))
        if not result.tracking_ok:
            self.tracking_failures.append((frame.index, result.reason))
        if self.worker is None:
            return result, []
        # Results that finished since the last frame are applied first, at this frame boundary,
        # so the target map is the worker's only while a job is in flight. Idle is read before
        # polling: the worker stores its result before it turns idle, so an idle worker's result is
        # in this poll, and a new job never starts while an earlier one is still to be applied.
        idle = not self.worker.busy
        done = [self._fuse(r) for r in self.worker.poll()]
        # Detections only for frames with a trusted pose: their boxes are anchored through it.
        if result.tracking_ok and idle and self.selector.is_due(frame.index, result.pose, frame.depth):
            t1 = time.perf_counter()
            view, index_rows = take_view(self.slam, result.pose, any(s != "global" for s in self.strategies),
                                         self.surfel_ids)
            fractions, instances = self._rendered_targets(index_rows)
            job = SemanticJob(frame.index, float(frame.timestamp), int(frame.extras.get("source_index", frame.index)),
                              frame.color, frame.depth, result.pose.copy(), fractions,
                              rendered_instances=instances, view=view,
                              dynamic_mask=None if self.slam.dynamic_mask is None else self.slam.dynamic_mask.copy())
            if self.worker.submit(job):
                self.selector.accept(frame.index, result.pose)
            self.timings["detect_submit_ms"].append((time.perf_counter() - t1) * 1e3)
            if not self.worker.asynchronous:
                done += [self._fuse(r) for r in self.worker.poll()]
        return result, done

    def finish(self) -> list[ProcessedFrame]:
        """Wait for the semantic job in flight and apply it; stop the worker."""
        if self.worker is None:
            return []
        done = [self._fuse(r) for r in self.worker.drain()]
        self.worker.close()
        return done

    # ------------------------------------------------------------------------------------------

    def _rendered_targets(self, index_rows) -> tuple[dict, np.ndarray | None]:
        """What the render of the map at the job's pose (``index_rows``: its index map, rows of the
        map now) shows of the targets, from one pass over the labelled surfels: per target the
        fraction of its labelled surfels that are front-most there (which targets the frame should
        show: the visibility confirmation), and the HxW target id of each pixel for the
        association through surfels (None when ``targets.surfel_match_min_share`` > 1). Taken on
        the loop's thread when the job is submitted, since the worker must not read the map while
        the loop changes it."""
        state = label_state(self.slam.map)
        min_p = self.config.segmentation.min_probability
        inst = labelled_instances(state, min_p)
        fractions = rendered_target_fractions(state, index_rows, min_p, instances=inst)
        if self.config.targets.surfel_match_min_share > 1:
            return fractions, None
        return fractions, rendered_instance_image(state, index_rows, min_p, instances=inst)

    def _observe(self, job: SemanticJob, fused: list[Box]) -> LabelFollowUp:
        """On the worker, after the target-map update: the moving targets' paths, and the label
        observations of the static boxes on the job's render snapshot (Algorithm 3). Moving
        targets are not labelled into the static map (their pixels are not in it: a box of
        theirs would label the static surfels behind them)."""
        dynamic = self.dynamic_tracks.update(fused, job.depth, job.pose, self.intrinsics, job.index, job.timestamp)
        # Boxes to the map's own resolution (the fusion resolution: one surfel per pixel there, so
        # the render has no holes and costs 4x less than at 640x480 when fusion halves the frames).
        scale = self.slam.fuse_intrinsics.width / self.intrinsics.width
        # Boxes lying over moving pixels label nothing: behind the masked object the map shows
        # the static surfaces it hides, which the box does not describe.
        share = self.config.dynamic.moving_box_share if self.config.dynamic.enabled else 0.0
        static_boxes = [b for b in fused if not self.dynamic_tracks.is_dynamic(b) and not over_moving_pixels(
            b, job.dynamic_mask, scale, self.config.dynamic.core_fraction, share)]
        obs = self.labeller.observe(hide_dynamic_pixels(job.view.index, job.dynamic_mask), job.view.vertex,
                                    scale_boxes(static_boxes, scale))
        return LabelFollowUp(dynamic, obs)

    def _fuse(self, res: SemanticResult) -> ProcessedFrame:
        """Apply a semantic result on the loop's thread: fuse its label observations into the
        map's surfels, update the targets' geometry, and segment its frame from its snapshot."""
        pending = res.job
        fused = res.fused
        follow: LabelFollowUp = res.follow_up
        view = pending.view
        self.timings["detector_ms"].append(res.detector_ms)
        self.timings["targets_ms"].append(res.targets_ms)
        self.timings["label_select_ms"].append(res.follow_up_ms)
        t1 = time.perf_counter()
        self.class_prior.update_boxes(fused, pending.index)
        for b in fused:
            self._target_scores[b.target_id] = b.score
        surfel_map = self.slam.map
        state = label_state(surfel_map)
        obs = follow.observations
        if obs is not None and view.ids is not None:  # stable ids to the rows they have now
            rows = view.rows(obs.rows, surfel_map)
            keep = rows >= 0
            obs = obs.select(keep)
            obs.rows = rows[keep]
        if obs is not None and len(obs.rows):
            self.labeller.apply(state, obs)
        positions = surfel_positions(surfel_map)
        # Targets take their 3D extent from all their labelled surfels, not just this view's.
        alive = {t.id for t in self.targets.targets}
        voxel, p_min = self._component_voxel(), self.config.segmentation.min_probability
        # the one-piece box for the merge test only, or for association (projection) too
        split = voxel is not None and not self.config.targets.geometry_component_in_association
        merge_boxes = {g.target_id: _core_box(g) for g in map_target_geometries(state, positions, p_min, component_voxel=voxel)} if split else {}
        for g in map_target_geometries(state, positions, p_min, component_voxel=None if split else voxel):
            if g.target_id in alive:
                # the trimmed box: stray surfels would swell the projected box and the merge test
                c, e = _core_box(g)
                self.targets.set_geometry(g.target_id, c, e, g.n_surfels, merge_box=merge_boxes.get(g.target_id) if split else None)
        # One object, one target: overlapping targets of compatible classes become one, and their
        # surfels carry the surviving id.
        merged = self.targets.merge_overlapping()
        if merged:
            relabel_instances(state, merged)
        t2 = time.perf_counter()
        self.timings["labelling_ms"].append((t2 - t1) * 1e3)
        out = ProcessedFrame(pending.index, pending.timestamp, pending.source_index, list(res.raw), fused,
                             dynamic=follow.dynamic, color=pending.color)
        size = (self.intrinsics.height, self.intrinsics.width)
        # the frame's moving objects are drawn over the static map's reprojection
        moving = [b for b in fused if self.dynamic_tracks.is_dynamic(b) and b.in_view and b.score >= self.config.dynamic.min_score]
        by_target = {r["target_id"]: r["path_id"] for r in follow.dynamic if r["path_id"] is not None}
        moving_ids = [by_target.get(int(b.target_id), int(b.target_id)) for b in moving]
        for strategy in self.strategies:
            index = view.rows(view.index if strategy == "global" else view.active, surfel_map)
            cls, inst = segment_render(index, state, self.config.segmentation)
            out.class_masks[strategy], out.instance_masks[strategy] = upsample_nearest(cls, size), upsample_nearest(inst, size)
            if moving:
                paint_dynamic_objects(out.class_masks[strategy], out.instance_masks[strategy], moving, pending.depth,
                                      self.config.dynamic, moving_ids)
        self.timings["segmentation_ms"].append((time.perf_counter() - t2) * 1e3)
        return out

    # ------------------------------------------------------------------------------------------

    def _component_voxel(self) -> float | None:
        """Voxel size (metres) of the connected-piece rule for target geometry; None when off."""
        v = float(self.config.targets.geometry_component_voxel)
        return v if v > 0 else None

    def _min_listed_surfels(self, target) -> int:
        """Surfels ``target`` needs to be listed in objects.json (small boxes need fewer)."""
        cfg = self.config.targets
        return min_listed_surfels(target.box.width, target.box.height,
                                  self.slam.fuse_intrinsics.width / self.intrinsics.width,
                                  cfg.min_object_surfels, cfg.min_object_fill, cfg.min_object_surfels_floor)

    def objects(self) -> list[dict]:
        """Per labelled object that is still a target: id, class (the mode of the target's fused
        class distribution), the distribution, score, seen rate, surfel count and 3D boxes (from
        its surfels in the whole map). Surfels of removed targets are not objects, nor targets
        with too few surfels (``min_object_surfels``) or seen in too few of their views
        (``list_min_seen_rate``)."""
        if self.scheduler is None:
            return []
        surfel_map = self.slam.map
        geos = map_target_geometries(label_state(surfel_map), surfel_positions(surfel_map),
                                     self.config.segmentation.min_probability,
                                     component_voxel=self._component_voxel())
        targets = {t.id: t for t in self.targets.targets}
        out = []
        for g in geos:
            t = targets.get(int(g.target_id))
            if t is None or not is_listed(g.n_surfels, self._min_listed_surfels(t), t.seen_rate,
                                          self.config.targets.list_min_seen_rate):
                continue
            cid = t.class_id if t.class_id >= 0 else g.class_id
            out.append({
                "id": int(g.target_id),
                "class_name": class_name(cid) if cid >= 0 else "unknown",
                "class_id": int(cid),
                "class_distribution": t.class_distribution(),
                "surfel_class": class_name(g.class_id) if g.class_id >= 0 else "unknown",
                "score": float(self._target_scores.get(g.target_id, 0.0)),
                "seen_rate": float(t.seen_rate),
                "n_views": int(t.n_views),
                "n_confirmations": int(t.n_confirmations),
                "n_surfels": int(g.n_surfels),
                "center": np.asarray(g.center_w).tolist(),
                "aabb_min": np.asarray(g.aabb_min).tolist(),
                "aabb_max": np.asarray(g.aabb_max).tolist(),
                "obb": {"center": np.asarray(g.obb_center).tolist(), "extent": np.asarray(g.obb_extent).tolist(),
                        "rotation": np.asarray(g.obb_rotation).tolist()},
            })
        return out

    def dynamic_objects(self) -> list[dict]:
        """objects.json entries of the moving targets (``dynamic: true``, their ``path``)."""
        return self.dynamic_tracks.records() if self.scheduler is not None else []

    @property
    def frames_in_flight(self) -> set[int]:
        """Indices of the frames handed to the semantic stage whose results are not applied yet."""
        return set() if self.worker is None else self.worker.in_flight()

    def flush(self) -> list[ProcessedFrame]:
        """Wait for the semantic job in flight and apply it, keeping the worker (a checkpoint needs
        a state with nothing in flight)."""
        if self.worker is None:
            return []
        return [self._fuse(r) for r in self.worker.drain()]

    def state_dict(self) -> dict:
        """Everything the pipeline carries between frames besides the surfel map: SLAM trajectory,
        target map, labeller RNG, frame selection, worker counters, class-prior boxes, dynamic
        paths, target scores, tracking failures, timings. Numpy arrays and plain JSON values only
        (see :mod:`objectfusion.run.checkpoint`). Call after :meth:`flush`: a job in flight cannot
        be saved."""
        if self.frames_in_flight:
            raise RuntimeError(f"ObjectFusionPipeline.state_dict: frames {sorted(self.frames_in_flight)} are in flight")
        semantic = None
        if self.worker is not None:
            last = self.selector.last
            semantic = {
                "worker": {k: int(getattr(self.worker, k)) for k in _WORKER_COUNTERS},
                "selector_last": None if last is None else {"index": int(last.index), "pose": np.asarray(last.pose)},
                "prior_boxes": [box_state(b) for b in self.class_prior.boxes],
                "prior_frame": int(self.class_prior.frame),
                "dynamic_tracks": self.dynamic_tracks.state_dict(),
                # where the detector's tiling schedule (detection.tiles_every) stands
                "tile_calls": int(getattr(find_tiled(self.scheduler.detector), "calls", 0)),
            }
        return {
            "slam": self.slam.state_dict(),
            "targets": target_map_state(self.targets),
            "labeller_rng": self.labeller.rng.bit_generator.state,
            "semantic": semantic,
            "target_scores": [[int(k), float(v)] for k, v in sorted(self._target_scores.items())],
            "tracking_failures": [[int(i), str(r)] for i, r in self.tracking_failures],
            "timings": {k: [float(x) for x in v] for k, v in self.timings.items()},
        }

    def load_state_dict(self, state: dict, surfel_map) -> None:
        """Restore :meth:`state_dict` and the map saved with it into this (freshly built) pipeline."""
        self.slam.load_state_dict(state["slam"], surfel_map)
        load_target_map_state(self.targets, state["targets"])
        rng = np.random.default_rng()
        rng.bit_generator.state = state["labeller_rng"]
        self.labeller.rng = rng
        semantic = state["semantic"]
        if (semantic is None) != (self.worker is None):
            raise ValueError("pipeline state: saved with a different detector setting (none vs a detector)")
        if semantic is not None:
            for k in _WORKER_COUNTERS:
                setattr(self.worker, k, int(semantic["worker"][k]))
            last = semantic["selector_last"]
            if last is not None:
                self.selector.accept(int(last["index"]), np.asarray(last["pose"], dtype=np.float64).reshape(4, 4))
            self.class_prior.update_boxes([box_from_state(b) for b in semantic["prior_boxes"]], int(semantic["prior_frame"]))
            self.dynamic_tracks.load_state_dict(semantic["dynamic_tracks"])
            tiled = find_tiled(self.scheduler.detector)
            if tiled is not None:
                tiled.calls = int(semantic.get("tile_calls", 0))
        self._target_scores = {int(k): float(v) for k, v in state["target_scores"]}
        self.tracking_failures = [(int(i), str(r)) for i, r in state["tracking_failures"]]
        self.timings = defaultdict(list, {str(k): [float(x) for x in v] for k, v in state["timings"].items()})

    def timing_summary(self) -> dict[str, float]:
        """Mean milliseconds per call of each stage."""
        return {k: float(np.mean(v)) for k, v in sorted(self.timings.items()) if v}
