"""detection: 2D object detectors behind one interface (independent of surfels and objectfusion).

``detection.create(name, **options)`` builds a detector (nanodet | ssd | torchvision |
replay:FILE | simulated); every detector has ``detect(rgb, frame_index=None, timestamp=None)``
returning :class:`Detection` records in the COCO-80 vocabulary. ``DetectionScheduler`` runs a
detector every N frames, optionally on a worker thread, with an allow/deny class filter.
"""

from detection.base import Detector, box_iou, nms
from detection.config import DetectionConfig, SimulatedNoiseConfig
from detection.evaluation import MatchCounts, match_detections
from detection.factory import KNOWN_DETECTORS, create, create_from_config, create_scheduler
from detection.replay import ReplayDetector, write_jsonl, write_yolo_folder
from detection.scheduling import ClassFilter, DetectionBatch, DetectionScheduler
from detection.simulated import SimulatedDetector, read_gt_boxes
from detection.types import Detection

__all__ = [
    "Detection", "Detector", "DetectionConfig", "SimulatedNoiseConfig", "KNOWN_DETECTORS", "create",
    "create_from_config", "create_scheduler", "DetectionScheduler", "DetectionBatch", "ClassFilter",
    "ReplayDetector", "write_jsonl", "write_yolo_folder", "SimulatedDetector", "read_gt_boxes",
    "MatchCounts", "match_detections", "box_iou", "nms",
]
