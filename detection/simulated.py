"""Simulated detector: ground-truth boxes of a synthetic scene through a seeded noise model.

It reads the boxes that the synthetic generator writes beside the frames, ``DIR/gt/boxes.jsonl``,
one JSON line per frame::

    {"index": 0, "timestamp": 0.0,
     "boxes": [{"x_left": 10, "y_top": 20, "width": 50, "height": 40, "class_name": "cup",
                "class_id": 41, "instance_id": 3, "visibility": 0.8}]}

(pixels; visibility = visible fraction of the object's projection, 0..1; an optional
``"truncated": true`` marks a box cut by the image border; other fields are ignored), and turns
each frame's boxes into CNN-like detections (:class:`detection.config.SimulatedNoiseConfig`):

- misses: p_miss = miss_base + miss_occlusion (1 - visibility) + miss_small max(0, 1 - sqrt(area)
  / small_box_px) + miss_truncated [box cut by the image border], clipped to [0, 1]; boxes below
  ``min_visibility`` are never detected;
- box jitter: centre += N(0, jitter_center * size), size *= exp(N(0, jitter_size));
- class confusion: with ``confusion_prob`` a detected box takes a similar class (``SIMILAR_CLASSES``;
  classes without one keep theirs) and a false-positive-like score;
- false positives: Poisson(false_positives_per_frame) random boxes of classes present in
  the ground truth, and with ``duplicate_prob`` a shifted duplicate of a detected box;
- scores: true boxes N(tp_score_mean - 0.2 (1 - visibility), tp_score_std), false ones
  N(fp_score_mean, fp_score_std), clipped to [0.01, 1]; detections below ``score_threshold``
  are dropped.

Determinism: frame i's output depends only on (seed, i), never on call order
(``np.random.default_rng([seed, i])``). Each detection's ``extras`` tells what it is:
``{"kind": "true" | "confused" | "duplicate" | "random", "instance_id": id or -1}`` (for analysis
only; fusion must not use it).
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Optional

import numpy as np

from detection.config import SimulatedNoiseConfig
from detection.types import Detection
from detection.vocabulary import COCO80, class_id as coco_id

BOXES_FILE = Path("gt") / "boxes.jsonl"

#: Classes a detector plausibly confuses a class with (COCO-80 names).
SIMILAR_CLASSES: dict[str, tuple[str, ...]] = {
    "cup": ("bowl", "vase", "wine glass"), "bowl": ("cup",), "wine glass": ("cup", "bottle"),
    "bottle": ("vase", "cup"), "vase": ("bottle", "cup"), "tv": ("laptop", "microwave"),
    "laptop": ("tv", "keyboard"), "keyboard": ("laptop", "remote"), "mouse": ("remote", "cell phone"),
    "remote": ("cell phone", "mouse"), "cell phone": ("remote", "mouse"), "book": ("laptop", "cell phone"),
    "chair": ("couch", "bench"), "couch": ("chair", "bed"), "bed": ("couch",), "bench": ("chair",),
    "dining table": ("bench", "bed"), "potted plant": ("vase",),
    "teddy bear": ("dog", "cat"), "cat": ("dog",), "dog": ("cat",), "microwave": ("oven", "tv"),
    "oven": ("microwave",), "refrigerator": ("oven",), "sink": ("toilet",), "toilet": ("sink",),
    "backpack": ("handbag", "suitcase"), "handbag": ("backpack",), "suitcase": ("backpack",),
    "apple": ("orange",), "orange": ("apple",), "clock": ("vase",), "scissors": ("knife",),
    "knife": ("fork", "spoon"), "fork": ("spoon", "knife"), "spoon": ("fork", "knife"),
}


@dataclass(frozen=True)
class GroundTruthBox:
    """One ground-truth box of a synthetic frame (pixels; visibility 0..1)."""

    x_left: float
    y_top: float
    width: float
    height: float
    class_name: str
    class_id: int
    instance_id: int
    visibility: float
    truncated: bool = False

    def as_detection(self, frame_index: int = -1) -> Detection:
        return Detection(self.x_left, self.y_top, self.width, self.height, self.class_name,
                         self.class_id, 1.0, frame_index, {"instance_id": self.instance_id})


@dataclass(frozen=True)
class GroundTruthFrame:
    index: int
    timestamp: float
    boxes: tuple[GroundTruthBox, ...]


def read_gt_boxes(path: str | os.PathLike) -> dict[int, GroundTruthFrame]:
    """Read ``boxes.jsonl`` (the file, or a synthetic sequence folder holding gt/boxes.jsonl)."""
    path = Path(path)
    if path.is_dir():
        path = path / BOXES_FILE
    if not path.is_file():
        raise FileNotFoundError(f"ground-truth boxes not found: {path} (the synthetic generator writes "
                                f"DIR/{BOXES_FILE.as_posix()})")
    frames: dict[int, GroundTruthFrame] = {}
    with open(path, encoding="utf-8") as f:
        for number, line in enumerate(f, 1):
            if not line.strip():
                continue
            where = f"{path}:{number}"
            try:
                record = json.loads(line)
                index = int(record["index"])
                boxes = []
                for k, b in enumerate(record.get("boxes", [])):
                    name = str(b["class_name"])
                    if name not in COCO80:
                        raise ValueError(f"{where} box {k}: class_name {name!r} is not a COCO-80 name")
                    boxes.append(GroundTruthBox(float(b["x_left"]), float(b["y_top"]), float(b["width"]),
                                                float(b["height"]), name, int(b.get("class_id", coco_id(name))),
                                                int(b.get("instance_id", -1)), float(b.get("visibility", 1.0)),
                                                bool(b.get("truncated", False))))
            except json.JSONDecodeError as err:
                raise ValueError(f"{where}: not valid JSON ({err})") from None
            except KeyError as err:
                raise ValueError(f"{where}: missing field {err} (expected index, boxes[x_left, y_top, width, "
                                 "height, class_name, ...])") from None
            frames[index] = GroundTruthFrame(index, float(record.get("timestamp", index)), tuple(boxes))
    return frames


def miss_probability(visibility: np.ndarray, width: np.ndarray, height: np.ndarray,
                     cfg: SimulatedNoiseConfig, truncated: Optional[np.ndarray] = None) -> np.ndarray:
    """Probability that a ground-truth box is not detected (before class confusion).

    visibility 0..1; width, height in pixels; truncated: bool per box (cut by the image border)."""
    vis = np.clip(np.asarray(visibility, dtype=np.float64), 0.0, 1.0)
    side = np.sqrt(np.clip(np.asarray(width, dtype=np.float64) * np.asarray(height, dtype=np.float64), 0, None))
    small = np.clip(1.0 - side / cfg.small_box_px, 0.0, 1.0) if cfg.small_box_px > 0 else 0.0
    p = cfg.miss_base + cfg.miss_occlusion * (1.0 - vis) + cfg.miss_small * small
    if truncated is not None:
        p = p + cfg.miss_truncated * np.asarray(truncated, dtype=np.float64)
    return np.where(vis < cfg.min_visibility, 1.0, np.clip(p, 0.0, 1.0))


class SimulatedDetector:
    """CNN-like detections from ground-truth boxes (see module doc for the noise model).

    path: synthetic sequence folder (with gt/boxes.jsonl) or the boxes.jsonl file itself;
    seed: noise seed; noise: a SimulatedNoiseConfig (or pass its fields as keyword options);
    score_threshold: detections scoring below it are dropped (0..1).
    """

    name = "simulated"
    classes: tuple[str, ...] = COCO80

    def __init__(self, path: str | os.PathLike, seed: int = 0, noise: Optional[SimulatedNoiseConfig] = None,
                 score_threshold: float = 0.3, **noise_fields):
        known = {f.name for f in fields(SimulatedNoiseConfig)}
        unknown = sorted(set(noise_fields) - known)
        if unknown:
            raise TypeError(f"simulated detector: unknown noise option(s) {unknown}; known: {sorted(known)}")
        base = asdict(noise) if noise is not None else {}
        self.noise = SimulatedNoiseConfig(**{**base, **noise_fields})
        self.seed = int(seed)
        self.score_threshold = float(score_threshold)
        self.frames = read_gt_boxes(path)
        self._index_by_stamp = {round(f.timestamp, 6): i for i, f in self.frames.items()}
        present = sorted({b.class_name for f in self.frames.values() for b in f.boxes}, key=coco_id)
        # Random false positives take classes that occur in the scene (what a detector trained on
        # the same domain hallucinates), falling back to all classes for an empty scene.
        self._fp_classes = tuple(present) or COCO80

    def ground_truth(self, frame_index: int) -> list[Detection]:
        """Frame ``frame_index``'s ground-truth boxes as Detection records (score 1)."""
        frame = self.frames.get(int(frame_index))
        return [] if frame is None else [b.as_detection(int(frame_index)) for b in frame.boxes]

    def _frame_index(self, frame_index: Optional[int], timestamp: Optional[float]) -> int:
        if frame_index is not None:
            return int(frame_index)
        if timestamp is not None and round(float(timestamp), 6) in self._index_by_stamp:
            return self._index_by_stamp[round(float(timestamp), 6)]
        raise ValueError("SimulatedDetector.detect needs frame_index= (or a timestamp stored in boxes.jsonl)")

    def detect(self, rgb: Optional[np.ndarray] = None, frame_index: Optional[int] = None,
               timestamp: Optional[float] = None, image_size: Optional[tuple[int, int]] = None) -> list[Detection]:
        """Noisy detections of frame ``frame_index`` (``rgb`` only gives the image size W x H)."""
        index = self._frame_index(frame_index, timestamp)
        if rgb is not None:
            height, width = rgb.shape[:2]
        elif image_size is not None:
            width, height = image_size
        else:
            raise ValueError("SimulatedDetector.detect needs the frame (rgb) or image_size=(width, height)")
        frame = self.frames.get(index)
        boxes = frame.boxes if frame is not None else ()
        rng = np.random.default_rng([self.seed, index])
        return self._noisy(boxes, rng, width, height, index)

    def _noisy(self, boxes, rng: np.random.Generator, width: int, height: int, index: int) -> list[Detection]:
        cfg = self.noise
        n = len(boxes)
        # Draw every random number up front in fixed shapes so the stream does not depend on branches.
        xywh = np.array([[b.x_left, b.y_top, b.width, b.height] for b in boxes], dtype=np.float64).reshape(n, 4)
        vis = np.array([b.visibility for b in boxes], dtype=np.float64)
        truncated = np.array([b.truncated for b in boxes], dtype=bool)
        detected = rng.random(n) >= miss_probability(vis, xywh[:, 2], xywh[:, 3], cfg, truncated)
        centre = xywh[:, :2] + xywh[:, 2:] / 2 + rng.normal(0.0, cfg.jitter_center, (n, 2)) * xywh[:, 2:]
        size = xywh[:, 2:] * np.exp(rng.normal(0.0, cfg.jitter_size, (n, 2)))
        confused = rng.random(n) < cfg.confusion_prob
        confusion_pick = rng.random(n)
        tp_scores = rng.normal(cfg.tp_score_mean - 0.2 * (1.0 - vis), cfg.tp_score_std)
        fp_scores = rng.normal(cfg.fp_score_mean, cfg.fp_score_std, n)
        duplicated = rng.random(n) < cfg.duplicate_prob
        dup_shift = rng.uniform(0.5, 1.0, (n, 2)) * cfg.duplicate_offset * rng.choice([-1.0, 1.0], (n, 2))
        dup_scores = rng.normal(cfg.fp_score_mean, cfg.fp_score_std, n)

        out: list[tuple[np.ndarray, str, float, dict]] = []
        for k, b in enumerate(boxes):
            if not detected[k]:
                continue
            box = np.concatenate([centre[k] - size[k] / 2, centre[k] + size[k] / 2])
            similar = SIMILAR_CLASSES.get(b.class_name, ())
            if confused[k] and similar:
                name = similar[int(confusion_pick[k] * len(similar))]
                out.append((box, name, fp_scores[k], {"kind": "confused", "instance_id": b.instance_id}))
            else:
                out.append((box, b.class_name, tp_scores[k], {"kind": "true", "instance_id": b.instance_id}))
            if duplicated[k]:
                shift = np.tile(dup_shift[k] * size[k], 2)
                out.append((box + shift, out[-1][1], dup_scores[k],
                            {"kind": "duplicate", "instance_id": b.instance_id}))

        n_fp = rng.poisson(cfg.false_positives_per_frame)
        short = min(width, height)
        sides = rng.uniform(cfg.fp_min_size, cfg.fp_max_size, n_fp) * short
        aspect = np.exp(rng.uniform(-0.5, 0.5, n_fp))
        fw, fh = sides * np.sqrt(aspect), sides / np.sqrt(aspect)
        fx, fy = rng.uniform(0, 1, n_fp) * (width - fw), rng.uniform(0, 1, n_fp) * (height - fh)
        fcls = rng.integers(0, len(self._fp_classes), n_fp)
        fscore = rng.normal(cfg.fp_score_mean, cfg.fp_score_std, n_fp)
        for k in range(n_fp):
            out.append((np.array([fx[k], fy[k], fx[k] + fw[k], fy[k] + fh[k]]), self._fp_classes[fcls[k]],
                        fscore[k], {"kind": "random", "instance_id": -1}))

        dets = []
        for box, name, score, extras in out:
            x0, y0 = max(box[0], 0.0), max(box[1], 0.0)
            x1, y1 = min(box[2], float(width)), min(box[3], float(height))
            score = float(np.clip(score, 0.01, 1.0))
            if x1 - x0 < 2.0 or y1 - y0 < 2.0 or score < self.score_threshold:
                continue
            dets.append(Detection.from_xyxy(x0, y0, x1, y1, name, coco_id(name), score,
                                            frame_index=index, extras=extras))
        dets.sort(key=lambda d: -d.score)
        return dets
