"""The ObjectFusion pipeline (the paper's Fig. 2), one frame at a time.

Per frame: SLAM step (track + fuse). On scheduled frames the detector runs (inline or on a worker
thread); each finished detection batch is fused with the target maps using the pose and depth of
the frame it was computed on (Algorithms 1-2), and the fused boxes label the surfels of the map
(Algorithms 3-4, eq. 16-18). The labelled map is reprojected into that frame to give its class
and instance masks, by the paper's two strategies: "global" (the whole map) and "active" (the
active area only).

The pipeline is a thin loop: each stage is one object with its own config, and the stages do not
call each other. Every stage's time per frame goes into ``timings``.
"""

from __future__ import annotations

import time
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from detection.scheduling import DetectionBatch, DetectionScheduler
from detection.types import Detection
from detection.vocabulary import class_name
from surfels.camera import Intrinsics, RGBDFrame
from surfels.render import render_map
from surfels.slam import FrameResult, SurfelSLAM

from objectfusion.config import RunConfig, slam_config
from objectfusion.image_scale import scale_boxes, upsample_nearest
from objectfusion.labelling.labeller import SemanticLabeller, map_target_geometries
from objectfusion.labelling.map_channels import ensure_label_channels, label_state, surfel_positions
from objectfusion.labelling.segmentation import segment_render
from objectfusion.targets.boxes import Box
from objectfusion.targets.target_map import GlobalTargetMap, load_target_map_state, target_map_state

_SCHEDULER_COUNTERS = ("submitted", "selected", "run", "dropped_busy")


@dataclass
class ProcessedFrame:
    """The result of one frame that went through detection, target fusion and labelling.

    index/timestamp/source_index identify the frame the detector saw; raw: the detector's boxes
    (after the class filter); fused: the fused detections with target ids; masks: class masks
    (HxW uint8, class id + 1) and instance masks (HxW int32 target id) per strategy.
    """

    index: int
    timestamp: float
    source_index: int
    raw: list[Detection]
    fused: list[Box]
    class_masks: dict[str, np.ndarray] = field(default_factory=dict)
    instance_masks: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass
