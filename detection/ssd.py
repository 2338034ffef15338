"""SSD-MobileNetV2 OpenImages-V4 (MediaPipe Objectron's 2D detector) on onnxruntime.

Faster than NanoDet, 23 indoor-heavy OpenImages-V4 classes mapped onto the COCO-80 vocabulary.

Pre-processing: resize the frame to 300x300, RGB, pixel / 127.5 - 1, NHWC float32.
Outputs: ``raw_outputs/box_encodings`` [1, 1917, 4] (ty, tx, th, tw) and
``raw_outputs/class_predictions`` [1, 1917, 24] logits (sigmoid; column 0 = background, ignored).
Anchors: MediaPipe SsdAnchors, 6 layers, strides 16..512, feature map ceil(300 / stride),
scale_i = 0.2 + 0.75 i / 5; layer 0: ratios (1, 2, 0.5) at scales (0.1, scale_0, scale_0);
other layers: ratios (1, 2, 0.5, 3, 1/3) at scale_i plus one ratio-1 anchor at
sqrt(scale_i scale_{i+1}) (scale_6 = 1); w = scale sqrt(ratio), h = scale / sqrt(ratio),
centres ((x + 0.5)/fm, (y + 0.5)/fm), ordered by y, then x, then anchor.
Decoding (scales 10, 10, 5, 5): cy = ty/10 ha + ya, cx = tx/10 wa + xa, h = exp(th/5) ha,
w = exp(tw/5) wa (normalised to the image), then score threshold 0.5 and per-class NMS 0.5.

OpenImages-V4 -> COCO-80 mapping (``OIDV4_TO_COCO``):

=====================  ==============  =========================================
OIDv4 label            COCO-80 class   note
=====================  ==============  =========================================
Bicycle                bicycle
Stationary bicycle     bicycle         exercise bike: nearest COCO class
Laptop                 laptop
Person                 person
Chair                  chair
Desk                   dining table    COCO's only table class
Table                  dining table    COCO's only table class
Cat                    cat
Dog                    dog
Computer mouse         mouse
Computer monitor       tv              COCO "tv" covers monitors
Mug                    cup
Coffee cup             cup
Bottle                 bottle
Book                   book
Cattle                 cow
Vehicle                car             the generic vehicle is mostly a car
Car                    car
Boot                   (dropped)       no COCO footwear class
Footwear               (dropped)       no COCO footwear class
High heels             (dropped)       no COCO footwear class
Box                    (dropped)       no COCO box class (not "suitcase")
Camera                 (dropped)       no COCO camera class
=====================  ==============  =========================================
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Optional

import cv2
import numpy as np

from detection.base import check_rgb, clip_boxes, nms, to_detections
from detection.onnx_model import bundled_model_file, open_session, read_labels
from detection.types import Detection
from detection.vocabulary import class_id

MODEL_FILE = "ssd_mobilenetv2_oidv4.onnx"
LABELS_FILE = "oidv4_labels.txt"
INPUT_SIZE = 300
ANCHOR_STRIDES = (16, 32, 64, 128, 256, 512)
MIN_SCALE, MAX_SCALE = 0.2, 0.95
BOX_SCALES = (10.0, 10.0, 5.0, 5.0)

#: OpenImages-V4 label -> COCO-80 name; labels absent here have no COCO equivalent and are dropped.
OIDV4_TO_COCO: dict[str, str] = {
    "Bicycle": "bicycle", "Stationary bicycle": "bicycle", "Laptop": "laptop", "Person": "person",
    "Chair": "chair", "Desk": "dining table", "Table": "dining table", "Cat": "cat", "Dog": "dog",
    "Computer mouse": "mouse", "Computer monitor": "tv", "Mug": "cup", "Coffee cup": "cup",
    "Bottle": "bottle", "Book": "book", "Cattle": "cow", "Vehicle": "car", "Car": "car",
}
#: OpenImages-V4 labels with no COCO-80 class: never output.
OIDV4_DROPPED: tuple[str, ...] = ("Boot", "Footwear", "High heels", "Box", "Camera")


def ssd_anchors() -> np.ndarray:
    """The 1917 MediaPipe SSD anchors as (N, 4) (ya, xa, ha, wa), normalised to the image."""
    n = len(ANCHOR_STRIDES)
    scales = [MIN_SCALE + (MAX_SCALE - MIN_SCALE) * i / (n - 1) for i in range(n)] + [1.0]
    layers = []
    for layer, stride in enumerate(ANCHOR_STRIDES):
        if layer == 0:
            shapes = [(0.1, 1.0), (scales[0], 2.0), (scales[0], 0.5)]
        else:
            shapes = [(scales[layer], r) for r in (1.0, 2.0, 0.5, 3.0, 1.0 / 3.0)]
            shapes.append((math.sqrt(scales[layer] * scales[layer + 1]), 1.0))
        wh = np.array([(s * math.sqrt(r), s / math.sqrt(r)) for s, r in shapes])  # (A, 2) w, h
        fm = math.ceil(INPUT_SIZE / stride)
        yy, xx = np.meshgrid((np.arange(fm) + 0.5) / fm, (np.arange(fm) + 0.5) / fm, indexing="ij")
        a = len(shapes)
        # Order: y, then x, then anchor (y-major grid repeated per anchor).
        centres = np.stack([yy.ravel(), xx.ravel()], axis=1).repeat(a, axis=0)
        sizes = np.tile(wh[:, ::-1], (fm * fm, 1))  # (h, w)
        layers.append(np.concatenate([centres, sizes], axis=1))
    return np.concatenate(layers)


class SSDMobileNetV2Detector:
    """SSD-MobileNetV2 OIDv4 detector, outputs in the COCO-80 vocabulary (see module table).

    score_threshold: minimum sigmoid score kept (0..1); nms_iou: per-class NMS IoU;
    max_detections: cap on boxes per frame; model_path: ONNX file overriding the bundled one;
    device: auto | cpu | cuda; threads / spin: onnxruntime intra-op threads and busy-waiting.
    """

    name = "ssd"
    classes: tuple[str, ...] = tuple(sorted(set(OIDV4_TO_COCO.values()), key=class_id))

    def __init__(self, score_threshold: float = 0.5, nms_iou: float = 0.5, max_detections: int = 100,
                 model_path: Optional[str] = None, device: str = "auto", threads: Optional[int] = None,
                 spin: bool = False):
        self.score_threshold = float(score_threshold)
        self.nms_iou = float(nms_iou)
        self.max_detections = int(max_detections)
        path = Path(model_path) if model_path else bundled_model_file(MODEL_FILE)
        labels = read_labels(bundled_model_file(LABELS_FILE))
        unknown = [l for l in labels[1:] if l not in OIDV4_TO_COCO and l not in OIDV4_DROPPED]
        if unknown:
            raise ValueError(f"{LABELS_FILE}: labels {unknown} have no entry in OIDV4_TO_COCO/OIDV4_DROPPED")
        # Column j of the class predictions -> COCO-80 id, -1 for background / dropped labels.
        self._coco_of_column = np.array(
            [-1] + [class_id(OIDV4_TO_COCO[l]) if l in OIDV4_TO_COCO else -1 for l in labels[1:]])
        self.session = open_session(path, device, threads, spin)
        self.input_name = self.session.get_inputs()[0].name
        outs = {o.name: o for o in self.session.get_outputs()}
        self._box_name = next(n for n, o in outs.items() if o.shape[-1] == 4)
        self._cls_name = next(n for n, o in outs.items() if o.shape[-1] == len(labels))
        self.anchors = ssd_anchors()
        n_model = int(outs[self._box_name].shape[1])
        if n_model != len(self.anchors):
            raise ValueError(f"SSD model has {n_model} boxes but the anchor layout gives {len(self.anchors)}")

    @staticmethod
    def preprocess(rgb: np.ndarray) -> np.ndarray:
        """RGB uint8 HxWx3 -> float32 [1, 300, 300, 3] in [-1, 1]."""
        resized = cv2.resize(rgb, (INPUT_SIZE, INPUT_SIZE), interpolation=cv2.INTER_LINEAR)
        return (resized.astype(np.float32) / 127.5 - 1.0)[None]

    def decode(self, box_enc: np.ndarray, logits: np.ndarray, width: int, height: int):
        """Raw outputs (1917, 4) and (1917, 24) -> (boxes xyxy frame pixels, scores, COCO ids)."""
        # Best mapped (non-background, non-dropped) column per anchor.
        valid = self._coco_of_column >= 0
        masked = np.where(valid[None, :], logits, -np.inf)
        best = masked.argmax(axis=1)
        best_logit = masked[np.arange(len(masked)), best]
        scores = 1.0 / (1.0 + np.exp(-best_logit.astype(np.float64)))
        keep = scores >= self.score_threshold
        ya, xa, ha, wa = self.anchors[keep].T
        ty, tx, th, tw = (box_enc[keep].astype(np.float64) / np.array(BOX_SCALES)).T
        cy, cx = ty * ha + ya, tx * wa + xa
        h, w = np.exp(th) * ha, np.exp(tw) * wa
        boxes = np.stack([(cx - w / 2) * width, (cy - h / 2) * height,
                          (cx + w / 2) * width, (cy + h / 2) * height], axis=1)
        return clip_boxes(boxes, width, height), scores[keep], self._coco_of_column[best[keep]]

    def detect(self, rgb: np.ndarray, frame_index: Optional[int] = None,
               timestamp: Optional[float] = None) -> list[Detection]:
        """Detections in ``rgb`` pixels, COCO-80 names (frame_index / timestamp are ignored)."""
        check_rgb(rgb)
        h, w = rgb.shape[:2]
        box_enc, logits = self.session.run([self._box_name, self._cls_name],
                                           {self.input_name: self.preprocess(rgb)})
        boxes, scores, labels = self.decode(box_enc[0], logits[0], w, h)
        keep = nms(boxes, scores, self.nms_iou, labels)[: self.max_detections]
        return to_detections(boxes[keep], scores[keep], labels[keep])
