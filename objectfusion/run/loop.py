"""``objectfusion run``: a dataset through the pipeline into a run folder
(layout in :mod:`objectfusion.run_folder.layout`)."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

from tqdm import tqdm

from surfels.map_io import save_map
from surfels.trajectory import atomic_write_text, write_tum_trajectory

from objectfusion.config import RunConfig, yaml_io
from objectfusion.datasets import DatasetError, open_dataset
from objectfusion.pipeline import ObjectFusionPipeline, ProcessedFrame
from objectfusion.run.detector_choice import build_detector
from objectfusion.run.frame_images import FrameImageWriter
from objectfusion.run.frame_prefetch import FramePrefetcher
from objectfusion.run.image_writer_thread import BackgroundWriter
from objectfusion.run.stage_timings import stage_summary
from objectfusion.run.thread_budget import apply_thread_budget
from objectfusion.run.semantic_channels import store_semantic_channels
from objectfusion.run_folder.layout import CONFIG_FILE, DETECTIONS_FILE, MAP_FILE, OBJECTS_FILE, SUMMARY_FILE, TRAJECTORY_FILE
from objectfusion.run_folder.write import JsonLinesWriter, atomic_write_json

log = logging.getLogger(__name__)


@dataclass
class RunResult:
    out_dir: Path
    summary: dict
    pipeline: ObjectFusionPipeline


def run(dataset_spec: str, out_dir: str | Path, config: RunConfig,
        on_frame: Optional[Callable] = None) -> RunResult:
    """Run the pipeline over a dataset and write the run folder. ``on_frame(pipeline, frame, result,
    processed)`` is called after every frame (the live viewer uses it)."""
    t_wall = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    dataset = open_dataset(dataset_spec, config.dataset)
    if len(dataset) == 0:
        raise DatasetError(f"{dataset_spec}: no frames selected")
    # The config goes first, so even a run that dies early records how it was started.
    atomic_write_text(out / CONFIG_FILE, yaml_io.dump_yaml(config))
    threads = apply_thread_budget(config.runtime, config.detection.asynchronous)
    detector = build_detector(config, dataset, onnx_threads=threads.onnx)
    subset = config.dataset.start != 0 or config.dataset.stride != 1
    pipe = ObjectFusionPipeline(config, dataset.intrinsics, detector, by_timestamp=subset)
    seg = FrameImageWriter(out, pipe.strategies) if detector is not None else None
    t_start = time.perf_counter()
    n = 0
    reader = FramePrefetcher(dataset, config.runtime.prefetch_frames)
    writer = BackgroundWriter(seg.write if seg is not None else None, config.runtime.write_queue)
    with reader, writer, JsonLinesWriter(out / DETECTIONS_FILE) if detector is not None else _Null() as det_log:
        def emit(processed: list[ProcessedFrame]) -> None:
            for p in processed:
                det_log.write({"frame": p.index, "source_index": p.source_index, "timestamp": p.timestamp,
                               "raw": [d.to_dict() for d in p.raw], "fused": [b.to_dict() for b in p.fused],
                               "dynamic": p.dynamic})
                writer.submit(p, p.color)

        for frame in tqdm(reader, total=len(dataset), disable=not config.output.progress, desc="objectfusion",
                          unit="frame"):
            result, processed = pipe.step(frame)
            emit(processed)
            if on_frame is not None:
                on_frame(pipe, frame, result, processed)
            n += 1
        emit(pipe.finish())
    elapsed = time.perf_counter() - t_start
    finish_ms: dict[str, float] = {}
    t = time.perf_counter()
    stamps, poses = pipe.slam.trajectory()
    ok = pipe.slam.tracking_ok
    write_tum_trajectory(out / TRAJECTORY_FILE, stamps[ok], poses[ok])
    finish_ms["save_trajectory"] = (time.perf_counter() - t) * 1e3
    if config.output.save_map:
        t = time.perf_counter()
        if detector is not None:
            store_semantic_channels(pipe)
        save_map(pipe.slam.map, out / MAP_FILE, metadata={"dataset": str(dataset_spec)})
        finish_ms["save_map"] = (time.perf_counter() - t) * 1e3
    if detector is not None:
        t = time.perf_counter()
        atomic_write_json(out / OBJECTS_FILE, {"objects": pipe.objects() + pipe.dynamic_objects()})
        finish_ms["save_objects"] = (time.perf_counter() - t) * 1e3
    summary = {
        "dataset": str(dataset_spec),
        "layout": dataset.layout,
        "frames": n,
        "frames_skipped": [{"index": i, "error": e} for i, e in dataset.skipped],
        "seconds": elapsed,
        "fps": n / elapsed if elapsed > 0 else 0.0,
        "tracking_failures": len(pipe.tracking_failures),
        "tracking_failure_frames": [{"index": i, "reason": r} for i, r in pipe.tracking_failures],
        "surfels": len(pipe.slam.map),
        "intrinsics": dataset.intrinsics.to_dict(),
        "detector": config.detection.detector if detector is not None else "none",
        "processed_frames": len(pipe.timings.get("targets_ms", [])),
        "timings_ms": pipe.timing_summary(),
        "stages_ms": stage_summary(pipe.timings, reader, writer, finish_ms),
        "threads": threads.to_dict(),
    }
    summary["wall_seconds"] = time.perf_counter() - t_wall
    atomic_write_json(out / SUMMARY_FILE, summary)
    return RunResult(out, summary, pipe)


class _Null:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return None

    def write(self, record):
        pass
