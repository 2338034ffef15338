"""Segmentation convergence: how many processed frames an object needs before its IoU passes 0.7.

Issue 6 §4 asks for the paper's convergence figure (about 10 processed frames). Three pure steps:

1. **Matching map targets to ground-truth objects** (``InstanceOverlap``, ``match_targets``).
   The overlap n(t, g) = pixels where the run's instance mask says target ``t`` (> 0) and the
   ground-truth instance mask says ``g`` (0 = background or unlabelled) is accumulated over all
   the frames given. Each target goes to the ground-truth value it overlaps most, background
   included: a target that mostly covers background (a false positive, or a box that bled into
   the floor) belongs to no object and its pixels count against none. Matching is many-to-one:
   several targets (duplicates, a target split or merged over time) may belong to one object,
   whose predicted mask is then the union of their pixels. Ties go to the smaller id. Matching
   over the whole run, not per frame, keeps a target's identity fixed, as a user would see it.

2. **Per-object IoU per frame** (``object_ious``): for each ground-truth object with at least
   ``min_pixels`` pixels in the frame's ground-truth instance mask ("visible"), IoU = |P ∩ G| /
   |P ∪ G| with G its ground-truth pixels and P the pixels of the targets matched to it. Class
   labels play no part (an instance measure; class errors are in eq. 22-27). A visible object with
   no matched target in view has IoU 0.

3. **Frames to converge** (``frames_to_converge``, ``convergence``): given an object's IoUs
   x_1..x_n over the processed frames where it is visible (in processing order, frames where it is
   not visible left out), the number of frames it needs is the smallest k (1-based) such that
   x_j >= threshold for every j >= k: the count of visible processed frames up to and including
   the first frame of the final run above the threshold. If x_n < threshold it never converged
   (None). ``frames_to_first_pass`` is the smallest k with x_k >= threshold, whatever follows.
   Median and mean are over the objects that converged; ``never`` lists the others.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Iterable, Mapping, Optional, Sequence

import numpy as np

DEFAULT_THRESHOLD = 0.7
# Pixels of an object's ground-truth mask for it to count as visible in a frame (at 640x480 this
# is 0.03 % of the image): a sliver at the image border gives an IoU that says nothing.
DEFAULT_MIN_PIXELS = 100


def _as_ids(mask: np.ndarray, what: str) -> np.ndarray:
    a = np.asarray(mask)
    if a.dtype.kind not in "iu":
        raise ValueError(f"{what}: expected an integer instance mask, got dtype {a.dtype}")
    a = a.astype(np.int64, copy=False)
    if a.size and a.min() < 0:
        raise ValueError(f"{what}: instance ids must be >= 0 (0 = none), got {a.min()}")
    return a


def _check_pair(pred: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p = _as_ids(pred, "predicted instance mask")
    g = _as_ids(gt, "ground-truth instance mask")
    if p.shape != g.shape:
        raise ValueError(f"instance masks differ in shape: predicted {p.shape}, ground truth {g.shape}")
    return p.reshape(-1), g.reshape(-1)


class InstanceOverlap:
    """Accumulates n(t, g): pixels predicted as target t (> 0) whose ground truth is g (>= 0)."""

    def __init__(self) -> None:
        self.counts: dict[tuple[int, int], int] = {}

    def add(self, pred: np.ndarray, gt: np.ndarray) -> None:
        """One frame: pred HxW target ids (0 = none), gt HxW ground-truth instance ids (0 = none)."""
        p, g = _check_pair(pred, gt)
        keep = p > 0
        p, g = p[keep], g[keep]
        if p.size == 0:
            return
        pairs, n = np.unique(np.stack([p, g], axis=1), axis=0, return_counts=True)
        for (t, o), c in zip(pairs.tolist(), n.tolist()):
            self.counts[(t, o)] = self.counts.get((t, o), 0) + c


def match_targets(overlap: InstanceOverlap | Mapping[tuple[int, int], int]) -> dict[int, int]:
    """Target id -> ground-truth object id by maximum overlap (module doc, step 1); targets whose
    largest overlap is background (0) are left out."""
    counts = overlap.counts if isinstance(overlap, InstanceOverlap) else overlap
    best: dict[int, tuple[int, int]] = {}
    for (t, g), c in sorted(counts.items()):
        if t not in best or c > best[t][1]:
            best[t] = (g, c)
    return {t: g for t, (g, _) in best.items() if g > 0}


def object_ious(pred: np.ndarray, gt: np.ndarray, target_to_object: Mapping[int, int],
                objects: Optional[Iterable[int]] = None, min_pixels: int = DEFAULT_MIN_PIXELS) -> dict[int, float]:
    """IoU per visible ground-truth object in one frame (module doc, step 2).

    pred: HxW target ids; gt: HxW ground-truth instance ids; target_to_object from
    ``match_targets``; objects: the ground-truth ids to score (None = every id > 0 in ``gt``);
    an object is visible with >= min_pixels ground-truth pixels. Returns {object id: IoU}.
    """
    p, g = _check_pair(pred, gt)
    size = int(max(p.max(initial=0), max(target_to_object, default=0))) + 1
    lut = np.zeros(size, dtype=np.int64)
    for t, o in target_to_object.items():
        if t > 0:
            lut[t] = o
    obj_pred = lut[p]  # each pixel's predicted ground-truth object, 0 = none
    n = int(max(g.max(initial=0), obj_pred.max(initial=0))) + 1
    gt_area = np.bincount(g, minlength=n)
    pred_area = np.bincount(obj_pred, minlength=n)
    inter = np.bincount(g[(obj_pred == g) & (g > 0)], minlength=n)
    ids = np.flatnonzero(gt_area) if objects is None else np.asarray(sorted(set(int(o) for o in objects)), dtype=np.int64)
    out = {}
    for o in ids.tolist():
        if o <= 0 or o >= n or gt_area[o] < min_pixels:
            continue
        union = gt_area[o] + pred_area[o] - inter[o]
        out[o] = float(inter[o] / union)
    return out


def track_object_ious(frames: Sequence[tuple[np.ndarray, np.ndarray]], objects: Optional[Iterable[int]] = None,
                      min_pixels: int = DEFAULT_MIN_PIXELS) -> tuple[dict[int, list[float]], dict[int, int]]:
    """Steps 1-2 over a sequence of (pred, gt) instance-mask pairs in processing order.

    Returns ({object id: [IoU per processed frame where it is visible]}, target -> object matching).
    Callers that cannot hold all masks in memory do the same in two passes with
    ``InstanceOverlap`` / ``match_targets`` / ``object_ious``.
    """
    overlap = InstanceOverlap()
    for pred, gt in frames:
        overlap.add(pred, gt)
    matching = match_targets(overlap)
    records: dict[int, list[float]] = {}
    for pred, gt in frames:
        for o, iou in object_ious(pred, gt, matching, objects, min_pixels).items():
            records.setdefault(o, []).append(iou)
    return records, matching


def frames_to_first_pass(ious: Sequence[float], threshold: float = DEFAULT_THRESHOLD) -> Optional[int]:
    """Smallest k (1-based) with ious[k-1] >= threshold; None if never."""
    x = np.asarray(ious, dtype=np.float64)
    hit = np.flatnonzero(x >= threshold)
    return int(hit[0]) + 1 if hit.size else None


def frames_to_converge(ious: Sequence[float], threshold: float = DEFAULT_THRESHOLD) -> Optional[int]:
    """Smallest k (1-based) with ious[j] >= threshold for every j >= k-1 (0-based), i.e. the
    visible processed frames until the IoU passes the threshold for good; None if the last IoU is
    below it (or there is none)."""
    x = np.asarray(ious, dtype=np.float64)
    below = np.flatnonzero(~(x >= threshold))  # NaN counts as below
    if x.size == 0 or (below.size and below[-1] == x.size - 1):
        return None
    return int(below[-1]) + 2 if below.size else 1


@dataclass
class ObjectConvergence:
    """One object: visible processed frames, frames to first pass and to converge (None = never),
    its first and last IoU and the best one."""

    object_id: int
    visible_frames: int
    frames_to_first_pass: Optional[int]
    frames_to_converge: Optional[int]
    first_iou: float
    final_iou: float
    best_iou: float


def _stats(values: list[int]) -> tuple[Optional[float], Optional[float]]:
    if not values:
        return None, None
    return float(np.median(values)), float(np.mean(values))


@dataclass
class ConvergenceSummary:
    """Per object and over objects (median / mean over the objects that converged / passed)."""

    threshold: float
    objects: dict[int, ObjectConvergence] = field(default_factory=dict)
    median_frames_to_converge: Optional[float] = None
    mean_frames_to_converge: Optional[float] = None
    median_frames_to_first_pass: Optional[float] = None
    mean_frames_to_first_pass: Optional[float] = None
    never: list[int] = field(default_factory=list)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["objects"] = {str(k): asdict(v) for k, v in self.objects.items()}
        return d


def convergence(records: Mapping[int, Sequence[float]], threshold: float = DEFAULT_THRESHOLD) -> ConvergenceSummary:
    """Step 3 for every object of ``records`` ({object id: IoU per visible processed frame});
    objects with no visible frame are left out."""
    if not 0.0 < threshold <= 1.0:
        raise ValueError(f"convergence: threshold must lie in (0, 1], got {threshold}")
    out = ConvergenceSummary(threshold=float(threshold))
    for o in sorted(records):
        x = [float(v) for v in records[o]]
        if not x:
            continue
        out.objects[int(o)] = ObjectConvergence(int(o), len(x), frames_to_first_pass(x, threshold),
                                                frames_to_converge(x, threshold), x[0], x[-1], max(x))
    conv = [c.frames_to_converge for c in out.objects.values() if c.frames_to_converge is not None]
    first = [c.frames_to_first_pass for c in out.objects.values() if c.frames_to_first_pass is not None]
    out.median_frames_to_converge, out.mean_frames_to_converge = _stats(conv)
    out.median_frames_to_first_pass, out.mean_frames_to_first_pass = _stats(first)
    out.never = [o for o, c in out.objects.items() if c.frames_to_converge is None]
    return out
