"""SurfelSLAM: the per-frame loop of ElasticFusion (loop closure optional: ``config.loop_closure``).

For each frame::

    measurements = preprocess(depth, colour)              # vertex / normal / radius / confidence maps
    model = render(active map, previous pose)             # hole-free prediction (splatted)
    pose, ok = track(depth, colour, model, initial guess) # frame-to-model ICP + RGB
    ok = ok and trusted(tracker evidence)                 # surfels.tracking_quality
    if ok and loop closure is on: close loops             # surfels.loop_closure (inactive model, deformation graph)
    if ok: fuse(measurements, pose)                       # EF surfel fusion into the active map
    clean(map)                                            # unstable / free-space surfel removal
    if ok and the view is new: add a keyframe             # surfels.keyframes (ferns + ORB)

The first frame with depth is fused at the identity (or its ground-truth pose, per config). A frame
with too little valid depth, or whose pose is not trusted, is reported with ``tracking_ok=False``
and not fused; its pose is the tracker's initial guess (the trajectory keeps one entry per frame,
:attr:`SurfelSLAM.tracking_ok` says which were estimated). After ``quality.lost_after`` failures
in a row the system is *lost*: instead of tracking, every frame tries to relocalise
(:mod:`surfels.relocalisation`, verified against the map) and continues in the same map once one
candidate passes. :attr:`SurfelSLAM.events` records failures, lost intervals and relocalisations.

With ``pose_source="ground_truth"`` the tracker is bypassed and every frame is fused at its
``gt_pose`` (mapping with known poses, e.g. motion capture; a frame without gt_pose fails).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from functools import partial
from itertools import islice

import cv2
import numpy as np
import torch

from surfels.camera import Intrinsics, RGBDFrame
from surfels.config import SLAMConfig
from surfels.free_space import stable_free_space_mask
from surfels.fusion import SurfelFusion, clean_map
from surfels.map import SurfelMap
from surfels.motion_mask import MotionMasker
from surfels.preprocess import MeasurementBuilder, downsample_frame, fusion_intrinsics, fusion_levels
from surfels.pyramid import level_intrinsics
from surfels.records import MapRender
from surfels.render import render_map
from surfels.tracking import color_time_motion
from surfels.tracking_quality import TrackingEvents, TrackingMonitor, assess_tracking


@dataclass
class FrameResult:
    """Outcome of one :meth:`SurfelSLAM.step`.

    pose: 4x4 float64 T_wc of the frame (camera-to-world, metres); the initial guess when not ok.
    tracking_ok: whether the pose was trusted and the frame fused.
    reason: "" when ok, else why not ("no depth", "no ground-truth pose", or the tracker's reason).
    stats: per-stage milliseconds (``ms_preprocess``, ``ms_render``, ``ms_track``, ``ms_fuse``,
        ``ms_clean``, ``ms_total``), ``surfels``, ``active``, ``fused``, ``new``, ``removed``, and
        the tracker's statistics prefixed ``track_``.
    render: the model prediction the frame was tracked against (None for the first frame or
        ground-truth poses); at the tracker's finest level's resolution when
        ``render.track_at_finest_level`` is set (its ``intrinsics`` say which).
    """

    pose: np.ndarray
    tracking_ok: bool
    reason: str = ""
    stats: dict = field(default_factory=dict)
    render: MapRender | None = None


class SurfelSLAM:
    """Dense RGB-D surfel SLAM (ElasticFusion-style tracking and fusion; local and global loop
    closure when ``config.loop_closure.enabled``).

    config: :class:`surfels.config.SLAMConfig`. intrinsics: the camera of every frame.
    """

    def __init__(self, config: SLAMConfig, intrinsics: Intrinsics) -> None:
        self.config = config
        self.intrinsics = intrinsics
        dev = torch.device(config.device)
        if dev.type == "cuda" and not torch.cuda.is_available():
            raise RuntimeError(f"SLAMConfig.device is {config.device!r} but CUDA is not available")
        self.device = dev
        self.map = SurfelMap(config.map.initial_capacity, dev, config.map.growth_factor)
        self._fuse_levels = fusion_levels(intrinsics.width, config.fusion.max_fuse_width)
        self.fuse_intrinsics = fusion_intrinsics(intrinsics, self._fuse_levels)
        self._measure = MeasurementBuilder(self.fuse_intrinsics, config.fusion, dev)
        self._fusion = SurfelFusion(self.fuse_intrinsics, config.fusion, config.map, dev)
        self._tracker = None
        if config.pose_source == "tracking":
            from surfels.tracking import FrameToModelTracker

            self._tracker = FrameToModelTracker(intrinsics, config.tracking)
        # Local and global loop closure (surfels.loop_closure), tried after each tracked frame.
        self._closer = None
        if config.pose_source == "tracking" and config.loop_closure.enabled:
            from surfels.loop_closure import LoopCloser

            self._closer = LoopCloser(config.loop_closure)
        # The tracker takes the frame fusion already downsampled when it tracks no finer than that
        # (saves its own 640x480 -> 320x240 step); otherwise it gets the full-resolution frame.
        self._track_level = 0
        if self._tracker is not None and 0 < self._fuse_levels <= self._tracker.config.finest_level:
            K_l = level_intrinsics(intrinsics, self._fuse_levels + 1)[-1]
            if (K_l.width, K_l.height) == (self.fuse_intrinsics.width, self.fuse_intrinsics.height):
                self._track_level = self._fuse_levels
        self._timestamps: list[float] = []
        self._poses: list[np.ndarray] = []
        self._ok: list[bool] = []
        self._good_poses: list[np.ndarray] = []  # poses of fused frames, for the motion model
        self._frame = -1  # counter of frames stepped (the map's time unit)
        self._initialised = False
        # Moving-object pixels (issue 12), at the fusion resolution.
        self._masker = MotionMasker(self.fuse_intrinsics, config.motion_mask) if config.motion_mask.enabled else None
        self._retracker = None  # the re-solve's schedule (finest levels only), built when first needed
        self.dynamic_mask: np.ndarray | None = None
        """HxW bool at the fusion resolution: the last stepped frame's pixels left out of tracking and fusion."""
        self._monitor = TrackingMonitor(config.quality)
        self._last_good_step = -1  # step counter of the last fused frame
        self.keyframes = None
        if self._tracker is not None and config.keyframes.enabled:
            from surfels.keyframes import KeyframeDatabase

            self.keyframes = KeyframeDatabase(intrinsics, config.keyframes)

    # ------------------------------------------------------------------------------------------

    def active_mask(self) -> torch.Tensor:
        """(N,) bool: surfels in the active area (updated within ``map.active_window`` frames)."""
        return self.map.active_mask(self._frame, self.config.map.active_window)

    def render_active(self, T_wc: np.ndarray, intrinsics: Intrinsics | None = None) -> MapRender:
        """The active map rendered from ``T_wc`` as the tracker sees it (splatted, stable first).

        intrinsics: the render camera; None = the frames' own (full resolution).
        """
        rc = self.config.render
        thr = self.config.map.confidence_threshold if rc.stable_first else None
        K = self.intrinsics if intrinsics is None else intrinsics
        return render_map(self.map, T_wc, K, mask=self.active_mask(), splat_max=rc.splat_max, stable_confidence=thr)

    def _tracking_render_intrinsics(self) -> Intrinsics:
        """The camera of the model prediction: the tracker's finest level's when
        ``render.track_at_finest_level`` is set (nothing finer is ever read), else full resolution."""
        if self.config.render.track_at_finest_level:
            return self._tracker.render_intrinsics()
        return self.intrinsics

    def _prior_mask(self, mask: np.ndarray | None, shape: tuple[int, int]) -> np.ndarray | None:
        """A caller's dynamic mask at the fusion resolution (any pixel of a block counts), or None."""
        if mask is None:
            return None
        m = np.asarray(mask, dtype=bool)
        if m.shape == shape:
            return m
        if m.shape != (self.intrinsics.height, self.intrinsics.width):
            raise ValueError(f"SurfelSLAM.step: dynamic_mask is {m.shape[1]}x{m.shape[0]}; expected the frame's "
                             f"{self.intrinsics.width}x{self.intrinsics.height} or the fusion resolution {shape[1]}x{shape[0]}")
        f = 2**self._fuse_levels
        h, w = shape
        return m[: h * f, : w * f].reshape(h, f, w, f).any(axis=(1, 3))

    def _initial_guess(self) -> np.ndarray:
        from surfels.tracking import predict_initial_pose

        return predict_initial_pose(self._good_poses[-2:], self.config.tracking.init)

    def _track(self, frame: RGBDFrame, depth_f: np.ndarray, color_f: np.ndarray, render: MapRender, T_init: np.ndarray,
               exclude: np.ndarray | None, tracker=None):
        """One tracking solve; ``exclude`` (HxW bool at the fusion resolution, or None): pixels
        left out (their depth is treated as missing). tracker: None = the SLAM's own."""
        tracker = self._tracker if tracker is None else tracker
        T_dc = self._color_motion(frame)
        if self._track_level:
            d = depth_f if exclude is None else np.where(exclude, 0.0, depth_f).astype(np.float32)
            return tracker.track(d, color_f, render, T_init, level=self._track_level, color_motion=T_dc)
        d = frame.depth
        if exclude is not None:
            f = 2**self._fuse_levels
            big = np.repeat(np.repeat(exclude, f, axis=0), f, axis=1)
            full = np.zeros(d.shape, bool)
            full[: big.shape[0], : big.shape[1]] = big[: d.shape[0], : d.shape[1]]
            d = np.where(full, 0.0, d).astype(np.float32)
        return tracker.track(d, frame.color, render, T_init, color_motion=T_dc)

    def _color_motion(self, frame: RGBDFrame) -> np.ndarray | None:
        """The camera at the frame's colour instant in its frame at the depth instant (4x4), from
        the frame's own image stamps and the motion model; None where they coincide or are not
        known (``tracking.color_time_compensation``, surfels.tracking.color_time_motion)."""
        t_c, t_d = frame.extras.get("color_timestamp"), frame.extras.get("depth_timestamp")
        if not self.config.tracking.color_time_compensation or t_c is None or t_d is None or len(self._good_poses) < 2:
            return None
        # The last two fused poses are the last two frames stepped with ok (in order).
        stamps = list(islice((t for t, ok in zip(reversed(self._timestamps), reversed(self._ok)) if ok), 2))[::-1]
        if len(stamps) < 2:
            return None
        return color_time_motion(self._good_poses[-2:], stamps, t_d, t_c)

    def _resolve(self, frame: RGBDFrame, depth_f: np.ndarray, color_f: np.ndarray, render: MapRender, init: np.ndarray,
                 first, exclude: np.ndarray):
        """Tracking solved again without the ``exclude`` pixels (the motion mask): from the first
        pass's pose (``first``, when it succeeded) on the finest ``motion_mask.resolve_levels``
        levels only, else the whole schedule from the motion model's ``init``. The jump
        statistics are measured from ``init`` either way (the trust tests read them)."""
        from surfels.tracking import FrameToModelTracker
        from surfels.trajectory import rotation_angle_deg

        n = self.config.motion_mask.resolve_levels
        if n <= 0 or not first.ok:
            return self._track(frame, depth_f, color_f, render, init, exclude)
        if self._retracker is None:
            tc = self._tracker.config  # the schedule for this camera's width
            its = tuple(k if lvl < tc.finest_level + n else 0 for lvl, k in enumerate(tc.iterations))
            self._retracker = FrameToModelTracker(self.intrinsics, replace(tc, iterations=its, rotation_prealign=False))
        res = self._track(frame, depth_f, color_f, render, np.asarray(first.T_wc, dtype=np.float64), exclude, self._retracker)
        if "translation_jump_m" in res.stats:
            delta = np.linalg.inv(init) @ np.asarray(res.stats.get("T_wc_estimate", res.T_wc), dtype=np.float64)
            res.stats["translation_jump_m"] = float(np.linalg.norm(delta[:3, 3]))
            res.stats["rotation_jump_deg"] = rotation_angle_deg(delta[:3, :3])
        return res

    def _motion_mask(self, meas, pose: np.ndarray, render: MapRender, prior: np.ndarray | None) -> np.ndarray:
        """The motion mask of a frame tracked at ``pose`` against ``render`` (surfels.motion_mask)."""
        stable = None
        if render is not None:
            idx = render.index
            conf = self.map.confidence.index_select(0, idx.clamp(min=0).reshape(-1)).reshape(idx.shape)
            stable = ((idx >= 0) & (conf >= self.config.map.confidence_threshold)).cpu().numpy()
        z = torch.where(meas.has_depth, meas.vertex[..., 2], 0.0).cpu().numpy()
        return self._masker.update(z, meas.normal.cpu().numpy(), meas.valid.cpu().numpy(), pose,
                                   None if render is None else render.depth.cpu().numpy(), stable,
                                   None if render is None else render.T_wc,
                                   None if render is None else render.intrinsics, exclude=prior)

    def step(self, frame: RGBDFrame, dynamic_mask: np.ndarray | None = None) -> FrameResult:
        """Process one frame; returns its pose, whether it was tracked and fused, and statistics.

        dynamic_mask: optional HxW bool (the frame's size, or the fusion resolution) of pixels known
        to show moving objects (e.g. people found by a detector): they are left out of tracking and
        fusion, as are the pixels of the motion mask (``config.motion_mask``).
        """
        cfg = self.config
        t_start = time.perf_counter()
        self._frame += 1
        now = self._frame
        stats: dict = {}
        if frame.depth.shape != (self.intrinsics.height, self.intrinsics.width):
            raise ValueError(
                f"SurfelSLAM.step: frame {frame.index} depth is {frame.depth.shape[1]}x{frame.depth.shape[0]}, "
                f"intrinsics are {self.intrinsics.width}x{self.intrinsics.height}"
            )

        t = time.perf_counter()
        depth_f, color_f = downsample_frame(frame.depth, frame.color, self._fuse_levels)
        meas = self._measure.build(depth_f, color_f)
        stats["ms_preprocess"] = (time.perf_counter() - t) * 1e3
        # Counted at the frame's own resolution, so that min_depth_pixels means the same whatever
        # resolution fusion runs at.
        n_depth = int(meas.has_depth.sum()) * 4**self._fuse_levels
        stats["depth_pixels"] = n_depth

        pose: np.ndarray
        ok = True
        reason = ""
        render = None
        prior = self._prior_mask(dynamic_mask, meas.valid.shape)
        dyn = prior
        if n_depth < cfg.tracking.min_depth_pixels:
            ok, reason = False, "no depth"
            pose = self._good_poses[-1].copy() if self._good_poses else np.eye(4)
        elif cfg.pose_source == "ground_truth":
            if frame.gt_pose is None:
                ok, reason = False, "no ground-truth pose"
                pose = self._good_poses[-1].copy() if self._good_poses else np.eye(4)
            else:
                pose = np.asarray(frame.gt_pose, dtype=np.float64).copy()
        elif not self._initialised:
            use_gt = cfg.initial_pose == "ground_truth" and frame.gt_pose is not None
            pose = np.asarray(frame.gt_pose, dtype=np.float64).copy() if use_gt else np.eye(4)
            if self._masker is not None:
                self._motion_mask(meas, pose, None, prior)  # the first frame: motion evidence for the next
        elif self._monitor.lost:
            t = time.perf_counter()
            pose, ok, reason, render = self._relocalise(frame, depth_f, color_f, now, stats)
            stats["ms_relocalise"] = (time.perf_counter() - t) * 1e3
        else:
            t = time.perf_counter()
            render = self.render_active(self._good_poses[-1], self._tracking_render_intrinsics())
            stats["ms_render"] = (time.perf_counter() - t) * 1e3
            t = time.perf_counter()
            # First pass without the pixels known to move: the prior, and last frame's motion mask
            # grown by how far a moving object may have gone since.
            first = prior
            if self._masker is not None and self._masker.mask.any():
                r = cfg.motion_mask.track_grow_px
                grown = cv2.dilate(self._masker.mask.view(np.uint8), np.ones((2 * r + 1,) * 2, np.uint8)).view(bool)
                first = grown if first is None else (first | grown)
            init = self._initial_guess()
            res = self._track(frame, depth_f, color_f, render, init, first)
            stats["ms_track"] = (time.perf_counter() - t) * 1e3
            if self._masker is not None:
                # Motion mask at the first pass's pose (its initial guess when it failed); tracking
                # is solved again only when the mask flags pixels the first pass used (a static
                # scene pays for the mask alone).
                t = time.perf_counter()
                mask = self._motion_mask(meas, np.asarray(res.T_wc if res.ok else init, dtype=np.float64), render, prior)
                new = mask if first is None else (mask & ~first)
                stats["ms_dynamic"] = stats["ms_dynamic_mask"] = (time.perf_counter() - t) * 1e3
                stats["dynamic_pixels"] = int(mask.sum())
                if int(new.sum()) >= max(1, int(cfg.motion_mask.min_fraction * new.size)):
                    t = time.perf_counter()
                    excl = mask if prior is None else (mask | prior)
                    res2 = self._resolve(frame, depth_f, color_f, render, init, res, excl)
                    if res2.ok:
                        res = res2
                    stats["ms_dynamic"] += (time.perf_counter() - t) * 1e3
                    stats["dynamic_retracked"] = True
                dyn = mask if prior is None else (mask | prior)
            for k, v in res.stats.items():
                if isinstance(v, (int, float, bool, str)):
                    stats[f"track_{k}"] = v
            pose, ok, reason = np.asarray(res.T_wc, dtype=np.float64), bool(res.ok), res.reason
            if ok:
                # The tracker's own tests are loose; the trust decision reads all of its evidence.
                reason = assess_tracking(res.stats, cfg.quality, self._monitor.reference())
                if reason:
                    ok, pose = False, self._initial_guess()
                else:
                    self._monitor.record_evidence(res.stats)
            if not ok and self._monitor.recovering:
                # Just relocalised: the motion model has no velocity yet and the tracker's basin
                # is narrower than a frame's motion may be, so relocalise again at once.
                t = time.perf_counter()
                r_pose, r_ok, _, r_render = self._relocalise(frame, depth_f, color_f, now, stats)
                stats["ms_relocalise"] = (time.perf_counter() - t) * 1e3
                if r_ok:
                    pose, ok, reason, render = r_pose, True, "", r_render

        if ok and self._closer is not None and render is not None and "ms_relocalise" not in stats:
            pose = self._closer.after_tracking(self, frame, depth_f, color_f, pose, now, dyn, stats)
        stats["fused"] = stats["new"] = stats["removed"] = 0
        self.dynamic_mask = dyn
        if self._initialised and not ok:
            self._monitor.failed(frame.index, reason)
        if ok:
            t = time.perf_counter()
            active = self.active_mask()
            if cfg.pose_source == "ground_truth" and cfg.map.known_poses_fuse_whole_map:
                active = None  # known poses do not drift: revisited surface is fused, not duplicated
            if dyn is not None and dyn.any():
                keep = ~torch.from_numpy(dyn).to(meas.valid.device)
                meas = replace(meas, valid=meas.valid & keep, has_depth=meas.has_depth & keep)
            fstats = self._fusion.fuse(self.map, meas, pose, now, active)
            stats["ms_fuse"] = (time.perf_counter() - t) * 1e3
            stats["fused"], stats["new"] = fstats["fused"], fstats["new"]
            self._initialised = True
            self._monitor.succeeded(frame.index, relocalised="ms_relocalise" in stats)
            self._good_poses.append(pose)
            self._last_good_step = now
            if now % max(1, cfg.clean_every) == 0:
                t = time.perf_counter()
                extra = None
                if cfg.fusion.free_space_stable_frames > 0:
                    extra = stable_free_space_mask(self.map, self.fuse_intrinsics, meas, pose, now, cfg.fusion, cfg.map,
                                                   cfg.fusion.free_space_stable_frames, dyn)
                # A closure's pending displacements follow the removal's row map.
                closer = self._closer if self._closer is not None and self._closer.pending else None
                on_remap = None if closer is None else partial(closer.follow_map, self.map)
                stats["removed"] = clean_map(self.map, now, cfg.map, cfg.fusion, meas, fstats["index"], pose, extra,
                                             on_remap=on_remap)
                stats["ms_clean"] = (time.perf_counter() - t) * 1e3
            if self._closer is not None and self._closer.pending:
                self._closer.follow_map(self.map)  # rows fusion appended after the closure
            if self.keyframes is not None:
                t = time.perf_counter()
                code = self.keyframes.encode(frame.color, frame.depth)
                stats["keyframe"] = self.keyframes.wants(code)
                if stats["keyframe"]:
                    self.keyframes.add(frame.index, pose, frame.color, frame.depth, code)
                stats["ms_keyframe"] = (time.perf_counter() - t) * 1e3
        stats["lost"] = self._monitor.lost

        self._timestamps.append(float(frame.timestamp))
        self._poses.append(pose)
        self._ok.append(ok)
        stats["surfels"] = len(self.map)
        stats["active"] = int(self.active_mask().sum())
        stats["ms_total"] = (time.perf_counter() - t_start) * 1e3
        return FrameResult(pose=pose, tracking_ok=ok, reason=reason, stats=stats, render=render)

    def _relocalise(self, frame: RGBDFrame, depth_f: np.ndarray, color_f: np.ndarray, now: int, stats: dict):
        """(pose, ok, reason, render) of a lost frame: the first relocalisation candidate
        (:mod:`surfels.relocalisation`) that passes verification, i.e. tracks against the whole
        map rendered at the candidate pose and passes the trust tests. On success the motion
        model restarts from the new pose and the surfels the frame sees become active again."""
        from surfels.keyframes import gray_image
        from surfels.relocalisation import relocalisation_candidates

        cfg = self.config
        last = self._good_poses[-1]
        if not cfg.relocalisation.enabled:
            return last.copy(), False, "lost", None
        retrieved, uv, desc = [], np.zeros((0, 2), np.float32), np.zeros((0, 32), np.uint8)
        db = self.keyframes
        if db is not None and len(db):
            retrieved = db.nearest(db.encode(frame.color, frame.depth), cfg.relocalisation.top_k)
            uv, desc = db.extractor.extract(gray_image(frame.color))
        extractor = db.extractor if db is not None else None
        cands = relocalisation_candidates(retrieved, uv, desc, extractor, self.intrinsics, cfg.relocalisation, last)
        rc, K_r = cfg.render, self._tracking_render_intrinsics()
        thr = cfg.map.confidence_threshold if rc.stable_first else None
        stats["reloc_candidates"] = len(cands)
        for c in cands:
            render = render_map(self.map, c.T_wc, K_r, splat_max=rc.splat_max, stable_confidence=thr)
            if self._track_level:
                res = self._tracker.track(depth_f, color_f, render, c.T_wc, level=self._track_level)
            else:
                res = self._tracker.track(frame.depth, frame.color, render, c.T_wc)
            ref = self._monitor.reference()
            why = res.reason or assess_tracking(res.stats, cfg.quality, ref)
            if not why and res.stats["inlier_ratio"] < cfg.relocalisation.min_relative_explained * ref.get("explained", 0.0):
                why = "little depth explained"
            if why:
                self._monitor.events.rejected_candidates += 1
                continue
            pose = np.asarray(res.T_wc, dtype=np.float64)
            self._monitor.relocalised(frame.index, {
                "source": c.source, "keyframe": c.keyframe, "pnp_inliers": c.pnp_inliers,
                "fern_dissimilarity": c.fern_dissimilarity, "explained_fraction": res.stats["inlier_ratio"],
                "icp_rmse_m": res.stats["icp_rmse_m"],
            })
            if self._last_good_step != now - 1:
                self._good_poses = []  # no velocity across the gap: the motion model restarts here
            seen = render.index[render.index >= 0]
            self.map.t[seen] = now  # revisited surfels are active again (fusion merges into them)
            return pose, True, "", render
        return last.copy(), False, "lost", None

    def _deform_history(self, graph, new: np.ndarray | None = None) -> None:
        """Move the pose history (each pose at its step's time), the motion model's poses and the
        keyframes' poses with a loop closure's deformation graph (surfels.deformation_graph), or
        to ``new`` ((F, 4, 4), one per history pose) when given."""
        if not self._poses:
            return
        old = np.stack(self._poses)
        new = graph.deform_poses(old, np.arange(len(old))) if new is None else np.asarray(new, dtype=np.float64)
        moved = {o.tobytes(): n for o, n in zip(old, new)}
        self._poses = [n.copy() for n in new]
        # _good_poses and the keyframes hold copies of history poses: they move as those do.
        self._good_poses = [moved.get(p.tobytes(), p).copy() for p in self._good_poses]
        if self.keyframes is not None:
            for kf in self.keyframes.keyframes:
                kf.T_wc = moved.get(np.asarray(kf.T_wc, np.float64).tobytes(), kf.T_wc).copy()

    def pop_deformations(self) -> list:
        """The map deformations (:class:`surfels.loop_closure.MapDeformation`) applied by loop
        closures since the last call, oldest first: holders of world-frame data attached to the
        map (object anchors) apply them. Empty without loop closure."""
        return [] if self._closer is None else self._closer.pop_deformations()

    # ------------------------------------------------------------------------------------------

    @property
    def events(self) -> TrackingEvents:
        """Failures, lost intervals and relocalisations so far (frame numbers = ``RGBDFrame.index``)."""
        return self._monitor.events

    @property
    def lost(self) -> bool:
        """Whether the system is lost now (not fusing; relocalising every frame)."""
        return self._monitor.lost

    def trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """(timestamps (F,) float64 seconds, poses (F, 4, 4) float64 T_wc), one per stepped frame."""
        ts = np.asarray(self._timestamps, dtype=np.float64)
        poses = np.stack(self._poses) if self._poses else np.zeros((0, 4, 4))
        return ts, poses

    @property
    def tracking_ok(self) -> np.ndarray:
        """(F,) bool: which stepped frames were tracked and fused."""
        return np.asarray(self._ok, dtype=bool)

    @property
    def frame_count(self) -> int:
        return self._frame + 1

    # ------------------------------------------------------------------------------------------

    def state_dict(self) -> dict:
        """The SLAM loop's state besides the map (which is saved with ``surfels.map_io``): the
        trajectory so far, the fused poses the motion model reads, the frame counter, the tracking
        monitor (trust history, lost state, events), the keyframe database and the motion mask's
        history.

        Values are numpy arrays and plain JSON types, so a checkpoint can store them without
        pickling. ``load_state_dict`` of a fresh SurfelSLAM with the same config and intrinsics,
        plus the saved map, continues exactly where this one stopped (the tracker and fusion hold
        no state between frames beyond caches built from the config). A component added later
        with state of its own adds its ``state_dict`` here."""
        n = len(self._poses)
        return {
            "timestamps": np.asarray(self._timestamps, dtype=np.float64),
            "poses": np.stack(self._poses).astype(np.float64) if n else np.zeros((0, 4, 4)),
            "ok": np.asarray(self._ok, dtype=bool),
            "good_poses": np.stack(self._good_poses).astype(np.float64) if self._good_poses else np.zeros((0, 4, 4)),
            "frame": int(self._frame),
            "initialised": bool(self._initialised),
            "map_generation": int(self.map.generation),
            "last_good_step": int(self._last_good_step),
            # tracking trust (history, lost state, events), keyframes + ferns, motion-mask history
            "monitor": self._monitor.state_dict(),
            "keyframes": None if self.keyframes is None else self.keyframes.state_dict(),
            "motion_mask": None if self._masker is None else self._masker.state_dict(),
            "loop_closure": self._closer.state_dict(self._monitor.events) if self._closer is not None else {},
        }

    def load_state_dict(self, state: dict, surfel_map: SurfelMap) -> None:
        """Restore :meth:`state_dict` and the map saved with it (moved to this SLAM's device).
        Raises ValueError naming the field that does not fit."""
        poses = np.asarray(state["poses"], dtype=np.float64)
        good = np.asarray(state["good_poses"], dtype=np.float64)
        ts = np.asarray(state["timestamps"], dtype=np.float64)
        ok = np.asarray(state["ok"], dtype=bool)
        n = len(ts)
        if poses.shape != (n, 4, 4) or ok.shape != (n,):
            raise ValueError(f"SLAM state: poses {poses.shape} / ok {ok.shape} do not match {n} timestamps")
        if good.ndim != 3 or good.shape[1:] != (4, 4) or len(good) != int(ok.sum()):
            raise ValueError(f"SLAM state: good_poses {good.shape} do not match the {int(ok.sum())} tracked frames")
        if int(state["frame"]) != n - 1:
            raise ValueError(f"SLAM state: frame counter {state['frame']} does not match {n} stepped frames")
        if not (np.isfinite(poses).all() and np.isfinite(ts).all()):
            raise ValueError("SLAM state: poses or timestamps are not finite")
        self._timestamps = [float(t) for t in ts]
        self._poses = [p.copy() for p in poses]
        self._ok = [bool(o) for o in ok]
        self._good_poses = [p.copy() for p in good]
        self._frame = int(state["frame"])
        self._initialised = bool(state["initialised"])
        self._last_good_step = int(state["last_good_step"])
        self._monitor.load_state_dict(state["monitor"])
        for name, part in (("keyframes", self.keyframes), ("motion_mask", self._masker)):
            if (state[name] is None) != (part is None):
                raise ValueError(f"SLAM state: {name} saved {'without' if state[name] is None else 'with'} it, "
                                 f"this configuration {'has' if part is not None else 'has not'} it")
            if part is not None:
                part.load_state_dict(state[name])
        surfel_map.growth_factor = self.config.map.growth_factor
        if surfel_map.device != self.device:
            surfel_map = surfel_map.to(self.device)
        surfel_map.generation = int(state.get("map_generation", 0))
        if self._closer is not None:
            self._closer.load_state_dict(state.get("loop_closure", {}), self._monitor.events)
        self.map = surfel_map
