"""EvalSequence: an evaluation-only RGB-D sequence with ground truth from the second generator.

It has the interface of ``objectfusion.synthetic.SyntheticSequence`` (frames with the same
extras, ``write_sequence`` writes it in the same folder layout, ``eval run --gt`` reads it) and
reuses the project's ray-cast renderer and Kinect noise model, but the room, object models,
layout, textures and camera paths are this package's. Seeds must lie in ``EVAL_SEEDS``, a range
no tuning uses: parameters are tuned on the project's generator and only checked here.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from objectfusion.synthetic.config import SyntheticConfig
from objectfusion.synthetic.renderer import SceneRenderer
from objectfusion.synthetic.sequence import DEFAULT_FRAMES, SyntheticSequence, scaled_intrinsics
from objectfusion.synthetic_eval.layout import build_eval_layout
from objectfusion.synthetic_eval.texture import CellTexture
from objectfusion.synthetic_eval.trajectory import EvalTrajectoryConfig, eval_camera_path

# seeds of evaluation scenes; disjoint from every seed the project's tuning uses (0..999)
EVAL_SEEDS = range(9000, 10000)

# scene kinds: the camera path over a random office layout
EVAL_SCENES = {"orbit": "an arc around the desk, the gaze touring the desk objects",
               "walkby": "a straight walk past the desk, turning to keep it in view"}

# random streams per purpose (distinct from the project generator's 1..5)
_STREAM_LAYOUT, _STREAM_TEXTURE, _STREAM_CAMERA, _STREAM_NOISE = 11, 12, 13, 15


@dataclass(frozen=True)
class EvalPreset:
    """What ``write_sequence`` and ``scene.json`` call the scene."""

    name: str
    description: str


class EvalSequence(SyntheticSequence):
    """``EvalSequence("orbit", frames=300, seed=9000)``: see the module docstring.

    The sensor (intrinsics, 30 Hz, depth and colour noise) is the project's (``config``), so
    that differences in the semantic figures come from the scenes, not from the sensor.
    """

    def __init__(self, scene: str = "orbit", frames: int | None = DEFAULT_FRAMES, seed: int = 9000, noise: bool = True,
                 width: int = 640, height: int = 480, config: SyntheticConfig | None = None,
                 trajectory: EvalTrajectoryConfig | None = None):
        if scene not in EVAL_SCENES:
            raise ValueError(f"unknown evaluation scene {scene!r}: expected one of {sorted(EVAL_SCENES)}")
        if int(seed) not in EVAL_SEEDS:
            raise ValueError(f"evaluation seeds are {EVAL_SEEDS.start}..{EVAL_SEEDS.stop - 1} (kept apart from tuning), got {seed}")
        frames = DEFAULT_FRAMES if frames is None else int(frames)
        if frames < 1:
            raise ValueError(f"frames must be >= 1, got {frames}")
        self.preset = EvalPreset(f"eval-{scene}", EVAL_SCENES[scene])
        self.frames = frames
        self.seed = int(seed)
        self.noise = bool(noise)
        self.config = copy.deepcopy(config) if config is not None else SyntheticConfig()
        self.intrinsics = scaled_intrinsics(self.config, int(width), int(height))
        self.fps = float(self.config.camera.fps)
        self.layout, anchors = build_eval_layout(self._rng(_STREAM_LAYOUT))
        texture = CellTexture(self.layout.materials, self._rng(_STREAM_TEXTURE), self.config.texture_size)
        self.poses = eval_camera_path(scene, frames, self.fps, self.layout.cluster_center, anchors,
                                      self._rng(_STREAM_CAMERA), trajectory)
        self.obstacle_poses = None
        self.mover_poses = {}
        self._mover_centers = {}
        self.walk_events = {}
        self._obstacle_center = None
        self._make_noise_pools(_STREAM_NOISE)
        self.renderer = SceneRenderer(self.layout, self.intrinsics, texture, self.config.threads)
        self.objects = self.objects_at(0)

    def scene_dict(self) -> dict:
        d = super().scene_dict()
        d["generator"] = "synthetic_eval"
        return d
