"""NanoDet-m 416 (COCO-80) on onnxruntime: the project's default real detector.

Pre-processing (exactly as the bundled model expects): the whole frame is resized to 416x416
(no letterbox), converted to BGR, normalised per channel (pixel - mean) / std with
mean = (103.53, 116.28, 123.675), std = (57.375, 57.12, 58.395) (BGR order), NCHW float32.

Outputs: per stride s in (8, 16, 32) with g = 416 / s cells, class scores [1, g*g, 80] (already
sigmoid) and box distances [1, g*g, 44] (left, top, right, bottom) x 11 bins. The six output
names do not follow the stride order, so they are matched by shape. GFL decoding: softmax over
the 11 bins, expectation over bin index 0..10, times s = distance in input pixels from the cell
centre ((i mod g + 0.5) s, (i div g + 0.5) s). Boxes are scaled back by W/416, H/416, then score
threshold and per-class NMS.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import cv2
import numpy as np

from detection.base import check_rgb, clip_boxes, nms, to_detections
from detection.onnx_model import bundled_model_file, open_session, read_labels
from detection.types import Detection
from detection.vocabulary import COCO80

MODEL_FILE = "nanodet_m_416_coco80.onnx"
INPUT_SIZE = 416
STRIDES = (8, 16, 32)
REG_BINS = 11
MEAN_BGR = np.array([103.53, 116.28, 123.675], dtype=np.float32)
STD_BGR = np.array([57.375, 57.12, 58.395], dtype=np.float32)


class NanoDetDetector:
    """NanoDet-m-416 COCO-80 detector (onnxruntime; CUDA provider first when available).

    score_threshold: minimum class score kept (0..1); nms_iou: per-class NMS IoU;
    max_detections: cap on boxes per frame (highest scores); model_path: ONNX file overriding
    the bundled one; device: auto | cpu | cuda; threads / spin: onnxruntime intra-op
    threads and busy-waiting (see detection.onnx_model.open_session).
    """

    name = "nanodet"
    classes: tuple[str, ...] = COCO80

    def __init__(self, score_threshold: float = 0.35, nms_iou: float = 0.5, max_detections: int = 100,
                 model_path: Optional[str] = None, device: str = "auto", threads: Optional[int] = None,
                 spin: bool = False):
        self.score_threshold = float(score_threshold)
        self.nms_iou = float(nms_iou)
        self.max_detections = int(max_detections)
        path = Path(model_path) if model_path else bundled_model_file(MODEL_FILE)
        labels = read_labels(bundled_model_file("coco80.txt"))
        if tuple(labels) != COCO80:
            raise ValueError("coco80.txt does not match detection.vocabulary.COCO80")
        self.session = open_session(path, device, threads, spin)
        self.input_name = self.session.get_inputs()[0].name
        self._output_order = self._match_outputs()
        self._centres = [self._cell_centres(s) for s in STRIDES]

    def _match_outputs(self) -> list[tuple[str, str]]:
        """(scores name, distances name) per stride, matched by output shape."""
        by_shape = {}
        for out in self.session.get_outputs():
            by_shape[(int(out.shape[1]), int(out.shape[2]))] = out.name
        order = []
        for s in STRIDES:
            cells = (INPUT_SIZE // s) ** 2
            try:
                order.append((by_shape[(cells, len(COCO80))], by_shape[(cells, 4 * REG_BINS)]))
            except KeyError:
                raise ValueError(f"NanoDet model outputs {sorted(by_shape)} lack the shapes "
                                 f"[1,{cells},80] and [1,{cells},44] of stride {s}") from None
        return order

    @staticmethod
    def _cell_centres(stride: int) -> np.ndarray:
        g = INPUT_SIZE // stride
        i = np.arange(g * g)
        return np.stack([(i % g + 0.5) * stride, (i // g + 0.5) * stride], axis=1).astype(np.float32)

    def preprocess(self, rgb: np.ndarray) -> np.ndarray:
        """RGB uint8 HxWx3 -> normalised BGR float32 [1, 3, 416, 416]."""
        resized = cv2.resize(rgb, (INPUT_SIZE, INPUT_SIZE), interpolation=cv2.INTER_LINEAR)
        bgr = resized[:, :, ::-1].astype(np.float32)
        return ((bgr - MEAN_BGR) / STD_BGR).transpose(2, 0, 1)[None].copy()

    def decode(self, outputs: dict[str, np.ndarray], width: int, height: int):
        """Raw outputs -> (boxes xyxy in frame pixels, scores, class ids) before NMS."""
        boxes, scores, labels = [], [], []
        bins = np.arange(REG_BINS, dtype=np.float32)
        for (score_name, dist_name), stride, centres in zip(self._output_order, STRIDES, self._centres):
            cls = outputs[score_name][0]
            best = cls.argmax(axis=1)
            best_score = cls[np.arange(len(cls)), best]
            keep = best_score >= self.score_threshold
            if not keep.any():
                continue
            logits = outputs[dist_name][0][keep].reshape(-1, 4, REG_BINS)
            logits = logits - logits.max(axis=2, keepdims=True)
            prob = np.exp(logits)
            prob /= prob.sum(axis=2, keepdims=True)
            dist = (prob * bins).sum(axis=2) * stride  # (n, 4) left, top, right, bottom
            c = centres[keep]
            boxes.append(np.stack([c[:, 0] - dist[:, 0], c[:, 1] - dist[:, 1],
                                   c[:, 0] + dist[:, 2], c[:, 1] + dist[:, 3]], axis=1))
            scores.append(best_score[keep])
            labels.append(best[keep])
        if not boxes:
            return np.zeros((0, 4)), np.zeros(0), np.zeros(0, dtype=np.int64)
        boxes = np.concatenate(boxes).astype(np.float64)
        boxes *= np.array([width / INPUT_SIZE, height / INPUT_SIZE] * 2)
        return clip_boxes(boxes, width, height), np.concatenate(scores), np.concatenate(labels)

    def detect(self, rgb: np.ndarray, frame_index: Optional[int] = None,
               timestamp: Optional[float] = None) -> list[Detection]:
        """Detections in ``rgb`` pixels (frame_index / timestamp are ignored)."""
        check_rgb(rgb)
        h, w = rgb.shape[:2]
        names = [name for name, _ in self._output_order] + [name for _, name in self._output_order]
        raw = self.session.run(names, {self.input_name: self.preprocess(rgb)})
        boxes, scores, labels = self.decode(dict(zip(names, raw)), w, h)
        keep = nms(boxes, scores, self.nms_iou, labels)[: self.max_detections]
        return to_detections(boxes[keep], scores[keep], labels[keep])
