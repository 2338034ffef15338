"""``objectfusion run``: a dataset through the pipeline into a run folder
(layout in :mod:`objectfusion.run_folder.layout`).

A run keeps its work whatever stops it: on SIGINT/SIGTERM (:mod:`objectfusion.run.stop_signals`)
or a fatal frame error it finishes the frame in flight and writes everything done so far, with
``summary.json`` saying ``"status": "interrupted"`` or ``"failed"``, the reason and the last frame.
Every ``checkpoint.every_frames`` frames and at every stop it writes a checkpoint
(:mod:`objectfusion.run.checkpoint`) from which ``resume=True`` continues; the resumed run's
outputs are those of an uninterrupted one.
"""

from __future__ import annotations

import errno
import logging
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

from tqdm import tqdm

from surfels.map_io import save_map
from surfels.trajectory import atomic_write_text, write_tum_trajectory

from objectfusion.config import RunConfig, yaml_io
from objectfusion.datasets import Dataset, DatasetError, open_dataset
from objectfusion.datasets.errors import StreamEnded
from objectfusion.pipeline import ObjectFusionPipeline, ProcessedFrame
from objectfusion.run.checkpoint import CheckpointError, checkpoint_root, clear_temporaries, latest_checkpoint, write_checkpoint
from objectfusion.run.detector_choice import build_detector
from objectfusion.run.frame_images import FrameImageWriter
from objectfusion.run.frame_prefetch import FramePrefetcher
from objectfusion.run.image_writer_thread import BackgroundWriter
from objectfusion.run.run_identity import identity_differences, run_identity
from objectfusion.run.semantic_channels import store_semantic_channels
from objectfusion.run.stage_timings import stage_summary
from objectfusion.run.stop_signals import StopRequest
from objectfusion.run.thread_budget import SemanticCoreYield, apply_thread_budget
from objectfusion.thread_priority import priority_lowering
from objectfusion.run_folder.layout import CONFIG_FILE, DETECTIONS_FILE, MAP_FILE, OBJECTS_FILE, SUMMARY_FILE, TRAJECTORY_FILE
from objectfusion.run_folder.prepare import holds_run, prepare_out_dir, remove_run_files
from objectfusion.run_folder.read import RunFolder, RunFolderError
from objectfusion.run_folder.write import JsonLinesWriter, atomic_write_json

log = logging.getLogger(__name__)


@dataclass
class RunResult:
    """out_dir; summary (what summary.json holds); pipeline (None when a resume found the run complete)."""

    out_dir: Path
    summary: dict
    pipeline: Optional[ObjectFusionPipeline]


@dataclass
class _Progress:
    """The loop's own state (checkpointed with the pipeline's)."""

    frames_done: int = 0  # dataset frames consumed (stepped or skipped)
    seconds: float = 0.0  # processing time of the frames done, over all sessions
    resumed_from: Optional[int] = None


