"""``objectfusion run``: a dataset through the pipeline into a run folder (see objectfusion.outputs)."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

import cv2
import numpy as np
import torch
from tqdm import tqdm

import detection
from surfels.map_io import save_map
from surfels.trajectory import atomic_write_text, write_tum_trajectory

from objectfusion import configuration
from objectfusion.config import RunConfig
from objectfusion.datasets import Dataset, DatasetError, open_dataset
from objectfusion.labelling.map_channels import label_state
from objectfusion.labelling.segmentation import colorize, surfel_classes
from objectfusion.outputs import JsonLinesWriter, atomic_write_json, atomic_write_png
from objectfusion.pipeline import ObjectFusionPipeline, ProcessedFrame

log = logging.getLogger(__name__)

MAP_FILE = "map.surfels"
THUMBNAIL_WIDTH = 160


@dataclass
class RunResult:
    out_dir: Path
    summary: dict
    pipeline: ObjectFusionPipeline


def build_detector(config: RunConfig, dataset: Dataset):
    """The configured detector, or None for ``none`` (geometry only)."""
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
    elif name == "torchvision" and d.model_path:
        options["weights_path"] = d.model_path
    return detection.create(name, **options)


class _FrameImageWriter:
    """Per processed frame: segmentation masks and previews per strategy, and a thumbnail."""

    def __init__(self, out: Path, strategies: tuple[str, ...]) -> None:
        self.thumbnails = out / "thumbnails"
        self.thumbnails.mkdir(exist_ok=True)
        self.dirs = {}
        for s in strategies:
            d = out / "segmentation" / s
            (d / "instance").mkdir(parents=True, exist_ok=True)
            self.dirs[s] = d

    def write(self, p: ProcessedFrame, color: Optional[np.ndarray]) -> None:
        if color is not None:
            # Small thumbnails for the viewer's frustums and playback panel.
            h, w = color.shape[:2]
            small = cv2.resize(color, (THUMBNAIL_WIDTH, max(1, round(h * THUMBNAIL_WIDTH / w))), interpolation=cv2.INTER_AREA)
            cv2.imwrite(str(self.thumbnails / f"{p.index:06d}.jpg"), cv2.cvtColor(small, cv2.COLOR_RGB2BGR))
        for s, d in self.dirs.items():
            cls, inst = p.class_masks[s], p.instance_masks[s]
            atomic_write_png(d / f"{p.index:06d}.png", cls)
            atomic_write_png(d / "instance" / f"{p.index:06d}.png", inst.astype(np.uint16))
            atomic_write_png(d / f"{p.index:06d}_color.png", colorize(cls, inst, color))


def run(dataset_spec: str, out_dir: str | Path, config: RunConfig,
        on_frame: Optional[Callable] = None) -> RunResult:
    """Run the pipeline over a dataset and write the run folder. ``on_frame(pipeline, frame, result,
    processed)`` is called after every frame (the live viewer uses it)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    dataset = open_dataset(dataset_spec, config.dataset)
    if len(dataset) == 0:
        raise DatasetError(f"{dataset_spec}: no frames selected")
    # The config goes first, so even a run that dies early records how it was started.
    atomic_write_text(out / "config.yaml", configuration.dump_yaml(config))
    detector = build_detector(config, dataset)
    subset = config.dataset.start != 0 or config.dataset.stride != 1
    pipe = ObjectFusionPipeline(config, dataset.intrinsics, detector, by_timestamp=subset)
    seg = _FrameImageWriter(out, pipe.strategies) if detector is not None else None
    colors: dict[int, np.ndarray] = {}
    t_start = time.perf_counter()
    n = 0
    with JsonLinesWriter(out / "detections.jsonl") if detector is not None else _Null() as det_log:
        def emit(processed: list[ProcessedFrame]) -> None:
            for p in processed:
                det_log.write({"frame": p.index, "source_index": p.source_index, "timestamp": p.timestamp,
                               "raw": [d.to_dict() for d in p.raw], "fused": [b.to_dict() for b in p.fused]})
                seg.write(p, colors.pop(p.index, None))

        for frame in tqdm(dataset, total=len(dataset), disable=not config.output.progress, desc="objectfusion",
                          unit="frame"):
            if detector is not None and pipe.scheduler.is_selected(frame.index):
                colors[frame.index] = frame.color
            result, processed = pipe.step(frame)
            emit(processed)
            if on_frame is not None:
                on_frame(pipe, frame, result, processed)
            n += 1
        emit(pipe.finish())
    elapsed = time.perf_counter() - t_start
    stamps, poses = pipe.slam.trajectory()
    ok = pipe.slam.tracking_ok
    write_tum_trajectory(out / "trajectory.txt", stamps[ok], poses[ok])
    if config.output.save_map:
        if detector is not None:
            _store_semantic_channels(pipe)
        save_map(pipe.slam.map, out / MAP_FILE, metadata={"dataset": str(dataset_spec)})
    if detector is not None:
        atomic_write_json(out / "objects.json", {"objects": pipe.objects()})
    summary = {
        "dataset": str(dataset_spec),
        "layout": dataset.layout,
        "frames": n,
        "frames_skipped": [{"index": i, "error": e} for i, e in dataset.skipped],
        "seconds": elapsed,
        "fps": n / elapsed if elapsed > 0 else 0.0,
        "tracking_failures": len(pipe.tracking_failures),
        "tracking_failure_frames": [{"index": i, "reason": r} for i, r in pipe.tracking_failures],
        # Failures, lost intervals, relocalisations (accepted, with their source) and rejected
        # relocalisation candidates, frame numbers as in tracking_failure_frames.
        "tracking_events": pipe.slam.events.to_dict(),
        "surfels": len(pipe.slam.map),
        "intrinsics": dataset.intrinsics.to_dict(),
        "detector": config.detection.detector if detector is not None else "none",
        "processed_frames": len(pipe.timings.get("targets_ms", [])),
        "timings_ms": pipe.timing_summary(),
    }
    atomic_write_json(out / "summary.json", summary)
    return RunResult(out, summary, pipe)


def _store_semantic_channels(pipe: ObjectFusionPipeline) -> None:
    """Write the per-surfel decision (class id or -1, target id or 0) as the map's
    ``semantic_class`` / ``semantic_instance`` channels, so a saved map carries its labels in the
    form the viewer and the exporter read, independent of the labeller's working channels."""
    surfel_map = pipe.slam.map
    state = label_state(surfel_map)
    rows = torch.arange(len(surfel_map))
    cls, inst = surfel_classes(state, rows, pipe.config.segmentation)
    for name, values in (("semantic_class", cls.to(torch.int32) - 1), ("semantic_instance", inst.to(torch.int32))):
        if not surfel_map.has_channel(name):
            surfel_map.add_channel(name, None, torch.int32, 0)
        surfel_map.channel(name)[:] = values.reshape(surfel_map.channel(name).shape)


class _Null:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return None

    def write(self, record):
        pass
