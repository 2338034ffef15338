"""Which detector a run uses: ``detection.detector`` of the run configuration, built with its options."""

from __future__ import annotations

from pathlib import Path

import detection
from detection.factory import with_test_time_options

from objectfusion.config import RunConfig
from objectfusion.datasets import Dataset, DatasetError


def build_detector(config: RunConfig, dataset: Dataset, onnx_threads: int | None = None):
    """The configured detector, or None for ``none`` (geometry only). ``onnx_threads``: intra-op
    threads of an onnxruntime detector (None = onnxruntime's default, one per core)."""
    d = config.detection
    name = d.detector
    if name in ("none", ""):
        return None
    options: dict = {}
    if name == "simulated":
        # Simulated detections come from the ground-truth boxes `objectfusion synth` wrote.
        if not (Path(dataset.path) / "gt" / "boxes.jsonl").is_file():
            raise DatasetError(
                f"{dataset.path}: the simulated detector needs a folder written by `objectfusion synth` "
                "(with gt/boxes.jsonl); generate one with `objectfusion synth DIR` and run on DIR"
            )
        options.update(path=dataset.path, seed=d.seed, noise=d.simulated)
    elif name in ("nanodet", "ssd"):
        if d.score_threshold is not None:
            options["score_threshold"] = d.score_threshold
        if d.nms_iou is not None:
            options["nms_iou"] = d.nms_iou
        if d.model_path:
            options["model_path"] = d.model_path
        if onnx_threads:
            options["threads"] = int(onnx_threads)
        options["device"] = d.device  # onnxruntime provider: auto | cpu | cuda
    elif name == "torchvision" and d.model_path:
        options["weights_path"] = d.model_path
    if name.startswith("replay:"):
        return replay_detector(name[len("replay:"):])
    return with_test_time_options(detection.create(name, **options), d)


def replay_detector(path: str | Path):
    """A replay detector on ``path``; a missing or malformed file is a DatasetError naming it."""
    try:
        return detection.create(f"replay:{path}")
    except (OSError, ValueError, ArithmeticError) as exc:
        raise DatasetError(f"replay detections {path}: {exc}") from None
