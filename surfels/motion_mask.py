"""Geometric motion evidence: which live pixels belong to something that moves (issue 12).

A moving object corrupts the pose (its pixels pull the alignment) and smears into the map. The
dynamic-SLAM paper (dynamic monocular SLAM, see the README's Papers section) masks moving regions before tracking
and mapping from motion evidence that camera motion and sensor noise do not explain, rather than
from class priors alone (a chair pushed by a person is "static" by class but moves). Here the
evidence is geometric and per frame, at the fusion resolution, after a first tracking pass:

1. *Not explained by the static map*: the live point lies in front of the stable surface the map
   predicts along its ray by more than ``front_abs + front_rel * z`` (the map saw through that
   space, so a static surface cannot be there). Only stable model surfels count: the map's
   unstable surfels may be a moving object's own first samples.
2. *Moving*: reprojected into the frame ``history_frames`` back with the tracked camera motion,
   the live point's depth disagrees with what that frame measured there by more than
   ``move_abs + move_rel * z`` (the geometric form of the paper's flow residual: a static point
   lands where it was; a moving surface does not, at least at its edges and wherever its depth
   varies).
3. *Regions*: pixels are grouped into smooth segments (4-connected, bounded by depth steps and
   normal creases: a person's feet or a chair's legs crease against the floor) with
   ``cv2.connectedComponentsWithStats``. A segment is a candidate when at least ``front_fraction``
   of it is unexplained (1) and it showed motion (2) within the last ``release_frames`` frames;
   it is dynamic once it has been a candidate for ``confirm_frames`` consecutive frames. Segment
   histories are carried from frame to frame per pixel (the camera moves a few pixels per frame;
   a small dilation bridges that), so no object identities are needed. Pixels that moved where
   the stable map explains nothing join a dynamic region when smooth depth connects them to it
   (``grow_moving``: a person in front of a background the map saw only around them).
4. *Persistence*: a pixel whose reprojection into the previous frame lands on that frame's
   dynamic regions (their unexplained pixels, before segment growth and border dilation) at the
   same depth (within the motion tolerance of test 2) belongs to a region again, whatever tests
   1 and 2 say now, unless the stable map explains it (a model surface within the tolerance of
   test 1 along its ray: the floor or table a region may have taken in by mistake, which would
   otherwise persist and grow). A person who pauses, or
   walks slowly away from the camera, shows little motion and, in front of a background the map
   saw only around them (unstable surfels), sparse unexplained pixels: without this the region
   fell apart within a few frames while they paused, and their pixels, fused, pulled the pose
   (walking preset, seed 0: up to 41 mm error at frames 164-168 and 4 failed frames; with it,
   at most 2.2 mm there).
5. An object that stops (the pulled chair) shows no motion for ``release_frames`` frames and is
   released: it is fused again and becomes part of the static map at its new place (the old
   place is cleaned by the free-space test, :mod:`surfels.free_space`).

Everything is vectorised numpy / OpenCV on (H, W) arrays at the fusion resolution (320x240 for
640x480 frames); a static scene costs one reprojection, one connected-components pass and a few
bincounts per frame.
"""

from __future__ import annotations

from dataclasses import dataclass

from collections import deque

import cv2
import numpy as np
from scipy import ndimage

from surfels.camera import Intrinsics

_NEVER = 1 << 20  # "frames since motion" of a pixel that never showed motion


