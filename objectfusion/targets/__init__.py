"""Target maps of the paper's §3.3-3.4: boxes, MIX (Algorithm 2), SLAM prediction and the global
target map update (Algorithm 1)."""

from objectfusion.targets.boxes import Box, box_iou, iou_matrix
from objectfusion.targets.config import TargetMapConfig
from objectfusion.targets.mix import mix, punish, reward
from objectfusion.targets.prediction import predict_boxes
from objectfusion.targets.target_map import GlobalTargetMap, Target

__all__ = ["Box", "box_iou", "iou_matrix", "TargetMapConfig", "mix", "punish", "reward", "predict_boxes",
           "GlobalTargetMap", "Target"]
