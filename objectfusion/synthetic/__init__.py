"""Synthetic RGB-D scenes with ground truth (issue 2 §5).

Procedural rooms with COCO-labelled objects built from open3d primitives, textured procedurally,
ray-cast with open3d along smooth look-at camera paths; Kinect-like depth noise; per-frame class
and instance masks and 2D boxes with visibility; presets mirroring the paper's four datasets.

    seq = SyntheticSequence(preset="multi", frames=300, seed=0, noise=True)
    for frame in seq: ...                 # lazy surfels.camera.RGBDFrame with gt_pose and label extras
    write_sequence(seq, "out/")           # TUM layout + labels/ + gt/boxes.jsonl + scene.json
    gt = GroundTruthLabels("out/")        # reads the labels back

Modules: config (parameters), presets (the four scenes), shapes (object models), scene (layout),
trajectory (camera and obstacle paths), texture, renderer, noise (sensor model), sequence, io.
"""

from objectfusion.synthetic.config import SyntheticConfig
from objectfusion.synthetic.io import GroundTruthLabels, write_sequence
from objectfusion.synthetic.presets import DEFAULT_PRESET, PRESETS, Placement, Preset
from objectfusion.synthetic.scene import SceneObject
from objectfusion.synthetic.sequence import DEFAULT_FRAMES, SyntheticSequence

__all__ = [
    "SyntheticSequence",
    "write_sequence",
    "GroundTruthLabels",
    "SyntheticConfig",
    "SceneObject",
    "PRESETS",
    "DEFAULT_PRESET",
    "DEFAULT_FRAMES",
    "Preset",
    "Placement",
]
