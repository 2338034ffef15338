"""Per-frame 2D segmentation baselines (no map): GrabCut inside detection boxes."""

from objectfusion.baselines.config import GrabCutConfig
from objectfusion.baselines.grabcut import grabcut_segment

__all__ = ["GrabCutConfig", "grabcut_segment"]
