"""``objectfusion eval run``: a run folder against a dataset's ground truth.

- ``ate_rmse_m`` (and RPE): the run's trajectory.txt against the dataset's ground-truth poses,
  SE(3)-aligned (Umeyama), TUM benchmark definitions (surfels.evaluation).
- ``detection.raw`` / ``detection.fused``: micro precision, recall, F-measure at IoU >= 0.7
  (paper eq. 19-21) over the processed frames, the first ``skip_first`` (10, as in the paper)
  excluded.
- ``segmentation.global`` / ``.active``: eq. 22-27 from the confusion matrix of the run's
  reprojected class masks against the ground-truth class masks of the same frames (same frames
  excluded); ``segmentation.baseline_grabcut``: the same metrics for OpenCV GrabCut run inside
  each raw detector box of those frames, without the map.
  Means are over the object classes present in the ground truth, as the paper's Table 6 reports
  them (its single-object mean IoU equals the chair IoU); ``pixel_accuracy`` counts every pixel,
  background included. The ``*_with_background`` keys include background as a class.

Ground truth needs a folder written by ``objectfusion synth`` (labels/, gt/boxes.jsonl) or a
``synthetic:NAME`` spec (regenerated with the run's seed); other datasets give ATE only.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

import cv2
import numpy as np

from surfels.evaluation import evaluate_poses

from objectfusion.baselines.grabcut import grabcut_segment
from objectfusion.datasets import DatasetConfig, DatasetError, open_dataset
from objectfusion.metrics.detection import detection_scores
from objectfusion.metrics.segmentation import ConfusionMatrix, segmentation_metrics
from objectfusion.run_folder.read import RunFolderError, read_jsonl
from detection.types import Detection
from detection.vocabulary import COCO80

SEGMENTATION_STRATEGIES = ("global", "active")
CLASS_NAMES = ["background", *COCO80]


@dataclass
class _Labels:
    """Ground-truth boxes and class masks by source frame index."""

    boxes: Callable[[int], list[dict]]
    class_mask: Callable[[int], np.ndarray]


def _labels_for(dataset) -> Optional[_Labels]:
    if dataset.layout == "synthetic":
        seq = dataset.sequence
        return _Labels(lambda i: seq[i].extras["boxes"], lambda i: seq[i].extras["class_mask"])
    root = Path(dataset.path)
    if (root / "gt" / "boxes.jsonl").is_file() and (root / "labels").is_dir():
        from objectfusion.synthetic import GroundTruthLabels

        gt = GroundTruthLabels(root)
        return _Labels(gt.boxes, gt.class_mask)
    return None


def _segmentation_from_cm(cm: ConfusionMatrix) -> dict:
    m = segmentation_metrics(cm.matrix, CLASS_NAMES)
    out = {
        "pixel_accuracy": m["pixel_accuracy"],
        "mean_accuracy": m["mean_accuracy_no_background"],
        "iou": {k: v for k, v in m["iou"].items() if k != "background"},
        "mean_iou": m["mean_iou_no_background"],
        "precision": {k: v for k, v in m["precision"].items() if k != "background"},
        "mean_precision": m["mean_precision_no_background"],
        "mean_accuracy_with_background": m["mean_accuracy"],
        "mean_iou_with_background": m["mean_iou"],
        "mean_precision_with_background": m["mean_precision"],
    }
    return out


def _detection(d: dict) -> Detection:
    return Detection(d["x_left"], d["y_top"], d["width"], d["height"], d["class_name"], int(d["class_id"]), d["score"])


def evaluate_run(run_dir: str | Path, gt_spec: str, dataset_config: DatasetConfig | None = None,
                 skip_first: int = 10, grabcut: bool = True) -> dict:
    """Metrics of a run folder against the ground truth of ``gt_spec`` (see the module doc)."""
    from objectfusion.run_folder.read import RunFolder

    folder = RunFolder(run_dir)  # says so when the folder is not a run folder
    run = folder.path
    traj = run / "trajectory.txt"
    if not traj.is_file():
        raise DatasetError(f"{traj}: missing; not a run folder written by `objectfusion run`")
    if dataset_config is None:
        cfg_path = run / "config.yaml"
        dataset_config = DatasetConfig()
        if cfg_path.is_file():
            from objectfusion.config import load_run_config

            dataset_config = load_run_config([cfg_path]).dataset
    dataset = open_dataset(gt_spec, dataset_config)
    result: dict = {"run": str(run), "ground_truth": str(gt_spec)}
    if dataset.has_ground_truth:
        ts, poses = folder.trajectory()  # a damaged file is a RunFolderError naming it
        gt_t, gt_T = dataset.ground_truth()
        result.update(evaluate_poses(ts, poses, gt_t, gt_T))
    det_path = run / "detections.jsonl"
    labels = _labels_for(dataset)
    if not det_path.is_file() or labels is None:
        return result
    folder.detections()  # validates every line (a damaged one is a RunFolderError naming file and line)
    records = sorted(read_jsonl(det_path), key=lambda r: r["frame"])
    if any(not isinstance(r.get("source_index"), int) for r in records):
        raise RunFolderError(f"{det_path}: every line needs an integer 'source_index' (the dataset frame)")
    evaluated = records[skip_first:]
    raw = {r["frame"]: [_detection(d) for d in r["raw"]] for r in records}
    fused = {r["frame"]: [_detection(d) for d in r["fused"]] for r in records}
    gt_boxes = {r["frame"]: [_detection({**b, "score": 1.0}) for b in labels.boxes(r["source_index"])] for r in records}
    result["detection"] = {
        "iou_threshold": 0.7,
        "skip_first": skip_first,
        "raw": detection_scores(raw, gt_boxes, iou=0.7, skip_first=skip_first),
        "fused": detection_scores(fused, gt_boxes, iou=0.7, skip_first=skip_first),
    }
    seg: dict = {}
    matrices = {s: ConfusionMatrix(len(CLASS_NAMES)) for s in SEGMENTATION_STRATEGIES}
    baseline = ConfusionMatrix(len(CLASS_NAMES))
    for r in evaluated:
        gt_mask = labels.class_mask(r["source_index"])
        for s in SEGMENTATION_STRATEGIES:
            p = run / "segmentation" / s / f"{r['frame']:06d}.png"
            if p.is_file():
                mask = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
                if mask is None or mask.shape != gt_mask.shape:
                    raise RunFolderError(f"{p}: damaged, expected a {gt_mask.shape[1]}x{gt_mask.shape[0]} class-mask PNG")
                matrices[s].add(gt_mask, mask)
        if grabcut:
            rgb = dataset[r["frame"]].color
            cls, _ = grabcut_segment(rgb, raw[r["frame"]])
            baseline.add(gt_mask, cls)
    for s, cm in matrices.items():
        if cm.matrix.sum():
            seg[s] = _segmentation_from_cm(cm)
    if grabcut and baseline.matrix.sum():
        seg["baseline_grabcut"] = _segmentation_from_cm(baseline)
    seg["frames"] = len(evaluated)
    result["segmentation"] = seg
    return result


def format_report(metrics: dict) -> str:
    """A short human-readable table of ``evaluate_run``'s result."""
    lines = []
    if "ate_rmse_m" in metrics:
        lines.append(f"tracking      ATE RMSE {metrics['ate_rmse_m'] * 1000:.1f} mm  "
                     f"RPE {metrics['rpe_trans_rmse_m'] * 1000:.1f} mm / {metrics['rpe_rot_rmse_deg']:.2f} deg "
                     f"({metrics['pairs']} poses)")
    det = metrics.get("detection")
    if det:
        for k in ("raw", "fused"):
            d = det[k]
            lines.append(f"detection {k:<5} precision {d['precision']:.3f}  recall {d['recall']:.3f}  F {d['f']:.3f}")
    seg = metrics.get("segmentation", {})
    for k in ("global", "active", "baseline_grabcut"):
        if k in seg:
            s = seg[k]
            lines.append(f"segmentation {k:<16} mean IoU {s['mean_iou']:.3f}  pixel acc {s['pixel_accuracy']:.3f}  "
                         f"mean acc {s['mean_accuracy']:.3f}  mean precision {s['mean_precision']:.3f}")
    return "\n".join(lines)


def dumps(metrics: dict) -> str:
    return json.dumps(metrics, indent=2)