@dataclass
class MotionMaskConfig:
    """Parameters of the motion mask (see the module docstring)."""

    # Compute the motion mask and re-solve tracking / skip fusion of the pixels it flags.
    enabled: bool = True
    # A live point is unexplained by the map when it is nearer than the stable model surface along
    # its ray by more than front_abs + front_rel * z (metres; z = live depth). Far above the
    # Kinect's noise (~1 cm at 2 m) and a pose error of a few mm, below the 0.2 m or more by
    # which a person or a moved object stands in front of what was behind it.
    front_abs: float = 0.06
    # Depth-proportional part of the test above (fraction of z).
    front_rel: float = 0.03
    # A live point moved when its depth differs from the previous frame's at its reprojection by
    # more than move_abs + move_rel * z (metres): 3-4 sigma of the depth noise at 2-3 m.
    move_abs: float = 0.03
    # Depth-proportional part of the test above (fraction of z).
    move_rel: float = 0.015
    # Tests 1 and 2 compare a reprojected point with the least / greatest depth of the pixels
    # within this many pixels (a square) of where it lands, not with one nearest pixel: depth steps
    # and gaps of the point-rendered map otherwise give a static scene motion evidence at object
    # borders (eval-orbit 9000: up to 18 % of the view masked). 0 = one pixel.
    evidence_px: int = 1
    # Neighbouring pixels belong to the same segment when their depths differ by less than this
    # fraction of the depth (a depth step bounds an object) ...
    segment_depth_rel: float = 0.04
    # ... and their normals by less than this angle, degrees (a crease bounds it from the floor).
    segment_normal_deg: float = 35.0
    # A smooth segment joins a dynamic region when at least this fraction of its pixels where the
    # map is known is unexplained by the map (a person's torso: ~0.8; the floor it stands on: ~0).
    front_fraction: float = 0.5
    # Regions smaller than this fraction of the image are ignored: slivers at object borders come
    # from sub-pixel misregistration, not motion.
    min_fraction: float = 0.002
    # A region showed motion this frame when at least this fraction of its pixels moved.
    moving_fraction: float = 0.02
    # Pixels that moved (test 2) where the stable map explains nothing join a dynamic region
    # when smooth depth connects them to it: the part of a person in front of a background the
    # map saw only around them, which test 1 cannot flag (walking seed 1: 20-50 % of the person).
    grow_moving: bool = True
    # Pixels of a joining segment that the stable map explains (at its surface: the floor a
    # person stands on) join only within this many pixels of the region (at the fusion
    # resolution); the unexplained rest of the segment joins wherever it is.
    grow_explained_px: int = 8
    # A region that showed no motion for this many frames is released (it stopped moving).
    release_frames: int = 15
    # When last frame's mask was empty, first test a quarter of the pixels (every other row and
    # column) and skip the full test when no unexplained region of min_fraction could be there: a
    # static scene then pays for two quarter-size reprojections (the check has half the area as
    # margin; it also ends the history of regions once none is left).
    coarse_check: bool = True
    # A region must persist this many consecutive frames before it is masked (1 = at once).
    confirm_frames: int = 2
    # Motion is measured against the frame this many frames back (a ring buffer of depth maps and
    # poses): a chair pulled at 0.3 m/s moves 1 cm per frame at 30 Hz, within the noise, but 5 cm
    # over 5 frames. Points that appeared in front of what that frame saw there are unexplained
    # as well (the map may already have absorbed a slowly moving surface).
    history_frames: int = 5
    # Pixels carried between frames through a max/min filter of this half-size (the camera moves
    # a few pixels per frame at 320x240).
    carry_radius: int = 3
    # Unexplained pixels are opened with a (2 open_px + 1)^2 square before they form regions:
    # misregistration at silhouettes leaves slivers 1-2 pixels wide (more when the camera sweeps
    # sideways past near objects); a person or a moved chair is much wider.
    open_px: int = 2
    # The final mask is grown by this many pixels (mixed depth at its border).
    dilate_px: int = 2
    # The re-solve without the masked pixels starts from the first pass's pose and iterates only
    # this many of the finest tracked levels, with no rotation pre-alignment (the first pass
    # already left out last frame's mask grown by track_grow_px, so it starts near the answer;
    # the coarse levels and the pre-alignment cost as much again and move it by nothing the
    # finest level does not). 0 = the whole schedule again from the motion model's guess.
    resolve_levels: int = 1
    # The first tracking pass of a frame leaves out the previous frame's mask grown by this many
    # pixels (at the fusion resolution: a person crossing 1 m in front of the camera moves ~10
    # pixels per frame at 320x240).
    track_grow_px: int = 8


@dataclass
class MotionEvidence:
    """One frame's evidence maps (HxW, fusion resolution), for inspection and tests.

    front: unexplained by the stable map. moving: disagrees with the previous frame.
    segments: int32 segment labels (0 = a segment border or no depth; None when nothing was
    dynamic, so no segments were needed). mask: the dynamic mask.
    """

    front: np.ndarray
    moving: np.ndarray
    segments: np.ndarray | None
    mask: np.ndarray


