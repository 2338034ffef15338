"""Tunable parameters of the detection part (composed into the application's YAML/CLI config)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional


@dataclass
class SimulatedNoiseConfig:
    """Noise model of the simulated detector (ground-truth boxes -> realistic CNN-like output).

    The defaults give precision ~0.7 and recall ~0.85 at IoU >= 0.7 per frame, like the
    Faster R-CNN baseline of the ObjectFusion paper (Table 1).
    """

    # probability of missing a fully visible, large box (before visibility/size terms), 0..1
    miss_base: float = 0.04
    # extra miss probability at visibility 0 (scaled by 1 - visibility), 0..1
    miss_occlusion: float = 0.5
    # boxes with sqrt(area) below this (pixels) get an extra miss probability
    small_box_px: float = 32.0
    # extra miss probability of a box of zero size (falls linearly to 0 at small_box_px), 0..1
    miss_small: float = 0.5
    # extra miss probability of a box cut by the image border ("truncated" in boxes.jsonl), 0..1
    miss_truncated: float = 0.1
    # boxes with visibility below this are never detected, 0..1
    min_visibility: float = 0.1
    # std-dev of the box-centre jitter, as a fraction of box width / height
    jitter_center: float = 0.04
    # std-dev of the log box-size jitter (0.05 = about 5 % size noise)
    jitter_size: float = 0.05
    # probability that a detected box is relabelled with a similar class, 0..1
    confusion_prob: float = 0.05
    # mean number of random false-positive boxes per frame (Poisson)
    false_positives_per_frame: float = 0.6
    # probability that a detected true box also yields a shifted duplicate, 0..1
    duplicate_prob: float = 0.15
    # offset of a duplicate, as a fraction of box size (uniform in [0.5, 1] x this, random sign)
    duplicate_offset: float = 0.35
    # mean / std-dev of true-positive scores (clipped to [0, 1]); lower for occluded boxes
    tp_score_mean: float = 0.85
    tp_score_std: float = 0.08
    # mean / std-dev of false-positive scores (random boxes, relabelled and duplicate boxes)
    fp_score_mean: float = 0.5
    fp_score_std: float = 0.12
    # random false-positive box side length range, as a fraction of the image's shorter side
    fp_min_size: float = 0.05
    fp_max_size: float = 0.4


@dataclass
class DetectionConfig:
    """Which detector runs, how often, and which classes may leave the detection stage."""

    # detector name for detection.create: nanodet | ssd | torchvision | replay:FILE | simulated
    detector: str = "nanodet"
    # run the detector on every n-th frame (frame_index % every_n == 0); 1 = every frame. With
    # selection "keyframe" this is the cap: at least every_n frames between two processed frames.
    every_n: int = 4
    # which frames go through detection, target fusion and labelling: "every_n" (frame_index %
    # every_n == 0, the paper) or "keyframe" (EnvSLAM: a frame whose view changed enough since the
    # last processed frame, by the keyframe_* criteria below, at most one every every_n frames)
    selection: str = "keyframe"
    # keyframe: camera translation (m) since the last processed frame that makes a keyframe
    keyframe_translation_m: float = 0.02
    # keyframe: camera rotation (degrees) since the last processed frame that makes a keyframe
    keyframe_rotation_deg: float = 2.0
    # keyframe: a frame whose depth points fall inside the last processed frame's view (fraction,
    # 0..1) less than this is a keyframe
    keyframe_overlap: float = 0.9
    # keyframe: a frame this many frames after the last processed one is a keyframe even if the
    # camera stood still (new evidence for the targets' scores); 0 = never
    keyframe_max_gap: int = 15
    # run the semantic stage (detection and target-map update) on a worker thread, so the SLAM
    # loop never waits for the network; a keyframe arriving while the worker is busy is not
    # queued and the next frame is considered instead. false = inline, reproducible: what
    # evaluations comparing numbers use
    asynchronous: bool = True
    # minimum detection score kept, 0..1 (None = the detector's own default)
    score_threshold: Optional[float] = None
    # IoU above which same-class boxes are suppressed by NMS, 0..1 (None = detector default)
    nms_iou: Optional[float] = None
    # classes (COCO-80 names) allowed to leave the scheduler; empty = all classes
    allow: list[str] = field(default_factory=list)
    # classes (COCO-80 names) removed from every result (scene context: known to be absent)
    deny: list[str] = field(default_factory=list)
    # path of an ONNX model / weights / replay file overriding the bundled default ("" or None = default)
    model_path: Optional[str] = None
    # onnxruntime execution device: auto (CUDA when available, else CPU) | cpu | cuda
    device: str = "auto"
    # test-time tiling (bundled ONNX detectors): also run on a tiles_cols x tiles_rows grid of
    # overlapping crops and merge by NMS (small objects appear larger in a crop); 1 x 1 = off.
    # Costs 1 + cols x rows detector calls per frame. See bench/bench_detectors.py. 2 x 1 is the
    # default: on the TUM desk sample NanoDet then finds the keyboard in 43 of 63 processed frames
    # instead of 3, the mouse in 41 instead of 17, cups in 53 instead of 22, for 3 calls a frame.
    tiles_cols: int = 2
    tiles_rows: int = 1
    # overlap of neighbouring tiles, fraction of a tile's size
    tiles_overlap: float = 0.25
    # the tiles run on every k-th processed frame only (the first, then every k-th); the others
    # run the full frame alone. 1 = every processed frame. Costs 1 + cols x rows / k detector
    # calls per processed frame on average. 1 by default: at 2 the TUM desk sample (inline run)
    # loses the keyboard's surfels (3582 -> 33), one mouse and the monitor behind
    tiles_every: int = 1
    # class-specific score thresholds, entries "class=score" (COCO-80 names), e.g. ["keyboard=0.3"];
    # classes not listed keep score_threshold (or the detector's default)
    class_score_thresholds: list[str] = field(default_factory=list)
    # seed of the simulated detector's noise
    seed: int = 0
    # noise model of the simulated detector
    simulated: SimulatedNoiseConfig = field(default_factory=SimulatedNoiseConfig)
