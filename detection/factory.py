"""``detection.create(name, **options)``: every detector by name (used by config and CLI).

Names: ``nanodet`` (default, bundled NanoDet-m COCO-80), ``ssd`` (bundled SSD-MobileNetV2
OIDv4), ``torchvision`` (Faster R-CNN, optional torchvision), ``replay:FILE`` (or ``replay`` with
``path=``; a .jsonl file or a YOLO folder), ``simulated`` (``path=`` a synthetic sequence folder,
or ``simulated:DIR``). Options go to the detector's constructor.
"""

from __future__ import annotations

from typing import Optional

from detection.base import Detector
from detection.config import DetectionConfig
from detection.scheduling import DetectionScheduler

KNOWN_DETECTORS: tuple[str, ...] = ("nanodet", "ssd", "torchvision", "replay:FILE", "simulated")


def _split(name: str) -> tuple[str, Optional[str]]:
    base, sep, arg = str(name).partition(":")
    return base.strip().lower(), (arg if sep else None)


def create(name: str = "nanodet", **options) -> Detector:
    """The detector called ``name`` built with ``options`` (see the module doc for the names)."""
    base, arg = _split(name)
    if arg is not None and base in ("replay", "simulated"):
        if "path" in options:
            raise ValueError(f"detector {name!r}: give the path either after ':' or as path=, not both")
        options["path"] = arg
    elif arg is not None:
        raise ValueError(f"detector {name!r}: only replay:FILE and simulated:DIR take a ':' argument")
    if base == "nanodet":
        from detection.nanodet import NanoDetDetector
        return NanoDetDetector(**options)
    if base == "ssd":
        from detection.ssd import SSDMobileNetV2Detector
        return SSDMobileNetV2Detector(**options)
    if base == "torchvision":
        from detection.torchvision_frcnn import TorchvisionFasterRCNNDetector
        return TorchvisionFasterRCNNDetector(**options)
    if base in ("replay", "simulated"):
        if not options.get("path"):
            raise ValueError(f"detector {base!r} needs a path: '{base}:PATH' or path=PATH")
        if base == "replay":
            from detection.replay import ReplayDetector
            return ReplayDetector(**options)
        from detection.simulated import SimulatedDetector
        return SimulatedDetector(**options)
    raise ValueError(f"unknown detector {name!r}; known detectors: {', '.join(KNOWN_DETECTORS)}")


def create_from_config(cfg: DetectionConfig, sequence_dir: Optional[str] = None) -> Detector:
    """The detector a DetectionConfig describes.

    sequence_dir: the input sequence folder; the simulated detector reads its gt/boxes.jsonl.
    ``cfg.model_path`` overrides the bundled ONNX model, is the torchvision weights file, or the
    replay file when ``cfg.detector`` is plain ``replay``.
    """
    base, arg = _split(cfg.detector)
    options: dict = {}
    if base in ("nanodet", "ssd", "torchvision"):
        if cfg.score_threshold is not None:
            options["score_threshold"] = cfg.score_threshold
        if cfg.nms_iou is not None:
            options["nms_iou"] = cfg.nms_iou
        if cfg.model_path:
            options["weights_path" if base == "torchvision" else "model_path"] = cfg.model_path
        options["device"] = cfg.device
    elif base == "replay" and arg is None:
        options["path"] = cfg.model_path
    elif base == "simulated":
        if arg is None:
            options["path"] = sequence_dir
        options.update(seed=cfg.seed, noise=cfg.simulated)
        if cfg.score_threshold is not None:
            options["score_threshold"] = cfg.score_threshold
    return with_test_time_options(create(cfg.detector, **options), cfg)


def with_test_time_options(det: Detector, cfg: DetectionConfig) -> Detector:
    """``det`` (a bundled nanodet / ssd / torchvision detector) wrapped with the config's test-time
    options: tiling (``tiles_cols`` x ``tiles_rows``) and class-specific score thresholds (the
    inner detector's own threshold is lowered to the lowest of them). Other detectors (replay,
    simulated) are returned as they are."""
    base, _ = _split(cfg.detector)
    if base not in ("nanodet", "ssd", "torchvision"):
        return det
    thresholds = {}
    if cfg.class_score_thresholds:
        from detection.class_thresholds import parse_class_thresholds

        thresholds = parse_class_thresholds(cfg.class_score_thresholds)
        default = float(getattr(det, "score_threshold", cfg.score_threshold or 0.0))
        if hasattr(det, "score_threshold"):
            det.score_threshold = min(default, *thresholds.values())
    if cfg.tiles_cols * cfg.tiles_rows > 1:
        from detection.tiling import TiledDetector

        det = TiledDetector(det, cfg.tiles_cols, cfg.tiles_rows, cfg.tiles_overlap, every=cfg.tiles_every)
    if thresholds:
        from detection.class_thresholds import ClassThresholdDetector

        det = ClassThresholdDetector(det, thresholds, default)
    return det


def create_scheduler(cfg: DetectionConfig, detector: Optional[Detector] = None,
                     sequence_dir: Optional[str] = None) -> DetectionScheduler:
    """A DetectionScheduler for ``cfg`` (builds the detector from cfg unless one is given)."""
    detector = detector if detector is not None else create_from_config(cfg, sequence_dir)
    return DetectionScheduler(detector, every_n=cfg.every_n, asynchronous=cfg.asynchronous,
                              allow=cfg.allow, deny=cfg.deny)


__all__ = ["KNOWN_DETECTORS", "create", "create_from_config", "create_scheduler"]
