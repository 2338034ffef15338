"""Writes the labeller's per-surfel decision into the map as the run folder's semantic channels."""

from __future__ import annotations

import torch

from objectfusion.labelling.map_channels import label_state
from objectfusion.labelling.segmentation import surfel_classes
from objectfusion.pipeline import ObjectFusionPipeline
from objectfusion.run_folder.layout import SEMANTIC_CLASS_CHANNEL, SEMANTIC_INSTANCE_CHANNEL


def store_semantic_channels(pipe: ObjectFusionPipeline) -> None:
    """Write the per-surfel decision (class id or -1, target id or 0) as the map's
    ``semantic_class`` / ``semantic_instance`` channels, so a saved map carries its labels in the
    form the viewer and the exporter read, independent of the labeller's working channels."""
    surfel_map = pipe.slam.map
    state = label_state(surfel_map)
    rows = torch.arange(len(surfel_map))
    cls, inst = surfel_classes(state, rows, pipe.config.segmentation)
    for name, values in ((SEMANTIC_CLASS_CHANNEL, cls.to(torch.int32) - 1), (SEMANTIC_INSTANCE_CHANNEL, inst.to(torch.int32))):
        if not surfel_map.has_channel(name):
            surfel_map.add_channel(name, None, torch.int32, 0)
        surfel_map.channel(name)[:] = values.reshape(surfel_map.channel(name).shape)
