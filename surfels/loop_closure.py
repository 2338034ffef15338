"""Local and global loop closure (ElasticFusion, Whelan et al. 2015, sec. 3.4-3.5).

Surfels not updated for ``map.active_window`` frames are *inactive*: tracking and fusion use only
the active ones, so a camera that comes back to a place it mapped long ago maps it again, and the
drift accumulated on the way shows as a second copy of the surface. A closure registers the live
frame (already tracked against the active model at pose ``T``) to the *inactive* model:

- local closure: the *active model prediction* at ``T`` registered to the *inactive model
  prediction* at ``T`` (model to model, as ElasticFusion does): both are fused, denoised surfaces
  seen from the same camera, so their residual measures how far the two copies of the place lie
  apart, not the live frame's noise (``local_registration``);
- global closure: a keyframe of the database (:mod:`surfels.keyframes`: fern retrieval, ORB +
  PnP-RANSAC; :mod:`surfels.relocalisation` makes the candidates) older than the active window
  proposes a pose; the inactive model rendered there is registered from that pose (drift beyond
  the tracker's basin).

Both register with the SLAM's own tracker (:mod:`surfels.tracking`, ICP + RGB). A registration
``T'`` is accepted only when its inliers, residuals and conditioning agree (relative to the
trusted tracked frames, :meth:`surfels.tracking_quality.TrackingMonitor.reference`). Then
``H = T' T^-1`` maps the active model onto the inactive one, and the closure

1. samples constraints: points of the active model in view (source ``s``, destination ``H s``) and
   points of the inactive model in view pinned where they are;
2. fits an embedded deformation graph over the whole map (:mod:`surfels.deformation_graph`) and
   rejects the closure when the graph cannot meet its constraints (a registration that bends the
   map is not a loop);
3. moves every surfel's position and normal with the graph, and the pose history (with the
   keyframes' poses, copies of it) with the graph or by the correction spread along it in time
   (``LoopClosureConfig.history``); the current pose becomes ``H T``; the inactive surfels in
   view become active again, so fusion merges the next frames into them;
4. records a :class:`MapDeformation` that holders of world-frame data attached to the map (an
   application's object anchors) apply through :meth:`MapDeformation.displacement` or
   :meth:`MapDeformation.deform_points`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
import torch

from surfels.deformation_graph import DeformationGraph, DeformationGraphConfig
from surfels.keyframes import gray_image
from surfels.render import render_map
from surfels.surfel_merge import SurfelMergeConfig, in_view, merge_copies
from surfels.trajectory import rotation_angle_deg, scaled_motion


@dataclass
class LoopClosureConfig:
    """When closures are tried and what a registration must show to be accepted."""

    # Try local and global loop closures at all. On by default (issue 11, session 8), since
    # every check holds with it on: the synthetic loop with drift injected into the odometry
    # (bench/bench_loop_closure.py) 10.33 -> 4.33 mm ATE (58 % lower, one local closure, 0 false);
    # the TUM sample 12.36 mm both ways (the default 200-frame active window leaves nothing
    # inactive in 250 frames; with a 40-frame window 12.48 -> 12.40 mm, 4 aligned views
    # reactivated and merged, 0 false closures); the presets single, multi, occlusion and
    # moving (300 frames 320x240 with noise, drift-free) have the same ATE to 0.01 mm (5.79,
    # 1.82, 1.30, 1.84) and the same map, no closure or reactivation, checks costing 31-125 ms
    # on 2-6 % of the frames; bench_noisy_tracking (14 frames) and bench_fast_rotation (150
    # frames) end before any surfel can go inactive. Off = frame-to-model tracking alone.
    enabled: bool = True
    # Local closure: register the live frame against the inactive model every this many frames
    # (1 = every tracked frame, as ElasticFusion). Each try renders the inactive model (about a
    # tracking render) and, when it covers enough of the view, runs one tracking solve.
    local_every: int = 2
    # What a local closure registers to the inactive model prediction at the current pose:
    # "model" = the active model prediction at that pose (ElasticFusion's model-to-model
    # registration; the source is the fused map, the same surface the tracked frame was fused
    # into, so an accepted correction moves exactly that surface onto the old one), "frame" = the
    # live frame (its noise and its pixels that the active model explains but the old model
    # does not enter the registration).
    local_registration: Literal["model", "frame"] = "model"
    # Global closure: query the keyframe database every this many tracked frames (a fern code,
    # plus ORB + PnP when an old keyframe is similar enough). 0 = no global closure.
    global_every: int = 5
    # A closure is tried only when the inactive model rendered at the pose (splatted, hole-free)
    # covers at least this fraction of the render's pixels: a sliver of old surface constrains
    # the registration badly and would bend the map to it.
    min_inactive_coverage: float = 0.25
    # The inactive model needs at least this many stable surfels before any try (nothing to close on).
    min_inactive_surfels: int = 2000
    # Register against the oldest inactive surfaces in view only: those last updated (map ``t``)
    # at most this many active windows (map.active_window frames) after the oldest of them (the
    # inactive_epoch_quantile of the visible inactive surfels' last-update times); surfaces
    # that went inactive within one window of each other went out of view together. 0 = every
    # inactive surface in view (ElasticFusion). Why: a drifting tracker drags the active map
    # along while it sees it, so each piece of the inactive model carries the drift of the time
    # it went inactive, and the pieces in one view disagree. On the synthetic drift loop (bench/bench_loop_closure.py, 80
    # frames of drift) the inactive view at the loop's end holds pieces 29-80 frames of drift
    # away from the truth (median 70, the active model 80): registered to all of them the model
    # stops at a 12-14 mm residual, 3-6 mm from where it started and farther from the truth;
    # registered to the oldest piece (one active window of ages) it moves 17-23 mm, to 9-13 mm
    # from the truth (from 31), at an 8 mm residual. The oldest piece has drifted least, and
    # pieces that went inactive together agree with each other.
    inactive_epoch_windows: float = 1.0
    # Which low quantile of the visible inactive surfels' last-update times is "the oldest" (a
    # few stray old surfels do not pick the epoch).
    inactive_epoch_quantile: float = 0.05
    # The epoch's surfaces must cover at least this fraction of the render's pixels (the whole
    # inactive view passes min_inactive_coverage first); the conditioning test guards the rest.
    min_epoch_coverage: float = 0.05

    # Registration acceptance, relative to the trusted tracked frames' medians (the reference of
    # surfels.tracking_quality). Inliers among the pairs that associated, as a multiple of the
    # reference: lower than tracking's, because the inactive model is only part of the view and
    # live points of the active surfaces in front of it associate with it without agreeing.
    min_relative_inlier_fraction: float = 0.5
    # Fraction of the inactive render's pixels that must be ICP inliers (the live frame explains
    # most of the old surface it looks at).
    min_covered_inliers: float = 0.5
    # Point-to-plane and photometric RMSE at most this multiple of the reference, never failing
    # below the floors that follow.
    max_relative_icp_rmse: float = 1.5
    max_relative_rgb_rmse: float = 1.5
    # Floors of the residual tests (metres; intensity in [0, 1]), as tracking's
    # (surfels.tracking_quality). The inactive model is made of pieces that went inactive at
    # different times, each carrying the drift of its time, so even a right registration leaves
    # their spread as residual; but raising the floor to 1.5 cm let through a global closure that
    # raised the ATE (synthetic drift loop 10.4 -> 25.3 mm), and 1 cm one that slid 12 cm along a
    # smooth wall from a keyframe's PnP pose (tests/test_loop_closure.py's panning room), so the
    # strict floors stay for global closures.
    icp_rmse_floor_m: float = 0.005
    # The ICP floor of local model-to-model closures (local_registration "model"), which start at
    # the tracked pose, may correct at most max_local_correction_* and must bring the two models
    # together (max_residual_ratio): registered to one epoch of the inactive model (synthetic
    # drift loop) a right registration leaves 7-9 mm of residual, the drift within the epoch.
    local_icp_rmse_floor_m: float = 0.01
    rgb_rmse_floor: float = 0.05
    # Smallest eigenvalue of the Jacobi-scaled 6x6 system (unit-free, eigenvalues sum to 6):
    # stricter than tracking's 1e-3, since a closure moves the whole map; correct TUM and
    # synthetic frames show >= 0.03.
    min_eigenvalue: float = 0.01
    # A correction below both of these (metres, degrees) is no drift worth a deformation: the
    # inactive surfels in view are made active again (fusion merges into them) and the map stays.
    min_correction_m: float = 0.002
    min_correction_deg: float = 0.2
    # Model-to-model local closures: apply a correction only when it lowers the point-to-plane
    # RMSE between the active and the inactive model prediction (same pixel-wise association
    # before and after, surfels.loop_closure.alignment_rmse) to at most this fraction of what it
    # was at the tracked pose. A real drift leaves the two copies of a place visibly apart and the
    # correction brings them together; where they already agree (no drift to close) the
    # registration's answer is its own noise, and applying it bends a correct map: on the TUM
    # sample with a 40-frame active window four such corrections of 2-10 mm each moved the pose
    # 1-9 mm away from the truth (12.46 -> 12.90 mm ATE). Such views are taken back into the
    # active model instead (as an aligned view). 1 = no test.
    max_residual_ratio: float = 0.7
    # A correction larger than either of these is not a local closure (the tracker's basin is
    # ~the 10 cm association gate); global closures may be larger.
    max_local_correction_m: float = 0.1
    max_local_correction_deg: float = 10.0
    # Constraints: every this-many-th pixel of the renders (in each direction) gives one.
    constraint_stride: int = 6
    # Reject the closure when the fitted graph misses its constraints by more than this RMS
    # distance (metres): a consistent loop is met to a few millimetres.
    max_constraint_error_m: float = 0.01
    # Global closure: keyframes at least this many frames older than the frame are candidates
    # (0 = the map's active window: a younger keyframe's surfels are still active, which local
    # closure and tracking handle).
    global_min_age: int = 0
    # Global closure: retrieved keyframes whose fern dissimilarity exceeds this are not tried
    # (views 2 cm / 1.5 degrees apart differ in 5-10 % of the ferns, unrelated views in 25-40 %).
    global_max_dissimilarity: float = 0.3
    # Keyframes retrieved per global check.
    global_top_k: int = 2
    # Which time of a surfel orders the deformation graph (its nodes, each surfel's time window,
    # the pose history): "updated" = when it was last fused (map ``t``), "created" = when it was
    # first (``t0``, ElasticFusion). A drifting tracker drags the active map along while it sees
    # it, so a surfel carries the drift of the last frame that fused it: the old surface that the
    # camera kept seeing until late has drifted as late surfaces have, whatever its creation
    # time, and a pose at frame k drifted as the surfels last fused at k did. On the synthetic
    # drift loop every closure with "created" was rejected (the active copy of a surface created
    # at the start and its inactive copy share graph nodes, so the graph cannot move one onto the
    # other: "deformation misses its constraints").
    graph_time: Literal["updated", "created"] = "updated"
    # How a closure moves the pose history: "time" = the closure's rigid correction H spread
    # along the history in time, none up to the time the old surface registered to was last
    # fused, all of it at the closing frame, linearly between (rotation by its rotation vector;
    # the loop's error shared out along the loop, as a pose graph would); "graph" = each pose
    # moved by the deformation graph's nodes nearest it in time and space (ElasticFusion). The
    # surfels move with the graph either way. On the synthetic drift loop the graph moved the
    # poses of the middle of the loop farther from the truth (frames 60-90: 13-20 -> 21-30 mm
    # from it), since its nodes there belong to old surfaces out of view that no constraint
    # reaches: ATE 8.36 mm with "graph", 4.69 mm with "time" (10.33 mm without closure).
    history: Literal["time", "graph"] = "time"
    deformation: DeformationGraphConfig = field(default_factory=DeformationGraphConfig)
    # After a closure brought the two copies of the place in view together (and after an aligned
    # view is reactivated), merge the active copy's surfels into the inactive copy's that they
    # coincide with (surfels.surfel_merge), so the revisited surface is one layer again.
    merge: SurfelMergeConfig = field(default_factory=SurfelMergeConfig)


@dataclass
class MapDeformation:
    """One applied map deformation.

    frame: the frame (``RGBDFrame.index``) that closed the loop; kind: "local" or "global";
    graph: the fitted deformation graph (world frame, times in the SLAM's step counter);
    map_generation: the map's generation the displacements' rows refer to;
    surfel_displacement: (N, 3) float32 tensor, how far each surfel moved (metres, world frame).
    """

    frame: int
    kind: str
    graph: DeformationGraph
    map_generation: int
    surfel_displacement: torch.Tensor

    def follow(self, smap, remap: torch.Tensor | None = None) -> None:
        """Keep :attr:`surfel_displacement` row-aligned with ``smap`` (a SurfelMap) as the frame
        goes on: rows appended since (new surfels, not moved) get a zero displacement, and a
        removal's old -> new row map ``remap`` (:meth:`surfels.map.SurfelMap.keep`) compacts them;
        :attr:`map_generation` becomes the map's."""
        d = self.surfel_displacement
        n = len(remap) if remap is not None else len(smap)
        if len(d) < n:
            d = torch.cat([d, d.new_zeros((n - len(d), 3))])
        if remap is not None:
            d = d[remap.to(d.device) >= 0]
        self.surfel_displacement = d
        self.map_generation = int(smap.generation)

    def deform_points(self, points_w: np.ndarray) -> np.ndarray:
        """(P, 3) world points (metres) moved with the graph by their nearest nodes in space."""
        pts = np.asarray(points_w, dtype=np.float64).reshape(-1, 3)
        if len(pts) == 0:
            return pts.copy()
        out, _ = self.graph.deform(pts)
        return out.double().cpu().numpy()

    def displacement(self, rows: torch.Tensor) -> np.ndarray:
        """(3,) mean displacement (metres) of the surfels ``rows`` (bool mask or indices) of the
        map generation :attr:`map_generation`; zeros when ``rows`` selects none."""
        d = self.surfel_displacement[rows]
        return d.mean(0).double().cpu().numpy() if len(d) else np.zeros(3)


def alignment_rmse(src, dst, H: np.ndarray, dist_m: float, normal_deg: float) -> tuple[float, int]:
    """Point-to-plane RMSE (metres) and pair count between two renders of the map from one camera:
    ``src``'s surfels moved by the world transform ``H`` (4x4) are projected into ``dst``
    (:class:`surfels.records.MapRender`, same camera) and paired with the surfel at that pixel
    when within ``dist_m`` and ``normal_deg`` of it. Nan when fewer than 10 pairs."""
    ok = (src.index >= 0).reshape(-1)
    p = src.vertex.reshape(-1, 3)[ok].double()
    n_s = src.normal.reshape(-1, 3)[ok].double()
    Ht = torch.as_tensor(H, dtype=torch.float64, device=p.device)
    p = p @ Ht[:3, :3].T + Ht[:3, 3]
    n_s = n_s @ Ht[:3, :3].T
    T_cw = torch.as_tensor(np.linalg.inv(dst.T_wc), dtype=torch.float64, device=p.device)
    pc = p @ T_cw[:3, :3].T + T_cw[:3, 3]
    K = dst.intrinsics
    z = pc[:, 2].clamp(min=1e-6)
    u = torch.round(K.fx * pc[:, 0] / z + K.cx).long()
    v = torch.round(K.fy * pc[:, 1] / z + K.cy).long()
    h, w = dst.index.shape
    inside = (pc[:, 2] > 1e-6) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    lin = (v.clamp(0, h - 1) * w + u.clamp(0, w - 1))
    hit = inside & (dst.index.reshape(-1)[lin] >= 0)
    q = dst.vertex.reshape(-1, 3)[lin].double()
    n_d = dst.normal.reshape(-1, 3)[lin].double()
    diff = p - q
    r = (diff * n_d).sum(1)
    pair = hit & ((diff * diff).sum(1) < dist_m**2) & ((n_s * n_d).sum(1) > np.cos(np.radians(normal_deg)))
    cnt = int(pair.sum())
    if cnt < 10:
        return float("nan"), cnt
    return float(torch.sqrt((r[pair] ** 2).mean())), cnt


def time_interpolated_history(poses: np.ndarray, H: np.ndarray, t_from: float, t_to: float) -> np.ndarray:
    """(F, 4, 4) T_wc history poses (pose k at step k) moved by the world correction ``H``
    (4x4) spread in time: pose k by ``H^s`` with s = clip((k - t_from) / (t_to - t_from), 0, 1)
    (rotation vector and translation scaled alike), so poses up to ``t_from`` stay and the pose
    at ``t_to`` moves by all of H."""
    P = np.asarray(poses, dtype=np.float64)
    k = np.arange(len(P), dtype=np.float64)
    s = np.clip((k - t_from) / max(t_to - t_from, 1e-9), 0.0, 1.0)
    return scaled_motion(np.asarray(H, dtype=np.float64), s) @ P


_NO_VIEW = "no inactive view"
_REACTIVATED = "aligned (reactivated)"


def _correction(H: np.ndarray) -> tuple[float, float]:
    return float(np.linalg.norm(H[:3, 3])), rotation_angle_deg(H[:3, :3])


class LoopCloser:
    """Tries local and global closures after each tracked frame of a :class:`surfels.slam.SurfelSLAM`.

    It reads and edits the SLAM's map, pose history and keyframes, and records its closures in
    the SLAM's :class:`surfels.tracking_quality.TrackingEvents` (``loop_closures``,
    ``rejected_closures``)."""

    def __init__(self, config: LoopClosureConfig) -> None:
        self.config = config
        self.pending: list[MapDeformation] = []
        """Deformations applied since the last :meth:`pop_deformations`."""
        self.stats = {"local_checks": 0, "global_checks": 0, "merged_surfels": 0}
        self._reg_tracker = None

    def follow_map(self, smap, remap: torch.Tensor | None = None) -> None:
        """Re-align the pending deformations' rows with ``smap`` after appends and a removal
        (``remap``): :meth:`MapDeformation.follow`."""
        for d in self.pending:
            d.follow(smap, remap)

    def pop_deformations(self) -> list[MapDeformation]:
        out, self.pending = self.pending, []
        return out

    # ------------------------------------------------------------------------------------------

    def after_tracking(self, slam, frame, depth_f, color_f, pose: np.ndarray, now: int, exclude, stats: dict) -> np.ndarray:
        """The pose of a trusted tracked frame after any closure (``pose`` when none happens).
        ``exclude``: pixels left out of tracking (fusion resolution) or None."""
        cfg = self.config
        if not cfg.enabled:
            return pose
        smap = slam.map
        inactive = ~slam.active_mask() & smap.stable_mask(slam.config.map.confidence_threshold)
        if int(inactive.sum()) < cfg.min_inactive_surfels:
            return pose
        ev = slam.events
        if cfg.local_every > 0 and now % cfg.local_every == 0:
            t = time.perf_counter()
            self.stats["local_checks"] += 1
            new_pose, why = self._try(slam, frame, depth_f, color_f, pose, pose, now, inactive, exclude, "local", -1)
            stats["ms_local_closure"] = (time.perf_counter() - t) * 1e3
            stats["local_closure"] = why or "accepted"
            if why is None:
                return new_pose
            if why == _REACTIVATED:
                ev.closure_reactivations += 1
            elif why != _NO_VIEW:
                ev.rejected_closures[why] = ev.rejected_closures.get(why, 0) + 1
        db = slam.keyframes
        if len(inactive) != len(smap):
            # A reactivated view merged its two copies (rows removed): the inactive set anew.
            inactive = ~slam.active_mask() & smap.stable_mask(slam.config.map.confidence_threshold)
        if cfg.global_every > 0 and db is not None and len(db) and now % cfg.global_every == 0:
            t = time.perf_counter()
            self.stats["global_checks"] += 1
            new_pose = self._try_global(slam, frame, depth_f, color_f, pose, now, inactive, exclude)
            stats["ms_global_check"] = (time.perf_counter() - t) * 1e3
            if new_pose is not None:
                return new_pose
        return pose

    def _try_global(self, slam, frame, depth_f, color_f, pose, now, inactive, exclude):
        from surfels.relocalisation import relocalisation_candidates

        cfg = self.config
        db = slam.keyframes
        min_age = cfg.global_min_age or slam.config.map.active_window
        code = db.encode(frame.color, frame.depth)
        retrieved = [(kf, d) for kf, d in db.nearest(code, cfg.global_top_k)
                     if frame.index - kf.frame >= min_age and d <= cfg.global_max_dissimilarity]
        if not retrieved:
            return None
        uv, desc = db.extractor.extract(gray_image(frame.color))
        cands = relocalisation_candidates(retrieved, uv, desc, db.extractor, slam.intrinsics, slam.config.relocalisation, None)
        ev = slam.events
        for c in cands:
            new_pose, why = self._try(slam, frame, depth_f, color_f, pose, c.T_wc, now, inactive, exclude, "global", c.keyframe)
            if why is None:
                return new_pose
            if why == _REACTIVATED:
                ev.closure_reactivations += 1
                return None
            key = f"global: {why}"
            ev.rejected_closures[key] = ev.rejected_closures.get(key, 0) + 1
        return None

    # ------------------------------------------------------------------------------------------

    def _tracker(self, slam):
        """The SLAM's tracker without its inlier-count failure tests: the old surface covers only
        part of the view, so the fraction of the source it explains is small by nature; the
        closure tests of :meth:`_register` judge the inliers against what the old surface covers."""
        if self._reg_tracker is None:
            from surfels.tracking import FrameToModelTracker

            tc = slam._tracker.config  # the schedule for this camera's width
            self._reg_tracker = FrameToModelTracker(slam.intrinsics, replace(tc, min_inliers=6, min_inlier_ratio=0.0))
        return self._reg_tracker

    def _register(self, slam, frame, depth_f, color_f, start: np.ndarray, inactive, exclude, model_source: bool = False):
        """(tracking result, inactive render at ``start``) or (None, reason). ``model_source``:
        register the active model prediction at ``start`` instead of the live frame."""
        cfg = self.config
        rc, K_r = slam.config.render, slam._tracking_render_intrinsics()
        render = render_map(slam.map, start, K_r, mask=inactive, splat_max=rc.view_splat_max)
        covered = int((render.index >= 0).sum())
        if covered < cfg.min_inactive_coverage * render.index.numel():
            return None, _NO_VIEW
        target = inactive
        if cfg.inactive_epoch_windows > 0:
            # The oldest piece of the inactive view only (see inactive_epoch_frames).
            t_seen = slam.map.t[render.index[render.index >= 0]].to(torch.float64)
            t_lo = float(torch.quantile(t_seen, cfg.inactive_epoch_quantile))
            target = inactive & (slam.map.t <= t_lo + cfg.inactive_epoch_windows * slam.config.map.active_window)
            render = render_map(slam.map, start, K_r, mask=target, splat_max=rc.view_splat_max)
            covered = int((render.index >= 0).sum())
            if covered < cfg.min_epoch_coverage * render.index.numel():
                return None, _NO_VIEW
        if model_source:
            # The active model prediction (stable surfels first, hole-free) as the "live" frame:
            # its depth and colour at the render resolution, which is a level of the tracker's
            # pyramid (surfels.tracking.FrameToModelTracker.model_level).
            thr = slam.config.map.confidence_threshold if rc.stable_first else None
            act = render_map(slam.map, start, K_r, mask=slam.active_mask(), splat_max=rc.view_splat_max, stable_confidence=thr)
            level = slam._tracker.model_level(act)
            res = self._tracker(slam).track(act.depth, act.color, render, start, level=level)
        else:
            act = None
            res = slam._track(frame, depth_f, color_f, render, start, exclude, self._tracker(slam))
        if not res.ok:
            return None, f"registration failed ({res.reason})"
        s, ref = res.stats, slam._monitor.reference()
        inl_frac = s["inliers"] / max(s["associated"], 1)
        if "inlier_fraction" in ref and inl_frac < cfg.min_relative_inlier_fraction * ref["inlier_fraction"]:
            return None, "few inliers among associations"
        if s["inliers"] < cfg.min_covered_inliers * covered:
            return None, "little of the inactive view explained"
        floor = cfg.local_icp_rmse_floor_m if model_source else cfg.icp_rmse_floor_m
        if "icp_rmse_m" in ref and s["icp_rmse_m"] > max(floor, cfg.max_relative_icp_rmse * ref["icp_rmse_m"]):
            return None, "high icp residual"
        if "rgb_rmse" in ref and s["rgb_rmse"] > max(cfg.rgb_rmse_floor, cfg.max_relative_rgb_rmse * ref["rgb_rmse"]):
            return None, "high photometric residual"
        if not s["min_eigenvalue"] >= cfg.min_eigenvalue:
            return None, "ill-conditioned"
        return (res, render, act, target), ""

    def _try(self, slam, frame, depth_f, color_f, pose, start, now, inactive, exclude, kind: str, keyframe: int):
        """(new pose, None) after an accepted closure, or (pose, reason it was not)."""
        cfg = self.config
        t0 = time.perf_counter()
        out, why = self._register(slam, frame, depth_f, color_f, start, inactive, exclude,
                                  model_source=kind == "local" and cfg.local_registration == "model")
        if out is None:
            return pose, why
        res, inactive_render, act, inactive = out  # inactive: the surfels registered to
        T_new = np.asarray(res.T_wc, dtype=np.float64)
        H = T_new @ np.linalg.inv(pose)
        dt, dr = _correction(H)
        if kind == "local" and (dt > cfg.max_local_correction_m or dr > cfg.max_local_correction_deg):
            return pose, "local correction too large"
        smap = slam.map
        aligned = dt < cfg.min_correction_m and dr < cfg.min_correction_deg
        if not aligned and act is not None and cfg.max_residual_ratio < 1.0:
            # Does the correction bring the two models together? (H moves the active model.)
            tc = slam.config.tracking
            before, _ = alignment_rmse(act, inactive_render, np.eye(4), tc.dist_threshold_m, tc.normal_threshold_deg)
            after, _ = alignment_rmse(act, inactive_render, H, tc.dist_threshold_m, tc.normal_threshold_deg)
            if not after <= cfg.max_residual_ratio * before:
                aligned = True  # the copies agree as well before as after: nothing to close
        if aligned:
            # Aligned already: the old surface is simply taken back into the active model, and
            # the active copy of it merged into it.
            was_active = slam.active_mask()
            seen = inactive_render.index[inactive_render.index >= 0]
            smap.t[seen] = now
            self._merge(slam, pose, was_active)
            return pose, _REACTIVATED
        # Constraints: the active model in view moves by H; the inactive model in view stays.
        K_r = slam._tracking_render_intrinsics()
        act = slam.render_active(pose, K_r)
        if kind == "global" and cfg.max_residual_ratio < 1.0:
            # The same test for a correction proposed from a keyframe: it must bring the active
            # model seen from here onto the old surface (a registration that slid along a
            # featureless wall from a wrong PnP pose fits the wall, not the two copies).
            tc = slam.config.tracking
            here = render_map(smap, pose, K_r, mask=inactive, splat_max=slam.config.render.view_splat_max)
            before, _ = alignment_rmse(act, here, np.eye(4), tc.dist_threshold_m, tc.normal_threshold_deg)
            after, _ = alignment_rmse(act, here, H, tc.dist_threshold_m, tc.normal_threshold_deg)
            if before == before and not after <= cfg.max_residual_ratio * before:
                return pose, "correction does not bring the models together"
        st = max(1, cfg.constraint_stride)
        a_idx = act.index[::st, ::st]
        a_ok = a_idx >= 0
        src_a = act.vertex[::st, ::st][a_ok].double().cpu().numpy()
        times = smap.t if cfg.graph_time == "updated" else smap.t0
        t_a = times[a_idx[a_ok]].cpu().numpy()
        # the inactive model seen from the corrected pose (where the live frame registered)
        pin_render = render_map(smap, T_new, K_r, mask=inactive, splat_max=slam.config.render.view_splat_max)
        p_idx = pin_render.index[::st, ::st]
        p_ok = p_idx >= 0
        pins = pin_render.vertex[::st, ::st][p_ok].double().cpu().numpy()
        t_p = times[p_idx[p_ok]].cpu().numpy()
        if len(src_a) < 10 or len(pins) < 10:
            return pose, "too few constraints"
        dst_a = src_a @ H[:3, :3].T + H[:3, 3]
        graph = DeformationGraph(smap.position.double().cpu().numpy(), times.cpu().numpy(), cfg.deformation)
        err = graph.optimise(np.concatenate([src_a, pins]), np.concatenate([dst_a, pins]), np.concatenate([t_a, t_p]))
        if not err <= cfg.max_constraint_error_m:
            return pose, "deformation misses its constraints"
        # Apply: surfels, pose history, keyframes.
        was_active = slam.active_mask()
        old = smap.position.clone()
        new_pos, new_n = graph.deform(smap.position, times, normals=smap.normal)
        smap.position.copy_(new_pos)
        smap.normal.copy_(new_n)
        if cfg.history == "time":
            t_pin = float(torch.as_tensor(t_p).to(torch.float64).quantile(0.95)) if len(t_p) else 0.0
            slam._deform_history(graph, time_interpolated_history(np.stack(slam._poses), H, t_pin, now))
        else:
            slam._deform_history(graph)
        seen = pin_render.index[pin_render.index >= 0]
        smap.t[seen] = now  # the old surface in view is active again: fusion merges into it
        remap, merged = self._merge(slam, T_new, was_active)
        if remap is not None:
            old = old[remap >= 0]  # the rows that stayed (in order); merged ones moved by the average
        self.pending.append(MapDeformation(int(frame.index), kind, graph, int(smap.generation), smap.position - old))
        slam.events.loop_closures.append({
            "frame": int(frame.index), "kind": kind, "keyframe": int(keyframe),
            "correction_m": dt, "correction_deg": dr, "constraints": int(len(src_a) + len(pins)),
            "constraint_error_m": err, "inliers": int(res.stats["inliers"]),
            "icp_rmse_m": float(res.stats["icp_rmse_m"]), "ms": (time.perf_counter() - t0) * 1e3,
            "pose_before": np.asarray(pose, dtype=np.float64).round(6).tolist(),
            "pose_after": T_new.round(6).tolist(), "merged_surfels": int(merged),
        })
        return T_new, None

    def _merge(self, slam, pose: np.ndarray, was_active: torch.Tensor):
        """Merge the active copy (``was_active``: active before the closure reactivated the old
        surface) into the inactive one within the view at ``pose`` (surfels.surfel_merge).
        Returns (the removal's old -> new row map or None, surfels merged away)."""
        mc = self.config.merge
        if not mc.enabled:
            return None, 0
        smap = slam.map
        K = slam.fuse_intrinsics
        region = in_view(smap, pose, K.width, K.height, K.fx, K.fy, K.cx, K.cy, slam.config.fusion.depth_max)
        remap, merged = merge_copies(smap, was_active & region, ~was_active & region, mc, eye=np.asarray(pose)[:3, 3])
        self.stats["merged_surfels"] += merged
        return remap, merged

    # ------------------------------------------------------------------------------------------

    def state_dict(self, events=None) -> dict:
        """Counters and, given the SLAM's ``events``, its closure record (accepted closures,
        rejections by reason, reactivations): plain JSON values. Pending deformations are consumed
        each frame and not saved; the graph of a closure is applied at once and not kept."""
        out = {k: int(self.stats[k]) for k in ("local_checks", "global_checks", "merged_surfels")}
        if events is not None:
            out.update(loop_closures=[dict(c) for c in events.loop_closures],
                       rejected_closures={str(k): int(v) for k, v in events.rejected_closures.items()},
                       closure_reactivations=int(events.closure_reactivations))
        return out

    def load_state_dict(self, state: dict, events=None) -> None:
        """Restore :meth:`state_dict` (into ``events`` too, when given)."""
        self.stats = {k: int(state.get(k, 0)) for k in ("local_checks", "global_checks", "merged_surfels")}
        if events is not None:
            events.loop_closures = [dict(c) for c in state.get("loop_closures", [])]
            events.rejected_closures = {str(k): int(v) for k, v in state.get("rejected_closures", {}).items()}
            events.closure_reactivations = int(state.get("closure_reactivations", 0))
