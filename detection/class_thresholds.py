"""Class-specific score thresholds applied after a detector (a test-time option).

Real detectors' scores differ per class: on the TUM desk NanoDet scores keyboards and books at
0.35-0.45 and false persons at the same level. ``parse_class_thresholds`` reads "name=value"
entries (config ``detection.class_score_thresholds``); ``ClassThresholdDetector`` keeps a box when
its score reaches its class's threshold (classes not listed: ``default``). The inner detector must
run at a threshold no higher than the lowest one (``factory.create_from_config`` sets it).
"""

from __future__ import annotations

from typing import Iterable, Optional

import numpy as np

from detection.class_values import parse_class_values
from detection.types import Detection


def parse_class_thresholds(entries: Iterable[str]) -> dict[str, float]:
    """{"keyboard": 0.3, ...} from ["keyboard=0.3", ...]; a bad entry or unknown class is an error
    naming the config field."""
    return parse_class_values(entries, "detection.class_score_thresholds", "score", "score",
                              lambda v: 0.0 <= v <= 1.0, "in [0, 1]")


class ClassThresholdDetector:
    """``inner``'s boxes whose score is >= thresholds.get(class, default)."""

    def __init__(self, inner, thresholds: dict[str, float], default: float) -> None:
        self.inner = inner
        self.thresholds = dict(thresholds)
        self.default = float(default)
        self.name = getattr(inner, "name", "detector")
        self.classes = getattr(inner, "classes", ())

    def detect(self, rgb: np.ndarray, frame_index: Optional[int] = None,
               timestamp: Optional[float] = None) -> list[Detection]:
        return [d for d in self.inner.detect(rgb, frame_index=frame_index, timestamp=timestamp)
                if d.score >= self.thresholds.get(d.class_name, self.default)]