def run(dataset_spec: str, out_dir: str | Path, config: RunConfig, on_frame: Optional[Callable] = None, *,
        resume: bool = False, overwrite: bool = False) -> RunResult:
    """Run the pipeline over a dataset and write the run folder. ``on_frame(pipeline, frame, result,
    processed)`` is called after every frame (the live viewer uses it).

    A folder that already holds a run is refused unless ``resume`` (continue it from its latest
    checkpoint; a folder without a run or without a usable checkpoint starts fresh) or
    ``overwrite`` (remove the old run's files, and only those). Resuming with another dataset or
    configuration raises CheckpointError listing what differs. Stopped by a signal, the run
    returns with ``summary["status"] == "interrupted"``; a failing frame writes the outputs with
    ``"failed"`` and re-raises.
    """
    t_wall = time.perf_counter()
    out = Path(out_dir)
    dataset = open_dataset(dataset_spec, config.dataset)
    if len(dataset) == 0:
        raise DatasetError(f"{dataset_spec}: no frames selected")
    prepare_out_dir(out, resume=resume, overwrite=overwrite, min_free_mb=config.output.min_free_mb)
    identity = run_identity(dataset_spec, dataset, config)
    ckpt = None
    if resume and holds_run(out):
        summary = _read_summary(out)
        if summary.get("status") == "complete" and summary.get("frames_total", len(dataset)) == len(dataset):
            log.info("%s: the run is already complete; nothing to resume", out)
            return RunResult(out, summary, None)
        clear_temporaries(out)
        ckpt = latest_checkpoint(out, device=config.slam.device)
        if ckpt is not None:
            diffs = identity_differences(ckpt.identity, identity)
            if diffs:
                raise CheckpointError(f"{out}: cannot resume, the run was started with another "
                                      + ("dataset or configuration: " + "; ".join(diffs)))
        else:
            log.warning("%s: no usable checkpoint; starting the run again from the first frame", out)
            remove_run_files(out)
    # The config goes first, so even a run that dies early records how it was started.
    atomic_write_text(out / CONFIG_FILE, yaml_io.dump_yaml(config))
    threads = apply_thread_budget(config.runtime, config.detection.asynchronous)
    detector = build_detector(config, dataset, onnx_threads=threads.onnx)
    core_yield = SemanticCoreYield(threads.torch, config.runtime.yield_core_to_semantic
                                   and config.detection.asynchronous and detector is not None)
    subset = config.dataset.start != 0 or config.dataset.stride != 1
    pipe = ObjectFusionPipeline(config, dataset.intrinsics, detector, by_timestamp=subset)
    progress = _Progress()
    det_resume: tuple[Optional[int], int] = (None, 0)
    if ckpt is not None:
        _restore(ckpt, pipe, progress, dataset)
        det_resume = (int(ckpt.state["loop"]["detections_bytes"]), int(ckpt.state["loop"]["detections_lines"]))
        log.info("%s: resuming after frame %d of %d (checkpoint %s)", out, progress.frames_done - 1, len(dataset),
                 ckpt.path.name)
    base_summary = {"dataset": str(dataset_spec), "layout": dataset.layout, "frames_total": len(dataset)}
    atomic_write_json(out / SUMMARY_FILE, {**base_summary, "status": "running", "last_frame": progress.frames_done - 1})
    seg = FrameImageWriter(out, pipe.strategies) if detector is not None else None
    try:
        det_log = JsonLinesWriter(out / DETECTIONS_FILE, *det_resume) if detector is not None else _Null()
    except OSError as exc:
        raise CheckpointError(f"cannot resume: {exc}") from None
    # Frames are decoded ahead on a reader thread and images written on a writer thread (#15).
    # Both below the loop's priority (runtime.background_nice; the semantic worker's is runtime.semantic_nice).
    background = priority_lowering(config.runtime.background_nice)
    reader = FramePrefetcher(_frames_from(dataset, progress.frames_done), config.runtime.prefetch_frames, background)
    writer = BackgroundWriter(seg.write if seg is not None else None, config.runtime.write_queue, background)

    def emit(processed: list[ProcessedFrame]) -> None:
        for p in processed:
            det_log.write({"frame": p.index, "source_index": p.source_index, "timestamp": p.timestamp,
                           "raw": [d.to_dict() for d in p.raw], "fused": [b.to_dict() for b in p.fused],
                           "dynamic": p.dynamic})
            writer.submit(p, p.color)

    def checkpoint() -> None:
        t = time.perf_counter()
        writer.flush()
        det_log.sync()
        state = {"pipeline": pipe.state_dict(),
                 "loop": {"frames_done": progress.frames_done, "seconds": progress.seconds,
                          "skipped": [[int(i), str(e)] for i, e in dataset.skipped],
                          "detections_bytes": det_log.offset, "detections_lines": det_log.lines}}
        write_checkpoint(out, progress.frames_done, identity, state, pipe.slam.map, keep=config.checkpoint.keep)
        # (after the state was taken: a resumed run's summary lacks the checkpoint times of its past)
        pipe.timings["checkpoint_ms"].append((time.perf_counter() - t) * 1e3)

    status, reason, error, consistent = "complete", "", None, True
    every = config.checkpoint.every_frames
    bar = tqdm(total=len(dataset), initial=progress.frames_done, disable=not config.output.progress,
               desc="objectfusion", unit="frame")
    with StopRequest() as stop:
        try:
            t0 = time.perf_counter()
            for i, frame, skip_error in reader:
                if skip_error is not None:
                    log.warning("skipping frame %d: %s", i, skip_error)
                    dataset.skipped.append((i, skip_error))
                else:
                    consistent = False  # a frame half stepped leaves a state no checkpoint may hold
                    core_yield.update(pipe.worker is not None and pipe.worker.busy)
                    result, processed = pipe.step(frame)
                    emit(processed)
                progress.frames_done = i + 1
                progress.seconds += time.perf_counter() - t0
                t0 = time.perf_counter()
                consistent = True
                if frame is not None and on_frame is not None:
                    on_frame(pipe, frame, result, processed)
                bar.update(1)
                if stop.requested:
                    status, reason = "interrupted", stop.signal_name
                    break
                if every > 0 and progress.frames_done % every == 0 and progress.frames_done < len(dataset):
                    emit(pipe.flush())
                    checkpoint()
        except KeyboardInterrupt:  # a run off the main thread has no handler of its own
            status, reason = "interrupted", "SIGINT"
        except DatasetError as exc:  # a bad frame under on_bad_frame: error (raised before the frame is stepped)
            status, reason, error = "failed", str(exc), exc
        except OSError as exc:  # a write failed: disk full, folder removed or made read-only
            error = _write_error(exc, out)
            status, reason = "failed", str(error)
        except BaseException as exc:
            status, reason, error = "failed", f"{type(exc).__name__}: {exc}", exc
        finally:
            bar.close()
            reader.close()
            core_yield.restore()
        # Everything done so far goes to disk, whatever stopped the loop.
        try:
            if consistent:
                emit(pipe.finish())
                checkpoint()
            else:
                pipe.finish()
        except BaseException as exc:  # the state is still written below as far as it goes
            log.error("could not finish the detections in flight or write the checkpoint: %s", exc)
            if error is None:
                status, reason, error = "failed", f"{type(exc).__name__}: {exc}", exc
        try:
            writer.close()
            det_log.close()
            finish_ms: dict[str, float] = {}
            summary = _write_outputs(out, pipe, dataset, config, progress, base_summary, detector is not None, finish_ms)
            summary.update(status=status, reason=reason, last_frame=progress.frames_done - 1,
                           resumed_from=progress.resumed_from,
                           stages_ms=stage_summary(pipe.timings, reader, writer, finish_ms),
                           threads={**threads.to_dict(), "core_yield_frames": core_yield.frames_reduced}, wall_seconds=time.perf_counter() - t_wall)
            atomic_write_json(out / SUMMARY_FILE, summary)
        except OSError as exc:
            # Nothing more can be saved; the last checkpoint and the files already written stay whole.
            write_error = _write_error(exc, out)
            if error is None or isinstance(error, RunFolderError):
                raise write_error from None
            log.error("%s", write_error)
            raise error
    if status == "complete":
        # Nothing left to resume: the checkpoints' disk space goes back.
        shutil.rmtree(checkpoint_root(out), ignore_errors=True)
    if error is not None:
        raise error
    return RunResult(out, summary, pipe)


