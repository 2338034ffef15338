"""Class-prior dynamic mask: boxes of classes that move by nature, refined to the object's pixels.

A box holds much background; masking it whole would throw away the static scene behind a person.
So each box of a dynamic class is refined with depth: the mask is the box's pixels within
``depth_band_abs + depth_band_rel * z`` of the object's depth. The object's depth is the large
depth mode of the box's central part that the box *contains*: the detector boxed the object, so
its depths fill the box but not the ring of pixels just outside it, while a static occluder in
front of it (a monitor hiding a seated person's lower half) and the wall behind it run on past
the box's sides. Each candidate mode is scored by its share of the box minus its share of that
ring (both within ``object_window_m``); the nearest mode, the old rule, picked the monitor.

Boxes come from the detector every few frames (and late, on a worker thread); between detections
the last boxes of each class are kept for ``hold_frames`` frames, widened by ``grow_px`` per frame
so that a walking person stays inside.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class ClassPriorConfig:
    """Class priors of the dynamic mask."""

    # Mask the pixels of detected objects of the classes below in tracking and fusion.
    enabled: bool = True
    # COCO classes that move by nature (people and animals; vehicles for outdoor recordings).
    classes: tuple[str, ...] = ("person", "dog", "cat", "bird", "horse", "sheep", "cow", "bicycle", "motorcycle",
                                "car", "bus", "truck")
    # Boxes below this detector score are ignored.
    min_score: float = 0.4
    # Pixels within depth_band_abs + depth_band_rel * z (metres) of the object's depth belong to it
    # (a person is ~0.3-0.5 m deep).
    depth_band_abs: float = 0.35
    # Depth-proportional part of the band (fraction of z).
    depth_band_rel: float = 0.05
    # The object's depth is read in the box's central part: this fraction of its width and height.
    core_fraction: float = 0.5
    # A candidate depth of the object (a mode of the central part's depths, 5 cm bins) is scored
    # by the share of the box minus the share of the ring around it (ring_fraction of the box's
    # width and height on each side, inside the image) whose depth lies within this many metres
    # of it: narrower than a person's depth (~0.3 m), so the wall a few decimetres behind a
    # seated person is another mode.
    object_window_m: float = 0.1
    # Width of that ring, as a fraction of the box's width (sides) and height (top and bottom).
    ring_fraction: float = 0.25
    # Boxes are kept this many frames after their detection (detections run every few frames).
    hold_frames: int = 10
    # A kept box grows by this many pixels per frame on every side (at the frame's resolution; a
    # person crossing 1 m from the camera moves ~20 pixels per frame at 640x480).
    grow_px: float = 12.0
    # A box of any class whose central part (core_fraction of it) lies at least this much on the
    # frame's dynamic mask shows a moving object (a chair being pushed): it labels nothing, since
    # the map behind it holds the wall or floor, not the object. 0 = only dynamic classes skip.
    moving_box_share: float = 0.5
    # Paths of dynamic targets (objectfusion.dynamic.paths): the target map may split one person
    # into several targets (missed detections, a box that jumps when they turn), so a detection
    # joins the path of the same class whose last position lies within track_gate_m +
    # track_speed_mps * dt (dt: seconds since that position) ...
    track_gate_m: float = 0.5
    # ... the fastest a dynamic object is expected to move (walking: ~1.4 m/s) ...
    track_speed_mps: float = 1.5
    # ... as long as that path was seen within this many seconds (a longer gap starts a new path:
    # the gate would then span the room).
    track_gap_s: float = 3.0
    # Two dynamic boxes of one class in one frame are one object when this much of the smaller
    # lies inside the other (NanoDet on the TUM sample boxes the seated person and, inside, their
    # head): the lower-scored one is dropped. 0 = keep both.
    duplicate_overlap: float = 0.6
    # objects.json lists paths of at least this many detections (a single box is more often a
    # false detection than a visit; detections.jsonl keeps every box).
    min_path_detections: int = 2


def box_pixels(box, shape: tuple[int, int], grow: float = 0.0) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1): the pixel columns [x0, x1) and rows [y0, y1) that ``box`` (x_left, y_top,
    width, height in pixels), widened by ``grow`` pixels on every side, covers in an image of
    ``shape`` (H, W), clipped to it (empty when x1 <= x0 or y1 <= y0)."""
    h, w = shape
    x0 = int(max(0, np.floor(box.x_left - grow)))
    y0 = int(max(0, np.floor(box.y_top - grow)))
    x1 = int(min(w, np.ceil(box.x_left + box.width + grow)))
    y1 = int(min(h, np.ceil(box.y_top + box.height + grow)))
    return x0, y0, x1, y1


