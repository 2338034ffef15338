"""Dynamic objects from class priors (issue 12): the pixels of detected people, pets, ... .

The geometric motion evidence lives in the engine (:mod:`surfels.motion_mask`); this package adds
what only the application knows, the detector's boxes, and hands the engine a per-pixel mask
through ``SurfelSLAM.step(frame, dynamic_mask=...)``.
"""

from objectfusion.dynamic.class_prior import ClassPriorConfig, ClassPriorMasker, class_prior_mask
from objectfusion.dynamic.paths import DynamicTracks, box_position

__all__ = ["ClassPriorConfig", "ClassPriorMasker", "DynamicTracks", "box_position", "class_prior_mask"]
