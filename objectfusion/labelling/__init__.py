"""Semantic labelling of the surfel map (paper §3.5, Algorithms 3-4, eq. 16-18) and segmentation
by reprojection."""

from objectfusion.labelling.config import ClusterConfig, LabellingConfig, RansacConfig, SegmentationConfig
from objectfusion.labelling.label_fusion import BACKGROUND, NUM_LABELS, LabelState, bytes_per_surfel, fuse_observations
from objectfusion.labelling.labeller import (
    LabelBox, SemanticLabeller, TargetGeometry, map_target_geometries, segment_box_points, select_box_surfels,
)
from objectfusion.labelling.map_channels import ensure_label_channels, label_state, surfel_positions
from objectfusion.labelling.segmentation import colorize, segment_render

__all__ = [
    "BACKGROUND", "NUM_LABELS", "ClusterConfig", "LabelBox", "LabelState", "LabellingConfig", "RansacConfig",
    "SegmentationConfig", "SemanticLabeller", "TargetGeometry", "bytes_per_surfel", "colorize", "fuse_observations",
    "map_target_geometries", "segment_box_points", "segment_render", "select_box_surfels",
    "ensure_label_channels", "label_state", "surfel_positions",
]
