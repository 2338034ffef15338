"""``objectfusion run``: :mod:`~objectfusion.run.loop` drives a dataset through the pipeline and
writes the run folder; :mod:`~objectfusion.run.detector_choice` builds the configured detector;
:mod:`~objectfusion.run.frame_images` writes segmentation masks and thumbnails;
:mod:`~objectfusion.run.semantic_channels` stores the labels in the saved map."""

from objectfusion.run.detector_choice import build_detector
from objectfusion.run.loop import RunResult, run

__all__ = ["RunResult", "build_detector", "run"]
