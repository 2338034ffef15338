"""torchvision Faster R-CNN (the paper's detector family): optional, needs ``pip install torchvision``.

Constructed offline from a local state-dict file (``weights_path=``), or with torchvision's own
pretrained weights (``weights="DEFAULT"``, downloaded by torchvision: needs internet once).
torchvision's COCO models output the 91 original COCO category ids (1..90 with gaps);
``COCO91_IDS`` lists the ids of the 80 used classes in COCO-80 order, so id ``COCO91_IDS[k]``
is ``COCO80[k]``.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from detection.base import check_rgb, clip_boxes, to_detections
from detection.types import Detection
from detection.vocabulary import COCO80

#: Original COCO category id (torchvision's label) of each COCO-80 class, in COCO-80 order.
COCO91_IDS: tuple[int, ...] = (
    tuple(range(1, 12)) + tuple(range(13, 26)) + (27, 28) + tuple(range(31, 45)) + tuple(range(46, 66))
    + (67, 70) + tuple(range(72, 83)) + tuple(range(84, 91))
)
assert len(COCO91_IDS) == len(COCO80)

#: Lookup table COCO-91 id -> COCO-80 id (-1 for background and unused ids).
COCO91_TO_COCO80 = np.full(92, -1, dtype=np.int64)
COCO91_TO_COCO80[list(COCO91_IDS)] = np.arange(len(COCO80))


def _import_torchvision():
    try:
        import torch
        import torchvision
    except ImportError as err:
        raise ImportError("the 'torchvision' detector needs torchvision: pip install 'objectfusion[torchvision]' "
                          f"({err})") from None
    return torch, torchvision


class TorchvisionFasterRCNNDetector:
    """torchvision Faster R-CNN on COCO (91 ids mapped to COCO-80).

    weights_path: state-dict file (``torch.save(model.state_dict())``) loaded offline;
    weights / weights_backbone: passed to the torchvision builder (``"DEFAULT"`` downloads the
    pretrained weights; ``None`` = random, for tests); architecture: a builder name in
    ``torchvision.models.detection`` (e.g. fasterrcnn_resnet50_fpn, fasterrcnn_mobilenet_v3_large_fpn);
    score_threshold, nms_iou: the model's box_score_thresh / box_nms_thresh; device: auto | cpu | cuda.
    """

    name = "torchvision"
    classes: tuple[str, ...] = COCO80

    def __init__(self, weights_path: Optional[str] = None, weights: Optional[str] = None,
                 weights_backbone: Optional[str] = None, architecture: str = "fasterrcnn_resnet50_fpn",
                 score_threshold: float = 0.5, nms_iou: float = 0.5, max_detections: int = 100,
                 device: str = "auto", model_path: Optional[str] = None, **builder_options):
        torch, torchvision = _import_torchvision()
        weights_path = weights_path or model_path
        if weights_path and weights:
            raise ValueError("pass either weights_path= (a local file) or weights= (torchvision's), not both")
        builder = getattr(torchvision.models.detection, architecture, None)
        if builder is None:
            raise ValueError(f"unknown torchvision detection architecture {architecture!r}")
        self.device = torch.device("cuda" if device == "auto" and torch.cuda.is_available() else
                                   ("cpu" if device == "auto" else device))
        model = builder(weights=weights, weights_backbone=None if weights_path else weights_backbone,
                        box_score_thresh=float(score_threshold), box_nms_thresh=float(nms_iou),
                        box_detections_per_img=int(max_detections), **builder_options)
        if weights_path:
            state = torch.load(weights_path, map_location="cpu", weights_only=True)
            model.load_state_dict(state)
        self.model = model.eval().to(self.device)
        self._torch = torch

    def detect(self, rgb: np.ndarray, frame_index: Optional[int] = None,
               timestamp: Optional[float] = None) -> list[Detection]:
        """Detections in ``rgb`` pixels, COCO-80 names (frame_index / timestamp are ignored)."""
        check_rgb(rgb)
        torch = self._torch
        h, w = rgb.shape[:2]
        image = torch.from_numpy(np.ascontiguousarray(rgb)).to(self.device).permute(2, 0, 1).float() / 255.0
        with torch.inference_mode():
            out = self.model([image])[0]
        boxes = out["boxes"].cpu().numpy().astype(np.float64).reshape(-1, 4)
        scores = out["scores"].cpu().numpy().astype(np.float64)
        labels = out["labels"].cpu().numpy().astype(np.int64)
        coco80 = np.where((labels >= 0) & (labels < len(COCO91_TO_COCO80)),
                          COCO91_TO_COCO80[np.clip(labels, 0, len(COCO91_TO_COCO80) - 1)], -1)
        keep = coco80 >= 0
        return to_detections(clip_boxes(boxes[keep], w, h), scores[keep], coco80[keep])
