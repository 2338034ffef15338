"""Smooth camera paths that look at the object cluster, and the obstacle's walking path.

Camera poses are 4x4 ``T_wc`` (camera-to-world, OpenCV axes) in the z-up world of scene.py.
The camera stays on the -y side of the cluster and always looks at (a wobbling point near) the
cluster centre, so the objects are in view most of the time.

- 'loop': a closed path, an ellipse in (azimuth, radius) around the mean viewpoint with a
  vertical figure-eight, traversed one or more times. Every wobble term is periodic over the
  whole sequence, so the last frame's pose equals the first one's exactly (a loop closure).
- 'sweep': an open sideways pass (or back-and-forth passes for long sequences).

Loop samples are spaced evenly in arc length (constant speed); sweep samples evenly in phase, so
the camera eases to a stop at each end. The path is shrunk (or the number of laps chosen) to hold
the configured speed and the speed and angular-speed limits.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from objectfusion.synthetic.config import ObstacleConfig, TrajectoryConfig, WalkThroughConfig
from objectfusion.synthetic.scene import yaw_matrix

_DENSE = 4096  # curve samples per lap used to measure arc length


def look_at(position: np.ndarray, target: np.ndarray, roll_rad: float = 0.0) -> np.ndarray:
    """T_wc of a camera at ``position`` looking at ``target`` with world z up (OpenCV axes)."""
    z = target - position
    z = z / np.linalg.norm(z)
    x = np.cross(z, np.array([0.0, 0.0, 1.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(roll_rad), np.sin(roll_rad)
    R = np.stack([x, y, z], axis=1) @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = position
    return T


class _Wobble:
    """Sum of sines, each periodic over the whole sequence (so a loop still closes)."""

    def __init__(self, rng: np.random.Generator, duration_s: float, dims: int, periods_s=(3.1, 4.7, 7.3)):
        self.cycles = np.array([max(1, int(round(duration_s / p))) for p in periods_s], dtype=np.float64)
        self.phase = rng.uniform(0, 2 * np.pi, (dims, len(periods_s)))
        self.weight = np.array([0.5, 0.3, 0.2])

    def __call__(self, s: np.ndarray) -> np.ndarray:
        """(len(s), dims) in [-1, 1] for s in [0, 1] (fraction of the sequence)."""
        arg = 2 * np.pi * s[:, None, None] * self.cycles[None, None, :] + self.phase[None]
        return (np.sin(arg) * self.weight).sum(axis=-1)


def _curve(kind: str, s: np.ndarray, laps: int, alpha: float, cfg: TrajectoryConfig, center: np.ndarray, azimuth0: float,
           wobble_pos: _Wobble, wobble_look: _Wobble, wobble_roll: _Wobble):
    """Positions (N, 3), look-at targets (N, 3) and roll (N,) at sequence fractions s."""
    if kind == "loop":
        phi = 2 * np.pi * laps * s
        az = alpha * np.radians(cfg.loop_azimuth_deg) * np.sin(phi)
        r = cfg.radius - alpha * cfg.loop_radial * np.cos(phi)
        h = cfg.height + alpha * cfg.loop_vertical * np.sin(2 * phi)
    else:
        phi = np.pi * laps * s
        az = -alpha * np.radians(cfg.sweep_azimuth_deg) * np.cos(phi)
        r = cfg.radius + alpha * 0.5 * cfg.loop_radial * np.sin(phi)
        h = cfg.height + alpha * cfg.loop_vertical * np.sin(phi)
    theta = azimuth0 + az
    pos = np.stack([center[0] + r * np.cos(theta), center[1] + r * np.sin(theta), h], axis=1)
    w = min(1.0, alpha)
    pos += w * cfg.wobble_position * wobble_pos(s)
    target = center + np.array([0.0, 0.0, cfg.look_height]) + w * cfg.wobble_look * wobble_look(s)
    roll = w * np.radians(cfg.wobble_roll_deg) * wobble_roll(s)[:, 0]
    return pos, target, roll


def _poses_at(kind, s, laps, alpha, cfg, center, azimuth0, wobbles) -> np.ndarray:
    pos, target, roll = _curve(kind, s, laps, alpha, cfg, center, azimuth0, *wobbles)
    return np.stack([look_at(p, t, r) for p, t, r in zip(pos, target, roll)])


def _arc_length(kind, laps, alpha, cfg, center, azimuth0, wobbles) -> tuple[np.ndarray, np.ndarray]:
    s = np.linspace(0.0, 1.0, _DENSE * laps + 1)
    pos, _, _ = _curve(kind, s, laps, alpha, cfg, center, azimuth0, *wobbles)
    seg = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    return s, np.concatenate([[0.0], np.cumsum(seg)])


def camera_path(kind: Literal["loop", "sweep"], frames: int, fps: float, cfg: TrajectoryConfig, center: np.ndarray,
                rng: np.random.Generator) -> np.ndarray:
    """(frames, 4, 4) T_wc poses at ``fps``, constant speed ~cfg.speed, angular speed <= the limit."""
    if kind not in ("loop", "sweep"):
        raise ValueError(f"trajectory kind must be 'loop' or 'sweep', got {kind!r}")
    if frames < 1:
        raise ValueError(f"frames must be >= 1, got {frames}")
    azimuth0 = np.radians(-90.0 + rng.uniform(-10.0, 10.0))
    duration = max(frames - 1, 1) / fps
    wobbles = (_Wobble(rng, duration, 3), _Wobble(rng, duration, 3), _Wobble(rng, duration, 1))
    if frames == 1:
        return _poses_at(kind, np.zeros(1), 1, 0.0, cfg, center, azimuth0, wobbles)
    speed = min(cfg.speed, cfg.max_speed)
    needed = speed * duration
    _, full = _arc_length(kind, 1, 1.0, cfg, center, azimuth0, wobbles)
    laps = max(1, int(np.ceil(needed / full[-1])))
    alpha = needed / (laps * full[-1])
    for _ in range(8):
        s_dense, length = _arc_length(kind, laps, alpha, cfg, center, azimuth0, wobbles)
        # scale towards the target length (the wobble makes length slightly non-linear in alpha)
        alpha *= needed / length[-1]
        s_dense, length = _arc_length(kind, laps, alpha, cfg, center, azimuth0, wobbles)
        if kind == "loop":  # constant speed around the closed loop
            s = np.interp(np.linspace(0.0, length[-1], frames), length, s_dense)
        else:  # uniform phase: the sweep slows to a stop at each end, as a hand-held camera does
            s = np.linspace(0.0, 1.0, frames)
        poses = _poses_at(kind, s, laps, alpha, cfg, center, azimuth0, wobbles)
        lin, ang = path_speeds(poses, fps)
        limit = np.radians(cfg.max_angular_speed_deg)
        if ang.max() <= limit and lin.max() <= cfg.max_speed:
            return poses
        needed *= 0.9 * min(limit / max(ang.max(), 1e-12), cfg.max_speed / max(lin.max(), 1e-12))
        alpha = needed / (laps * full[-1])
    return poses


def path_speeds(poses: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-step linear speed (m/s) and angular speed (rad/s) of a (N, 4, 4) T_wc path."""
    if len(poses) < 2:
        return np.zeros(1), np.zeros(1)
    lin = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1) * fps
    R_rel = np.einsum("nji,njk->nik", poses[:-1, :3, :3], poses[1:, :3, :3])
    cos = np.clip((np.trace(R_rel, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    return lin, np.arccos(cos) * fps


def obstacle_path(frames: int, fps: float, cfg: ObstacleConfig, center: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(frames, 4, 4) T_wo of an obstacle walking back and forth along x through the cluster.

    It walks along the line y = center_y + line_offset, x = center_x - half_length * cos(w t) (peak
    speed cfg.speed at mid-line), turning smoothly to face where it walks (its front is -y in
    its own frame; it faces the camera while it turns at either end).
    """
    t = np.arange(frames) / fps
    omega = cfg.speed / cfg.half_length
    phase = rng.uniform(-0.3, 0.3)
    x = center[0] - cfg.half_length * np.cos(omega * t + phase)
    vx = cfg.half_length * omega * np.sin(omega * t + phase)
    yaw = 0.5 * np.pi * np.tanh(3.0 * vx / cfg.speed)
    poses = np.tile(np.eye(4), (frames, 1, 1))
    for i in range(frames):
        poses[i, :3, :3] = yaw_matrix(yaw[i])
        poses[i, :3, 3] = (x[i], center[1] + cfg.line_offset, 0.0)
    return poses


_NOMINAL_DURATION_S = 10.0  # the WalkThroughConfig times are given for a sequence this long


def _horizontal(v: np.ndarray) -> np.ndarray:
    h = np.array([v[0], v[1], 0.0])
    return h / max(np.linalg.norm(h), 1e-9)


def _yaw_facing(direction: np.ndarray) -> float:
    """Yaw that turns a model's front (-y in its frame) towards the horizontal ``direction``."""
    return float(np.arctan2(direction[0], -direction[1]))


def walk_through_path(frames: int, fps: float, camera_poses: np.ndarray, center: np.ndarray, pushed_T_wo: np.ndarray,
                      pushed_half_width: float, room_half: tuple[float, float], cfg: WalkThroughConfig
                      ) -> tuple[np.ndarray, np.ndarray, dict]:
    """The walk of the 'walking' preset: (person T_wo (frames, 4, 4), pushed object T_wo (frames, 4, 4), events).

    The person starts behind the camera's left (out of view), walks a straight line across the
    view that passes ``cfg.pass_distance`` from where the camera is at ``cfg.pass_time_s``, at
    ``cfg.pass_angle_deg`` to the image plane (from near left to far right, so it is seen at an
    angle rather than in profile), then walks to the side of the pushed object
    (a chair beside the table, at ``pushed_T_wo``) away from the cluster centre, pulls it
    ``cfg.pull_distance`` straight away from the centre and walks off towards the room's front
    corner on that side. It faces where it walks, and faces the chair while pulling it (it walks
    backwards). Straight segments at constant speed; the heading is smoothed over 0.25 s.

    Times scale with the sequence's duration (see WalkThroughConfig). room_half: the room's half
    width and half depth (metres), to keep the path inside it. events: the times (seconds) of
    'pass_start', 'pass_mid', 'pass_end', 'pull_start', 'pull_end' and 'exit', and the
    world-frame 'pull_direction'.
    """
    if frames < 1:
        raise ValueError(f"frames must be >= 1, got {frames}")
    duration = max(frames - 1, 1) / fps
    scale = duration / _NOMINAL_DURATION_S
    v, L, d = cfg.speed, cfg.pass_half_length, cfg.pass_distance
    k_pass = int(np.clip(round(cfg.pass_time_s * scale * fps), 0, frames - 1))
    cam = camera_poses[k_pass]
    cp = np.array([cam[0, 3], cam[1, 3], 0.0])
    fwd, right = _horizontal(cam[:3, 2]), _horizontal(cam[:3, 0])
    lim = np.array([room_half[0] - 0.3, room_half[1] - 0.3, 0.0])
    inside = lambda p: np.clip(p, -lim, lim)

    start = inside(cp - 0.6 * fwd - L * right)
    alpha = np.radians(cfg.pass_angle_deg)
    along = np.cos(alpha) * right + np.sin(alpha) * fwd  # walking direction of the crossing
    closest = cp + d * (np.cos(alpha) * fwd - np.sin(alpha) * right)
    a, b = closest - L * along, closest + L * along
    chair = np.array([pushed_T_wo[0, 3], pushed_T_wo[1, 3], 0.0])
    away = _horizontal(chair - center) if np.linalg.norm((chair - center)[:2]) > 1e-6 else right
    grab = chair + away * (pushed_half_width + 0.2)
    release = grab + away * cfg.pull_distance
    leave = inside(center + np.array([np.sign(away[0] or 1.0) * room_half[0], -room_half[1], 0.0]))

    t_a = cfg.pass_time_s - L / v
    knots = [(t_a - np.linalg.norm(a - start) / v, start), (t_a, a), (cfg.pass_time_s + L / v, b)]
    t_grab = knots[-1][0] + np.linalg.norm(grab - b) / v
    knots.append((t_grab, grab))
    t_pull0 = t_grab + cfg.pull_pause_s
    knots.append((t_pull0, grab))
    t_pull1 = t_pull0 + cfg.pull_distance / cfg.pull_speed
    knots.append((t_pull1, release))
    t_leave = t_pull1 + cfg.pull_pause_s
    knots.append((t_leave, release))
    knots.append((t_leave + np.linalg.norm(leave - release) / v, leave))
    kt = np.array([k[0] for k in knots]) * scale
    kp = np.stack([k[1] for k in knots])

    t = np.arange(frames) / fps
    pos = np.stack([np.interp(t, kt, kp[:, c]) for c in range(3)], axis=1)
    # heading: where it walks; towards the chair while grabbing and pulling it
    vel = np.gradient(pos, axis=0) * fps if frames > 1 else np.zeros_like(pos)
    heading = np.empty(frames)
    last = _yaw_facing(a - start)
    for i in range(frames):
        if t_grab * scale - 0.2 * scale <= t[i] <= t_leave * scale:
            last = _yaw_facing(-away)
        elif np.linalg.norm(vel[i, :2]) > 0.1 * v / max(scale, 1e-9):
            last = _yaw_facing(vel[i])
        heading[i] = last
    heading = np.unwrap(heading)
    win = max(1, int(round(0.25 * fps)))
    if win > 1 and frames > 1:
        padded = np.pad(heading, (win // 2, win - 1 - win // 2), mode="edge")
        heading = np.convolve(padded, np.ones(win) / win, mode="valid")

    person = np.tile(np.eye(4), (frames, 1, 1))
    for i in range(frames):
        person[i, :3, :3] = yaw_matrix(heading[i])
        person[i, :3, 3] = pos[i]
    frac = np.clip((t - t_pull0 * scale) / max((t_pull1 - t_pull0) * scale, 1e-9), 0.0, 1.0)
    pushed = np.tile(np.asarray(pushed_T_wo, dtype=np.float64), (frames, 1, 1))
    pushed[:, :3, 3] += frac[:, None] * cfg.pull_distance * away[None, :]
    events = {"pass_start": t_a * scale, "pass_mid": cfg.pass_time_s * scale, "pass_end": knots[2][0] * scale,
              "pull_start": t_pull0 * scale, "pull_end": t_pull1 * scale, "exit": kt[-1], "pull_direction": away.tolist()}
    return person, pushed, events
