"""detection: 2D object detectors behind one interface (independent of surfels and objectfusion)."""

from detection.types import Detection

__all__ = ["Detection"]
