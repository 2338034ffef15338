"""Scene presets mirroring the paper's four datasets (§4.1): single, multi, occlusion, moving,
and a harder dynamic scene, walking (issue 12).

Placements are given in the *cluster frame*: origin at the cluster centre on the floor, +x to the
right as seen from the camera's mean position, +y away from the camera, z up; metres and degrees.
A yaw of 0 turns the model's front (-y) towards the camera.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Optional


@dataclass(frozen=True)
class Placement:
    """Where one model stands.

    name: COCO class (labelled object) or a furniture name from shapes.FURNITURE_BUILDERS.
    x, y: position in the cluster frame, metres (or in the supporting model's frame when ``on``
    is set). yaw_deg: rotation about z, degrees. on: index of an earlier placement whose top this
    one stands on (a table top, a cabinet), or None for the floor.
    """

    name: str
    x: float
    y: float
    yaw_deg: float = 0.0
    on: Optional[int] = None


@dataclass(frozen=True)
class Preset:
    """A scene recipe: what stands where, how the camera moves, what walks through.

    trajectory: 'loop' (closed path, the last frame returns to the first pose) or 'sweep' (an open
    sideways pass, which makes near objects slide in front of far ones).
    obstacle: COCO class of a model that walks through the room (None = static scene).
    walk: how the obstacle moves: 'patrol' (back and forth behind the table, the 'moving' preset)
        or 'through' (it walks across close in front of the camera, then pulls a chair away from
        the table and leaves: see trajectory.walk_through_path).
    pushed: index of a labelled placement that the obstacle moves during a 'through' walk (None:
        nothing is moved but the obstacle itself).
    """

    name: str
    description: str
    placements: tuple[Placement, ...]
    trajectory: Literal["loop", "sweep"] = "loop"
    obstacle: Optional[str] = None
    walk: Literal["patrol", "through"] = "patrol"
    pushed: Optional[int] = None


_WALL_FURNITURE = (
    Placement("shelf", -1.7, 1.9, 0.0),
    Placement("shelf", 1.9, 2.0, 10.0),
)

_MULTI = (
    Placement("dining table", 0.0, 0.0, 0.0),  # 0
    Placement("chair", -0.95, 0.0, -90.0),  # seat faces the table (+x)
    Placement("chair", 0.95, 0.05, 90.0),
    Placement("laptop", -0.3, 0.08, 0.0, on=0),
    Placement("cup", 0.05, -0.2, 0.0, on=0),
    Placement("bottle", 0.42, 0.15, 0.0, on=0),
    Placement("book", 0.15, 0.22, 10.0, on=0),
    Placement("potted plant", 0.9, 1.1, 0.0),
    Placement("cabinet", -0.55, 1.25, 0.0),  # 8
    Placement("tv", 0.0, 0.0, 0.0, on=8),
) + _WALL_FURNITURE

PRESETS: dict[str, Preset] = {
    "single": Preset(
        "single",
        "Dataset I: one object (a chair) in an otherwise unlabelled room, closed loop path.",
        (Placement("chair", 0.0, 0.0, 0.0),) + _WALL_FURNITURE,
        trajectory="loop",
    ),
    "multi": Preset(
        "multi",
        "Dataset II: a dining table with laptop, cup, bottle and book, two chairs, a plant and a tv; closed loop path.",
        _MULTI,
        trajectory="loop",
    ),
    "occlusion": Preset(
        "occlusion",
        "Dataset III: objects in depth rows so that near ones hide far ones as the camera sweeps sideways.",
        (
            Placement("chair", -0.3, -0.45, 15.0),
            Placement("potted plant", 0.35, -0.5, 0.0),
            Placement("couch", 0.0, 0.5, 0.0),
            Placement("cabinet", 0.2, 1.45, 0.0),  # 3
            Placement("tv", 0.0, 0.08, 0.0, on=3),
            Placement("keyboard", 0.3, -0.14, 0.0, on=3),
        ) + _WALL_FURNITURE,
        trajectory="sweep",
    ),
    "moving": Preset(
        "moving",
        "Dataset IV: the multi scene with a person walking back and forth through it.",
        _MULTI,
        trajectory="loop",
        obstacle="person",
    ),
    # Same layout, camera path and seed streams as 'multi', so 'multi' with the same seed is the
    # person-free run of the same trajectory (the chair then stays where it was).
    "walking": Preset(
        "walking",
        "Dynamic scene: the multi scene while a person walks across close in front of the camera (covering up to "
        "half the view), then pulls the right chair 40 cm away from the table and leaves.",
        _MULTI,
        trajectory="loop",
        obstacle="person",
        walk="through",
        pushed=2,
    ),
}

DEFAULT_PRESET = "multi"