def _write_error(exc: OSError, out: Path) -> RunFolderError:
    """A failed write as the error a user reads: which file, and why (e.g. no space left on device)."""
    where = exc.filename or out
    return RunFolderError(f"{where}: cannot write ({exc.strerror or exc}); the work saved so far is in {out}"
                          + (" and the run can continue with --resume once there is room" if exc.errno in
                             (errno.ENOSPC, errno.EDQUOT) else ""))


def _frames_from(dataset: Dataset, start: int):
    """``(i, frame, None)`` for frames ``start..`` of the dataset, or ``(i, None, error)`` for a bad
    frame when the config says skip (the loop records it: this runs on the reader thread). A bad
    frame under ``on_bad_frame: error`` raises its DatasetError at that position."""
    for i in range(start, len(dataset)):
        try:
            frame = dataset[i]
        except StreamEnded:  # a played-back stream gave fewer frames than it announced
            return
        except DatasetError as exc:
            if dataset.config.on_bad_frame != "skip":
                raise
            yield i, None, str(exc)
            continue
        yield i, frame, None


def _restore(ckpt, pipe: ObjectFusionPipeline, progress: _Progress, dataset: Dataset) -> None:
    try:
        pipe.load_state_dict(ckpt.state["pipeline"], ckpt.surfel_map)
        loop = ckpt.state["loop"]
        progress.frames_done = int(loop["frames_done"])
        progress.seconds = float(loop["seconds"])
        dataset.skipped[:] = [(int(i), str(e)) for i, e in loop["skipped"]]
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise CheckpointError(f"{ckpt.path}: state does not fit this run ({type(exc).__name__}: {exc})") from None
    if progress.frames_done != ckpt.frames_done or not 0 <= progress.frames_done <= len(dataset):
        raise CheckpointError(f"{ckpt.path}: frames done {progress.frames_done} does not fit a dataset of {len(dataset)} frames")
    progress.resumed_from = progress.frames_done


def _read_summary(out: Path) -> dict:
    try:
        return RunFolder(out).summary()
    except RunFolderError:
        return {}


def _write_outputs(out: Path, pipe: ObjectFusionPipeline, dataset: Dataset, config: RunConfig,
                   progress: _Progress, base_summary: dict, labelled: bool, finish_ms: dict[str, float]) -> dict:
    """trajectory.txt, map.surfels, objects.json of everything done (the ms of each write into
    ``finish_ms``); returns the summary dict."""
    t = time.perf_counter()
    stamps, poses = pipe.slam.trajectory()
    ok = pipe.slam.tracking_ok
    write_tum_trajectory(out / TRAJECTORY_FILE, stamps[ok], poses[ok])
    finish_ms["save_trajectory"] = (time.perf_counter() - t) * 1e3
    if config.output.save_map:
        t = time.perf_counter()
        if labelled:
            store_semantic_channels(pipe)
        save_map(pipe.slam.map, out / MAP_FILE, metadata={"dataset": base_summary["dataset"]})
        finish_ms["save_map"] = (time.perf_counter() - t) * 1e3
    if labelled:
        t = time.perf_counter()
        atomic_write_json(out / OBJECTS_FILE, {"objects": pipe.objects() + pipe.dynamic_objects()})
        finish_ms["save_objects"] = (time.perf_counter() - t) * 1e3
    n = pipe.slam.frame_count
    elapsed = progress.seconds
    return {
        **base_summary,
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
        "detector": config.detection.detector if labelled else "none",
        "processed_frames": len(pipe.timings.get("targets_ms", [])),
        "timings_ms": pipe.timing_summary(),
    }


class _Null:
    offset = lines = 0

    def write(self, record):
        pass

    def sync(self):
        pass

    def close(self):
        pass
