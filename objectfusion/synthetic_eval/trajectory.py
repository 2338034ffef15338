"""Camera paths of the evaluation-only generator: an orbit arc and a walk-by, both unlike the
project generator's loop / sweep (which circle a fixed point on a figure-eight).

- 'orbit': the camera travels an arc of a circle around the desk (radius, height and arc drawn
  per seed) while its look-at point glides from object to object on the desk (a person looking
  at things), there and back once.
- 'walkby': the camera walks along a straight line past the desk (parallel to its front, at a
  distance drawn per seed), turning to keep the desk in view, with a walking bob in height.

Both are resampled to a constant speed (``EvalTrajectoryConfig.speed``) and slowed until the
angular speed stays under ``max_angular_speed_deg``. Poses are T_wc (OpenCV axes), z-up world.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from objectfusion.synthetic.trajectory import look_at, path_speeds


@dataclass
class EvalTrajectoryConfig:
    # Camera speed along the path, m/s (a slow hand-held pace, as in TUM fr1).
    speed: float = 0.2
    # Upper bound on the camera's angular speed, degrees/s.
    max_angular_speed_deg: float = 25.0


def _path(kind: str, s: np.ndarray, alpha: float, p: dict) -> tuple[np.ndarray, np.ndarray]:
    """Positions and look-at targets (N, 3) at path fractions s in [0, 1]; alpha scales the extent."""
    c = p["center"]
    if kind == "orbit":
        phase = 0.5 - 0.5 * np.cos(2 * np.pi * s)  # 0 -> 1 -> 0: out along the arc and back
        theta = p["azimuth0"] + alpha * p["arc"] * (phase - 0.5)
        pos = np.stack([c[0] + p["radius"] * np.cos(theta), c[1] + p["radius"] * np.sin(theta),
                        np.full_like(s, p["height"]) + alpha * 0.05 * np.sin(4 * np.pi * s)], axis=1)
    elif kind == "walkby":
        u = alpha * p["half_length"] * np.sin(np.pi * (s - 0.5))  # eases to a stop at both ends
        side = np.array([np.cos(p["azimuth0"] + np.pi / 2), np.sin(p["azimuth0"] + np.pi / 2), 0.0])
        back = np.array([np.cos(p["azimuth0"]), np.sin(p["azimuth0"]), 0.0])
        pos = c + p["radius"] * back + u[:, None] * side
        pos[:, 2] = p["height"] + alpha * 0.03 * np.sin(2 * np.pi * 6 * s)  # walking bob
    else:
        raise ValueError(f"eval trajectory kind must be 'orbit' or 'walkby', got {kind!r}")
    # look-at point: a smooth tour through the object anchors (periodic spline-free blend)
    anchors = p["anchors"]
    k = len(anchors)
    t = s * (k - 1)
    i0 = np.clip(np.floor(t).astype(int), 0, k - 1)
    i1 = np.minimum(i0 + 1, k - 1)
    f = t - i0
    f = f * f * (3 - 2 * f)  # smoothstep: the gaze rests on each object a moment
    target = anchors[i0] * (1 - f)[:, None] + anchors[i1] * f[:, None]
    # gaze weight: how far the look-at point strays from the desk's middle towards the objects
    target = p["mid"] + p["gaze"] * (target - p["mid"])
    return pos, target


def eval_camera_path(kind: str, frames: int, fps: float, center: np.ndarray, anchors: np.ndarray, rng: np.random.Generator,
                     cfg: EvalTrajectoryConfig | None = None) -> np.ndarray:
    """(frames, 4, 4) T_wc. ``center``: desk centre on the floor (3,); ``anchors``: (K, 3) world
    points the gaze visits in turn (object centres); the camera starts on the desk's -y side."""
    cfg = cfg or EvalTrajectoryConfig()
    if frames < 1:
        raise ValueError(f"frames must be >= 1, got {frames}")
    p = {
        "center": np.asarray(center, dtype=np.float64),
        "azimuth0": np.radians(-90.0 + rng.uniform(-15.0, 15.0)),
        "radius": float(rng.uniform(1.5, 2.1)),
        "height": float(rng.uniform(1.15, 1.55)),
        "arc": np.radians(float(rng.uniform(50.0, 80.0))),
        "half_length": float(rng.uniform(0.8, 1.3)),
        "anchors": np.asarray(anchors, dtype=np.float64),
    }
    duration = max(frames - 1, 1) / fps
    # the gaze tour: one object every ~2 s in a random order, starting and ending at the desk's middle
    order = rng.permutation(len(p["anchors"]))[: max(1, int(round(duration / 2.0)))]
    mid = p["center"] + np.array([0.0, 0.0, 0.8])
    p["mid"], p["gaze"] = mid, 1.0
    p["anchors"] = np.vstack([mid, p["anchors"][order], mid])
    dense = np.linspace(0.0, 1.0, 4001)

    def poses_for(alpha: float) -> np.ndarray:
        pos, _ = _path(kind, dense, alpha, p)
        length = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pos, axis=0), axis=1))])
        s = np.interp(np.linspace(0.0, length[-1], frames), length, dense)  # constant speed
        pos, target = _path(kind, s, alpha, p)
        return np.stack([look_at(a, b) for a, b in zip(pos, target)]), length[-1]

    poses, length = poses_for(1.0)
    alpha = 1.0
    for _ in range(12):  # extent so the speed is about cfg.speed, then slowed for the turn rate
        lin, ang = path_speeds(poses, fps)
        want = min(1.0, cfg.speed * duration / max(length, 1e-9))
        if ang.max() > np.radians(cfg.max_angular_speed_deg):
            turn = 0.9 * np.radians(cfg.max_angular_speed_deg) / ang.max()
            want = min(want, turn)
            p["gaze"] *= turn  # the gaze tour turns the camera too
        if abs(want - 1.0) < 0.02:
            break
        alpha *= want
        poses, length = poses_for(alpha)
    return poses