class _Pending:
    depth: np.ndarray
    pose: np.ndarray
    timestamp: float
    source_index: int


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
        if detector is not None:
            d = config.detection
            self.scheduler = DetectionScheduler(_TimestampIdentity(detector) if by_timestamp else detector,
                                                every_n=d.every_n, asynchronous=d.asynchronous, allow=d.allow, deny=d.deny)
        self.targets = GlobalTargetMap(config.targets)
        self.labeller = SemanticLabeller(config.labelling)
        self.strategies = segmentation_strategies
        self.timings: dict[str, list[float]] = defaultdict(list)
        self.tracking_failures: list[tuple[int, str]] = []
        self._pending: dict[int, _Pending] = {}
        self._target_scores: dict[int, float] = {}
        if detector is not None:
            ensure_label_channels(self.slam.map, config.labelling.top_k)

    # ------------------------------------------------------------------------------------------

    def step(self, frame: RGBDFrame) -> tuple[FrameResult, list[ProcessedFrame]]:
        """Process one frame; returns the SLAM result and the frames whose detections finished now."""
        t0 = time.perf_counter()
        result = self.slam.step(frame)
        self.timings["slam_ms"].append((time.perf_counter() - t0) * 1e3)
        for key, value in result.stats.items():
            if key.startswith("ms_"):
                self.timings[f"slam.{key[3:]}_ms"].append(float(value))
        if not result.tracking_ok:
            self.tracking_failures.append((frame.index, result.reason))
        if self.scheduler is None:
            return result, []
        # Detections only for frames with a trusted pose: their boxes are anchored through it.
        if result.tracking_ok and self.scheduler.is_selected(frame.index):
            self._pending[frame.index] = _Pending(frame.depth, result.pose.copy(), frame.timestamp,
                                                  int(frame.extras.get("source_index", frame.index)))
            t1 = time.perf_counter()
            ran = self.scheduler.submit(frame.index, frame.timestamp, frame.color)
            self.timings["detect_submit_ms"].append((time.perf_counter() - t1) * 1e3)
            if not ran:
                self._pending.pop(frame.index, None)
        return result, [self._fuse(batch) for batch in self.scheduler.poll()]

    def finish(self) -> list[ProcessedFrame]:
        """Wait for the detection in flight and process it; stop the worker."""
        if self.scheduler is None:
            return []
        done = [self._fuse(b) for b in self.scheduler.drain()]
        self.scheduler.close()
        return done

    # ------------------------------------------------------------------------------------------

    def _fuse(self, batch: DetectionBatch) -> ProcessedFrame:
        pending = self._pending.pop(batch.frame_index)
        self.timings["detector_ms"].append(batch.ms)
        t0 = time.perf_counter()
        fused = self.targets.update(batch.detections, pending.depth, pending.pose, self.intrinsics, batch.frame_index)
        t1 = time.perf_counter()
        self.timings["targets_ms"].append((t1 - t0) * 1e3)
        for b in fused:
            self._target_scores[b.target_id] = b.score
        # Label through a render of the whole map at the detection frame's pose (Algorithm 3), at
        # the map's own resolution (the fusion resolution: one surfel per pixel there, so the
        # render has no holes and costs 4x less than at 640x480 when fusion halves the frames).
        surfel_map = self.slam.map
        K_map = self.slam.fuse_intrinsics
        render = render_map(surfel_map, pending.pose, K_map, splat_max=self.slam.config.render.view_splat_max)
        state = label_state(surfel_map)
        positions = surfel_positions(surfel_map)
        self.labeller.update(state, positions, render.index, render.vertex, scale_boxes(fused, K_map.width / self.intrinsics.width))
        # Targets take their 3D extent from all their labelled surfels, not just this view's.
        alive = {t.id for t in self.targets.targets}
        for g in map_target_geometries(state, positions, self.config.segmentation.min_probability):
            if g.target_id in alive:
                self.targets.set_geometry(g.target_id, g.center_w, g.extent, g.n_surfels)
        t2 = time.perf_counter()
        self.timings["labelling_ms"].append((t2 - t1) * 1e3)
        out = ProcessedFrame(batch.frame_index, pending.timestamp, pending.source_index, list(batch.detections), fused)
        for strategy in self.strategies:
            if strategy == "global":
                index = render.index
            else:
                index = render_map(surfel_map, pending.pose, K_map, mask=self.slam.active_mask(),
                                   splat_max=self.slam.config.render.view_splat_max).index
            cls, inst = segment_render(index, state, self.config.segmentation)
            size = (self.intrinsics.height, self.intrinsics.width)
            out.class_masks[strategy], out.instance_masks[strategy] = upsample_nearest(cls, size), upsample_nearest(inst, size)
        self.timings["segmentation_ms"].append((time.perf_counter() - t2) * 1e3)
        return out

    # ------------------------------------------------------------------------------------------

    def objects(self) -> list[dict]:
        """Per labelled object: id, class, score, surfel count and 3D boxes, from the whole map."""
        if self.scheduler is None:
            return []
        surfel_map = self.slam.map
        geos = map_target_geometries(label_state(surfel_map), surfel_positions(surfel_map),
                                     self.config.segmentation.min_probability)
        out = []
        for g in geos:
            out.append({
                "id": int(g.target_id),
                "class_name": class_name(g.class_id) if g.class_id >= 0 else "unknown",
                "class_id": int(g.class_id),
                "score": float(self._target_scores.get(g.target_id, 0.0)),
                "n_surfels": int(g.n_surfels),
                "center": np.asarray(g.center_w).tolist(),
                "aabb_min": np.asarray(g.aabb_min).tolist(),
                "aabb_max": np.asarray(g.aabb_max).tolist(),
                "obb": {"center": np.asarray(g.obb_center).tolist(), "extent": np.asarray(g.obb_extent).tolist(),
                        "rotation": np.asarray(g.obb_rotation).tolist()},
            })
        return out

    @property
    def frames_in_flight(self) -> set[int]:
        """Indices of the frames submitted to the detector whose detections are not fused yet."""
        return set(self._pending)

    def flush(self) -> list[ProcessedFrame]:
        """Wait for the detection in flight and process it, keeping the worker (a checkpoint needs
        a state with nothing in flight)."""
        if self.scheduler is None:
            return []
        return [self._fuse(b) for b in self.scheduler.drain()]

    def state_dict(self) -> dict:
        """Everything the pipeline carries between frames besides the surfel map: SLAM trajectory,
        target map, labeller RNG, scheduler counters, target scores, tracking failures, timings.
        Numpy arrays and plain JSON values only (see :mod:`objectfusion.run.checkpoint`).
        Call after :meth:`flush`: a detection in flight cannot be saved."""
        if self._pending:
            raise RuntimeError(f"ObjectFusionPipeline.state_dict: detections of frames {sorted(self._pending)} are in flight")
        s = self.scheduler
        return {
            "slam": self.slam.state_dict(),
            "targets": target_map_state(self.targets),
            "labeller_rng": self.labeller.rng.bit_generator.state,
            "scheduler": None if s is None else {k: int(getattr(s, k)) for k in _SCHEDULER_COUNTERS},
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
        if (state["scheduler"] is None) != (self.scheduler is None):
            raise ValueError("pipeline state: saved with a different detector setting (none vs a detector)")
        if self.scheduler is not None:
            for k in _SCHEDULER_COUNTERS:
                setattr(self.scheduler, k, int(state["scheduler"][k]))
        self._target_scores = {int(k): float(v) for k, v in state["target_scores"]}
        self.tracking_failures = [(int(i), str(r)) for i, r in state["tracking_failures"]]
        self.timings = defaultdict(list, {str(k): [float(x) for x in v] for k, v in state["timings"].items()})

    def timing_summary(self) -> dict[str, float]:
        """Mean milliseconds per call of each stage."""
        return {k: float(np.mean(v)) for k, v in sorted(self.timings.items()) if v}