def object_depth(depth: np.ndarray, x0: int, y0: int, x1: int, y1: int, config: ClassPriorConfig) -> float | None:
    """The depth (metres) of the object boxed by pixel columns [x0, x1) and rows [y0, y1) of
    ``depth`` (HxW float32 metres, 0 = none), or None when its central part has no depth.

    Candidates are the modes of the central part's depths (5 cm bins holding at least a fifth of
    the largest); each is scored by the share of the box's pixels minus the share of the ring's
    pixels (``ring_fraction`` of the box around it, inside the image) within ``object_window_m``
    of the bin; the best one's depth is the median of the central part's depths within that
    window (the nearest of equal scores).
    """
    h, w = depth.shape
    win = depth[y0:y1, x0:x1]
    cw, ch = (x1 - x0) * config.core_fraction / 2, (y1 - y0) * config.core_fraction / 2
    cx, cy = (x1 - x0) / 2, (y1 - y0) / 2
    core = win[int(cy - ch): int(np.ceil(cy + ch)), int(cx - cw): int(np.ceil(cx + cw))]
    z = core[core > 0]
    if z.size == 0:
        return None
    step = 0.05
    edges = z.min() + step * np.arange(int((z.max() - z.min()) / step) + 2)
    hist, _ = np.histogram(z, bins=edges)
    cand = np.flatnonzero(hist >= 0.2 * hist.max())
    if cand.size == 1:
        return float(np.median(z[(z >= edges[cand[0]]) & (z <= edges[cand[0] + 1])]))
    gx, gy = max(2, int(round(config.ring_fraction * (x1 - x0)))), max(2, int(round(config.ring_fraction * (y1 - y0))))
    X0, Y0, X1, Y1 = max(0, x0 - gx), max(0, y0 - gy), min(w, x1 + gx), min(h, y1 + gy)
    big = depth[Y0:Y1, X0:X1]
    ring = np.ones(big.shape, bool)
    ring[y0 - Y0: y1 - Y0, x0 - X0: x1 - X0] = False
    n_box, n_ring = win.size, int(ring.sum())
    centre = 0.5 * (edges[cand] + edges[cand + 1])  # (K,) candidate depths
    lo, hi = centre - config.object_window_m, centre + config.object_window_m
    zb = np.sort(win[win > 0])
    share_box = (np.searchsorted(zb, hi, "right") - np.searchsorted(zb, lo, "left")) / n_box
    share_ring = np.zeros(len(cand))
    if n_ring:
        zr = big[ring]
        zr = np.sort(zr[zr > 0])
        share_ring = (np.searchsorted(zr, hi, "right") - np.searchsorted(zr, lo, "left")) / n_ring
    k = int(np.argmax(share_box - share_ring))  # the first (nearest) of equal scores
    near = z[(z >= lo[k]) & (z <= hi[k])]
    return float(np.median(near))


def class_prior_mask(boxes, depth: np.ndarray, config: ClassPriorConfig, grow: float = 0.0) -> np.ndarray:
    """HxW bool: pixels of the dynamic-class objects in ``boxes`` (objects with x_left, y_top, width,
    height in pixels of ``depth``, label and score; e.g. ``objectfusion.targets.boxes.Box``).

    depth: HxW float32 metres (0 = none). grow: pixels added to every side of every box.
    """
    h, w = depth.shape
    mask = np.zeros((h, w), bool)
    classes = set(config.classes)
    for b in boxes:
        if b.label not in classes or b.score < config.min_score:
            continue
        x0, y0, x1, y1 = box_pixels(b, (h, w), grow)
        if x1 <= x0 or y1 <= y0:
            continue
        z_obj = object_depth(depth, x0, y0, x1, y1, config)
        if z_obj is None:
            continue
        win = depth[y0:y1, x0:x1]
        band = config.depth_band_abs + config.depth_band_rel * z_obj
        mask[y0:y1, x0:x1] |= (win > 0) & (np.abs(win - z_obj) <= band)
    return mask


@dataclass
class ClassPriorMasker:
    """Keeps the latest dynamic-class boxes between detections and masks each frame with them."""

    config: ClassPriorConfig
    _boxes: list = field(default_factory=list)
    _frame: int = -1

    @property
    def boxes(self) -> list:
        """The kept dynamic-class boxes (from frame :attr:`frame`)."""
        return list(self._boxes)

    @property
    def frame(self) -> int:
        """The frame the kept boxes were detected on (-1: none yet)."""
        return self._frame

    def update_boxes(self, boxes, frame_index: int) -> None:
        """Boxes detected on frame ``frame_index`` (replacing the kept ones)."""
        classes = set(self.config.classes)
        self._boxes = [b for b in boxes if b.label in classes and b.score >= self.config.min_score]
        self._frame = int(frame_index)

    def mask(self, depth: np.ndarray, frame_index: int) -> np.ndarray | None:
        """The frame's class-prior mask, or None when there is nothing to mask."""
        if not self.config.enabled or not self._boxes:
            return None
        age = int(frame_index) - self._frame
        if age > self.config.hold_frames or age < 0:
            return None
        m = class_prior_mask(self._boxes, depth, self.config, grow=self.config.grow_px * age)
        return m if m.any() else None
