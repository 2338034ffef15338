"""``objectfusion run``: :mod:`~objectfusion.run.loop` drives a dataset through the pipeline and
writes the run folder; :mod:`~objectfusion.run.detector_choice` builds the configured detector;
:mod:`~objectfusion.run.frame_images` writes segmentation masks and thumbnails;
:mod:`~objectfusion.run.semantic_channels` stores the labels in the saved map;
:mod:`~objectfusion.run.stop_signals` turns SIGINT/SIGTERM into a stop after the frame in flight;
:mod:`~objectfusion.run.checkpoint` writes and verifies checkpoints of the whole run state;
:mod:`~objectfusion.run.run_identity` says whether a checkpoint belongs to this dataset and config."""

from objectfusion.run.detector_choice import build_detector
from objectfusion.run.loop import RunResult, run

__all__ = ["RunResult", "build_detector", "run"]