class MotionMasker:
    """Per-frame motion mask with its short history (one instance per sequence).

    intrinsics: the camera of the depth maps it is given (the fusion resolution).
    """

    def __init__(self, intrinsics: Intrinsics, config: MotionMaskConfig) -> None:
        self.intrinsics = intrinsics
        self.config = config
        h, w = intrinsics.height, intrinsics.width
        self._ray_x = ((np.arange(w, dtype=np.float32) - intrinsics.cx) / intrinsics.fx)[None, :]
        self._ray_y = ((np.arange(h, dtype=np.float32) - intrinsics.cy) / intrinsics.fy)[:, None]
        self._history: deque = deque(maxlen=max(1, config.history_frames))  # (depth, T_wc), oldest first
        # float32 maps: OpenCV's min / max filters take no int32
        self._since_motion = np.full((h, w), _NEVER, np.float32)
        self._streak = np.zeros((h, w), np.float32)
        self.mask = np.zeros((h, w), bool)
        # the last mask before its border dilation (the pixels that persist, test 4)
        self._core = np.zeros((h, w), bool)
        self.last: MotionEvidence | None = None
        # The mask is empty and no region can become a candidate without moving again: the next
        # frame needs the full test only for an unexplained region that moves (coarse check).
        self._idle = True
        self.skipped = 0  # frames that took the early-out (for benchmarks)

    # ---------------------------------------------------------------------------------- helpers

    @staticmethod
    def _sample(z: np.ndarray, rx: np.ndarray, ry: np.ndarray, T_ac: np.ndarray, K: Intrinsics,
                depth_a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Live points with depth ``z`` (h, w) along the rays (rx (1, w), ry (h, 1): x / z and y / z
        of camera c) moved into camera a (T_ac) and projected: (their z in a, camera a's depth at
        the nearest pixel, 0 where outside or behind). ``depth_a`` may have channels (H, W, C):
        each is looked up at the same pixel (the result is (h, w, C)).

        A point is z * (rx, ry, 1), so its k-th coordinate in a is z * (R[k,0] rx + R[k,1] ry +
        R[k,2]) + t[k]: the bracket is an outer sum of a row and a column, three full-size
        operations per coordinate.
        """
        R, t = T_ac[:3, :3].astype(np.float32), T_ac[:3, 3].astype(np.float32)
        p = []
        for k in range(3):  # in place: one full-size array per coordinate, the same arithmetic
            c = (R[k, 0] * rx + R[k, 2]) + R[k, 1] * ry
            c *= z
            c += t[k]
            p.append(c)
        za = p[2]
        behind = za <= 1e-3
        inv = np.maximum(za, np.float32(1e-3))
        np.divide(np.float32(1.0), inv, out=inv)
        u, v = p[0], p[1]
        u *= np.float32(K.fx)
        u *= inv
        u += np.float32(K.cx)
        v *= np.float32(K.fy)
        v *= inv
        v += np.float32(K.cy)
        u[behind] = -10.0  # outside: the border value
        # nearest-pixel lookup, 0 outside the image
        return za, cv2.remap(depth_a, u, v, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def _spread(self, depth: np.ndarray) -> np.ndarray:
        """(H, W, 3) float32: ``depth`` and the least and greatest depth (0 = none) among the
        valid pixels of its (2 evidence_px + 1)^2 neighbourhood. A static point reprojects within
        about a pixel of where it was seen (pose error, rounding to the nearest pixel), so near a
        depth step, or where a point-rendered map has a gap between a near object's surfels that
        a farther surface shows through, a single lookup lands on either side at random: the
        evidence tests compare with the whole neighbourhood (a point is in front only of what
        lies behind it all around, and moved only when no neighbour has its depth)."""
        r = self.config.evidence_px
        if r <= 0:
            return cv2.merge([depth, depth, depth])
        k = np.ones((2 * r + 1,) * 2, np.uint8)
        big = np.float32(1e9)
        lo = cv2.erode(np.where(depth > 0, depth, big), k)
        lo[lo >= big] = 0.0
        hi = cv2.dilate(depth, k)  # 0 (no depth) never wins a max
        return cv2.merge([depth, lo, hi])  # (cv2.merge: a third of np.dstack's time)

    def _segments(self, depth: np.ndarray, normal: np.ndarray | None, valid: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
        """Smooth segments of the live frame: (count, labels HxW int32 with 0 = border, areas);
        normal None: bounded by depth steps only (no normal creases)."""
        cfg = self.config
        cos_thr = np.float32(np.cos(np.radians(cfg.segment_normal_deg)))
        inner = valid.copy()
        for axis in (0, 1):
            a = [slice(None)] * 2
            b = [slice(None)] * 2
            a[axis], b[axis] = slice(1, None), slice(None, -1)
            a, b = tuple(a), tuple(b)
            step = np.abs(depth[a] - depth[b]) > cfg.segment_depth_rel * np.minimum(depth[a], depth[b])
            cut = step | ~valid[a] | ~valid[b]
            if normal is not None:
                cut |= np.einsum("ijk,ijk->ij", normal[a], normal[b]) < cos_thr  # per-pixel dot product: a crease
            inner[a] &= ~cut
            inner[b] &= ~cut
        n, labels = cv2.connectedComponents(inner.view(np.uint8), connectivity=4, ltype=cv2.CV_32S)
        return n, labels, np.bincount(labels.ravel(), minlength=n)

    def _evidence(self, z: np.ndarray, rx: np.ndarray, ry: np.ndarray, model, old,
                  moving_too: bool, explained_too: bool = False):
        """(front, moving or None, known) of live depths ``z`` along rays (rx, ry) (see the module
        docstring, tests 1 and 2); model / old: (depth, T from this camera, intrinsics) or None.
        explained_too: also return the pixels the stable model explains (a 4th map)."""
        cfg = self.config
        has = z > 0
        tol_front = cfg.front_abs + cfg.front_rel * z
        front = np.zeros(z.shape, bool)
        known = np.zeros(z.shape, bool)  # a stable model surface to compare with
        explained = np.zeros(z.shape, bool)
        if model is not None:
            # model[0], old[0]: (H, W, 3) depth, neighbourhood least and greatest (_spread)
            z_in_m, zm = self._sample(z, rx, ry, model[1], model[2], model[0])
            lo, hi = zm[..., 1], zm[..., 2]
            known = has & (lo > 0)
            front = known & (lo - z_in_m > tol_front)
            if explained_too:
                explained = known & (z_in_m >= lo - tol_front) & (z_in_m <= hi + tol_front)
        moving = np.zeros(z.shape, bool) if moving_too else None
        if old is not None:
            z_in_o, zo = self._sample(z, rx, ry, old[1], old[2], old[0])
            lo, hi = zo[..., 1], zo[..., 2]
            seen = has & (zo[..., 0] > 0)
            if moving_too:
                tol_move = cfg.move_abs + cfg.move_rel * z
                moving = seen & ((lo - z_in_o > tol_move) | (z_in_o - hi > tol_move))
            # appeared in front of what the older frame measured along the same ray
            front |= seen & (lo - z_in_o > tol_front)
        if explained_too:
            return front, moving, known, explained
        return front, moving, known

    def _may_hold_a_region(self, depth: np.ndarray, model, old, exclude: np.ndarray | None, min_px: int,
                           need_motion: bool) -> bool:
        """Whether the unexplained pixels of every other pixel in both directions could hold a
        region of ``min_px`` pixels at full size (``need_motion``: one that also moved now, the
        only kind that can become a candidate when no region's motion is recent): the test of the
        full path (close, open, count) on a quarter of the pixels, with half the area and half
        the moving fraction as margin for the sampling."""
        s = 2
        front, moving, _ = self._evidence(np.ascontiguousarray(depth[::s, ::s]), self._ray_x[:, ::s], self._ray_y[::s],
                                          model, old, moving_too=need_motion)
        if exclude is not None:
            front &= ~exclude[::s, ::s]
        least = min_px / (2 * s * s)
        if np.count_nonzero(front) < least:
            return False
        k3 = np.ones((3, 3), np.uint8)
        blob = cv2.morphologyEx(front.view(np.uint8), cv2.MORPH_CLOSE, k3)
        r = max(0, self.config.open_px // s)
        if r:
            blob = cv2.morphologyEx(blob, cv2.MORPH_OPEN, np.ones((2 * r + 1,) * 2, np.uint8))
        n, labels, st, _ = cv2.connectedComponentsWithStats(blob, connectivity=8, ltype=cv2.CV_32S)
        big = st[:, cv2.CC_STAT_AREA] >= least
        big[0] = False
        if not big.any():
            return False
        if not need_motion:
            return True
        if exclude is not None:
            moving &= ~exclude[::s, ::s]
        n_moving = np.bincount(labels.ravel(), weights=moving.ravel(), minlength=n)
        return bool((big & (n_moving >= np.maximum(0.5 * self.config.moving_fraction * st[:, cv2.CC_STAT_AREA], 1.0))).any())

    # ---------------------------------------------------------------------------------- update

    def update(self, depth: np.ndarray, normal: np.ndarray, valid: np.ndarray, T_wc: np.ndarray,
               model_depth: np.ndarray | None = None, model_stable: np.ndarray | None = None,
               model_T_wc: np.ndarray | None = None, model_intrinsics: Intrinsics | None = None,
               exclude: np.ndarray | None = None) -> np.ndarray:
        """The dynamic mask (HxW bool) of a frame tracked at ``T_wc``.

        depth: HxW float32 metres (0 = none); normal: HxWx3 camera-frame unit normals; valid: HxW
        bool pixels with depth and normal (all at this masker's intrinsics). model_depth /
        model_stable: the map rendered from ``model_T_wc`` with ``model_intrinsics`` (any size):
        camera-frame depth (0 = none) and whether the surfel seen is stable; None = no map yet.
        exclude: HxW bool pixels already known to be dynamic (e.g. a class prior): they are not
        used as motion evidence of other segments but are not masked by this function.
        """
        cfg = self.config
        h, w = depth.shape
        depth = np.ascontiguousarray(depth, np.float32)
        model = None
        if model_depth is not None and model_T_wc is not None:
            stable_depth = np.where(model_stable, model_depth, 0.0) if model_stable is not None else model_depth
            model = (self._spread(np.asarray(stable_depth, np.float32)), np.linalg.inv(model_T_wc) @ T_wc,
                     model_intrinsics or self.intrinsics)
        old = None
        if self._history:
            old_depth, old_pose = self._history[0]
            old = (self._spread(old_depth), np.linalg.inv(old_pose) @ T_wc, self.intrinsics)
        min_px = max(1, int(cfg.min_fraction * h * w))
        if not self.mask.any() and cfg.coarse_check and not self._may_hold_a_region(depth, model, old, exclude, min_px,
                                                                                   need_motion=self._idle):
            # Nothing was masked last frame and no region of the size that could become a
            # candidate is unexplained now: the mask is empty, and so is the carried history (a
            # region that comes back must show motion again; only regions too small to be
            # candidates lose their history here).
            self._history.append((depth, np.asarray(T_wc, dtype=np.float64).copy()))
            self.mask = np.zeros((h, w), bool)
            self._core = self.mask
            self.last = None
            if not self._idle:
                self._since_motion.fill(_NEVER)
                self._streak.fill(0.0)
                self._idle = True
            self.skipped += 1
            return self.mask

        has = depth > 0
        front, moving, known, explained = self._evidence(depth, self._ray_x, self._ray_y, model, old, moving_too=True,
                                                         explained_too=True)
        if exclude is not None:
            front &= ~exclude
            moving &= ~exclude
        k3 = np.ones((3, 3), np.uint8)
        k_carry = np.ones((2 * cfg.carry_radius + 1,) * 2, np.uint8)
        # Histories carried from the previous frame: frames since the pixel's region last moved
        # (a min filter) and how many consecutive frames it was a candidate (a max filter).
        since_prev = cv2.erode(self._since_motion, k_carry) if cfg.carry_radius > 0 else self._since_motion
        streak_prev = cv2.dilate(self._streak, k_carry) if cfg.carry_radius > 0 else self._streak

        # Regions of unexplained pixels: the model render has holes (a point render at the map's
        # density), so the front map is closed first; an opening then drops border slivers.
        k_open = np.ones((2 * cfg.open_px + 1,) * 2, np.uint8)
        blob_px = cv2.morphologyEx(cv2.morphologyEx(front.view(np.uint8), cv2.MORPH_CLOSE, k3), cv2.MORPH_OPEN, k_open)
        blob_px = blob_px.view(bool) & has
        if self._core.any() and self._history:
            # Persistence (test 4): where last frame's region was, at its depth.
            prev_depth, prev_pose = self._history[-1]
            z_in_p, z_prev = self._sample(depth, self._ray_x, self._ray_y, np.linalg.inv(prev_pose) @ T_wc, self.intrinsics,
                                          np.where(self._core, prev_depth, np.float32(0.0)))
            still = has & (z_prev > 0) & (np.abs(z_prev - z_in_p) <= cfg.move_abs + cfg.move_rel * depth) & ~explained
            if exclude is not None:
                still &= ~exclude
            blob_px |= still
        nb, blobs = cv2.connectedComponents(blob_px.view(np.uint8), connectivity=8, ltype=cv2.CV_32S)
        # Per-region reductions over the region pixels only (few in a static scene).
        inb = np.flatnonzero(blobs.ravel())
        fb = blobs.ravel()[inb]
        b_area = np.bincount(fb, minlength=nb)
        b_moving = np.bincount(fb, weights=moving.ravel()[inb], minlength=nb)
        b_since = np.full(nb, _NEVER, np.float64)
        b_streak = np.zeros(nb, np.float64)
        if fb.size:
            # per-region min / max (scipy's labelled reductions: several times faster than
            # np.minimum.at / np.maximum.at, the same values)
            present = b_area > 0
            labels_idx = np.flatnonzero(present)
            b_since[present] = ndimage.minimum(since_prev.ravel()[inb], fb, labels_idx)
            b_streak[present] = ndimage.maximum(streak_prev.ravel()[inb], fb, labels_idx)
        big = b_area >= min_px
        moved_now = big & (b_moving >= np.maximum(cfg.moving_fraction * b_area, 1.0))
        b_since = np.where(moved_now, 0.0, np.minimum(b_since + 1.0, _NEVER))
        candidate = big & (b_since <= cfg.release_frames)
        candidate[0] = False  # label 0: not unexplained
        b_streak = np.where(candidate, b_streak + 1.0, 0.0)
        dynamic = candidate & (b_streak >= cfg.confirm_frames)
        mask = dynamic[blobs] if dynamic.any() else np.zeros((h, w), bool)
        core = mask.copy()  # what persists (test 4): the regions' own pixels, not the segments they grow into

        # Growth: the smooth segments that a dynamic region mostly explains (where the map is
        # known there) join it, so the parts of a moving object that happen to lie close to the
        # surface behind them (or over holes of the map) are masked as well.
        labels = None
        if mask.any():
            n, labels, area = self._segments(depth, normal, valid)
            flat = labels.ravel()
            s_known = np.bincount(flat, weights=known.ravel(), minlength=n)
            s_front = np.bincount(flat, weights=front.ravel(), minlength=n)
            s_dyn = np.bincount(flat, weights=mask.ravel(), minlength=n)
            grow = (area >= min_px) & (s_dyn >= min_px / 2) & (
                (s_front >= cfg.front_fraction * np.maximum(s_known, 1.0)) | (s_dyn >= cfg.front_fraction / 2 * area))
            grow[0] = False
            # Pixels the stable map explains (at its surface along their ray) join only near the
            # region (grow_explained_px): a person whose feet join the floor's segment (no crease
            # where they stand) covers a quarter of it, and the whole floor and the table on it
            # joined (walking seeds 0 and 1, frames 126-128: 70 % of the view masked for a person
            # on 21 %, and tracking lost), while a moving box's bottom rows, in front of the floor
            # by less than the tolerance, lie next to its region.
            g = cfg.grow_explained_px
            near = cv2.dilate(mask.view(np.uint8), np.ones((2 * g + 1,) * 2, np.uint8)).view(bool) if g > 0 else mask
            mask |= grow[labels] & (~explained | near)
            seeds = valid & moving & ~explained
            if cfg.grow_moving and (seeds & mask).any():  # else no segment of them can touch the mask
                # Moving pixels that the stable map does not explain, joined to a region through
                # smooth depth: a person's torso in front of a background the map saw only
                # around them (no stable surface to be in front of, test 1) moves with their
                # legs. A smooth segment would not do: the feet join the person to the floor and
                # the floor to the room. Background revealed behind a moving object moves too
                # (it lies behind what the older frame saw) but meets it across a depth step.
                # (no crease test: what separates a person from the floor is that the floor
                # does not move)
                nm, lab_m, _ = self._segments(depth, None, seeds)
                touch = np.bincount(lab_m.ravel(), weights=mask.ravel(), minlength=nm) > 0
                touch[0] = False
                if touch.any():
                    joined = touch[lab_m]
                    mask |= joined
                    # they persist like the region's own pixels (test 4): a person who stops to
                    # pull a chair keeps their whole mask, not only the part the map sees behind
                    core |= joined
        if cfg.dilate_px > 0 and mask.any():
            mask = cv2.dilate(mask.view(np.uint8), np.ones((2 * cfg.dilate_px + 1,) * 2, np.uint8)).view(bool) & has

        b_since[0], b_streak[0] = _NEVER, 0.0
        self._since_motion = b_since.astype(np.float32)[blobs]
        self._streak = b_streak.astype(np.float32)[blobs]
        # idle: no region can be a candidate without moving again (its motion is older than
        # release_frames), so the next frame needs the full test only for a region that moved
        self._idle = not mask.any() and bool((b_since > cfg.release_frames).all()) and not b_streak.any()
        self._history.append((depth, np.asarray(T_wc, dtype=np.float64).copy()))
        self.mask = mask
        self._core = core
        self.last = MotionEvidence(front=front, moving=moving, segments=labels, mask=mask)
        return mask

    # ---------------------------------------------------------------------------------- checkpoints

    def state_dict(self) -> dict:
        """The masker's history between frames: the ring buffer of depth maps ((n, H, W) float32)
        and poses ((n, 4, 4) T_wc), the per-pixel frames since motion and candidate streaks, and
        the last mask and its undilated core (HxW arrays at this masker's intrinsics), and whether the coarse check may
        skip the next frame."""
        h, w = self.mask.shape
        return {
            "history_depth": np.stack([d for d, _ in self._history]).astype(np.float32) if self._history else np.zeros((0, h, w), np.float32),
            "history_pose": np.stack([p for _, p in self._history]).astype(np.float64) if self._history else np.zeros((0, 4, 4)),
            "since_motion": self._since_motion.copy(),
            "streak": self._streak.copy(),
            "mask": self.mask.copy(),
            "core": self._core.copy(),
            "idle": bool(self._idle),
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict`; raises ValueError when a shape does not fit this masker."""
        h, w = self.mask.shape
        depth = np.asarray(state["history_depth"], dtype=np.float32)
        pose = np.asarray(state["history_pose"], dtype=np.float64)
        if depth.ndim != 3 or depth.shape[1:] != (h, w) or pose.shape != (len(depth), 4, 4):
            raise ValueError(f"motion mask state: history {depth.shape} / poses {pose.shape} do not fit {w}x{h}")
        maps = {k: np.asarray(state[k]) for k in ("since_motion", "streak", "mask")}
        for k, v in maps.items():
            if v.shape != (h, w):
                raise ValueError(f"motion mask state: {k} is {v.shape}, expected {(h, w)}")
        self._history.clear()
        for d, p in zip(depth, pose):
            self._history.append((np.ascontiguousarray(d), p.copy()))
        self._since_motion = maps["since_motion"].astype(np.float32)
        self._streak = maps["streak"].astype(np.float32)
        self.mask = maps["mask"].astype(bool)
        core = np.asarray(state.get("core", self.mask))  # checkpoints from before persistence: the mask
        if core.shape != (h, w):
            raise ValueError(f"motion mask state: core is {core.shape}, expected {(h, w)}")
        self._core = core.astype(bool)
        self._idle = bool(state["idle"])
        self.last = None
