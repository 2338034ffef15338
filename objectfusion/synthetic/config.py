"""Tunable parameters of the synthetic ground-truth generator.

World frame of every synthetic scene: z up, floor at z = 0, metres. Cameras use OpenCV axes.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class CameraConfig:
    """Pinhole camera of the synthetic sensor, given for a 640-pixel-wide image.

    Other image sizes scale the focal lengths and principal point with the width.
    """

    # Focal length in x, pixels at 640x480 (Kinect / TUM-like).
    fx: float = 525.0
    # Focal length in y, pixels at 640x480.
    fy: float = 525.0
    # Principal point column, pixels at 640x480.
    cx: float = 319.5
    # Principal point row, pixels at 640x480.
    cy: float = 239.5
    # Frame rate of the sequence, Hz (timestamp of frame i is i / fps).
    fps: float = 30.0


@dataclass
class RoomConfig:
    """The procedural room around the objects."""

    # Room size along the camera's lateral direction, metres.
    width: float = 6.0
    # Room size along the camera's mean viewing direction, metres.
    depth: float = 5.6
    # Floor-to-ceiling height, metres.
    height: float = 2.7
    # Offset of the object cluster from the room centre along the viewing direction, metres
    # (positive moves the cluster away from the camera's side of the room).
    cluster_offset: float = 0.3
    # Random jitter of each object position, metres (uniform in +-jitter).
    position_jitter: float = 0.05
    # Random jitter of each object's yaw, degrees (uniform in +-jitter).
    yaw_jitter_deg: float = 12.0


@dataclass
class TrajectoryConfig:
    """Smooth look-at camera paths around the object cluster (see trajectory.py)."""

    # Mean horizontal distance from the camera to the cluster centre, metres.
    radius: float = 2.1
    # Mean camera height above the floor, metres.
    height: float = 1.35
    # Height of the look-at point above the floor, metres.
    look_height: float = 0.55
    # Target camera speed along the path, m/s (held below max_speed).
    speed: float = 0.22
    # Upper bound on camera speed, m/s.
    max_speed: float = 0.3
    # Upper bound on camera angular speed, degrees/s (the path is slowed to respect it).
    max_angular_speed_deg: float = 30.0
    # Largest azimuth swing of one loop around the cluster, degrees (+- around the mean view).
    loop_azimuth_deg: float = 35.0
    # Radial amplitude of the loop, metres (the loop is an ellipse in azimuth x radius).
    loop_radial: float = 0.35
    # Height amplitude of the loop, metres.
    loop_vertical: float = 0.12
    # Azimuth half-range of the open 'sweep' path, degrees.
    sweep_azimuth_deg: float = 28.0
    # Amplitude of the smooth random wobble of the camera position, metres.
    wobble_position: float = 0.04
    # Amplitude of the smooth random wobble of the look-at point, metres.
    wobble_look: float = 0.08
    # Amplitude of the smooth random camera roll, degrees.
    wobble_roll_deg: float = 2.0


@dataclass
class DepthNoiseConfig:
    """Kinect-like depth noise (Nguyen, Izadi, Lovell 2012; Khoshelham & Elberink 2012)."""

    # Axial noise sigma(z) = sigma_a + sigma_b * (z - sigma_z0)^2, metres (z in metres).
    sigma_a: float = 0.0012
    # Quadratic coefficient of the axial noise, 1/m.
    sigma_b: float = 0.0019
    # Depth at which the axial noise is smallest, metres.
    sigma_z0: float = 0.4
    # Disparity quantisation step, pixels (0 disables); the Kinect reports 1/8 pixel.
    disparity_step_px: float = 0.125
    # Projector-camera baseline used for disparity, metres.
    baseline: float = 0.075
    # Nearest measurable depth, metres.
    min_range: float = 0.4
    # Farthest measurable depth, metres.
    max_range: float = 5.0
    # Surfaces seen at an incidence angle above this are missing, degrees from the normal.
    grazing_angle_deg: float = 80.0
    # A 3x3 neighbourhood spanning more than this fraction of its depth is a depth edge.
    edge_relative_jump: float = 0.04
    # Width of the band around depth edges where pixels may be missing, pixels.
    edge_band_px: int = 1
    # Probability that a pixel in the edge band is missing.
    edge_dropout: float = 0.8
    # Probability that any other valid pixel is missing.
    random_dropout: float = 0.002
    # Gaussian colour noise sigma, 8-bit intensity levels (applied when noise is on).
    color_sigma: float = 1.5


@dataclass
class ObstacleConfig:
    """The obstacle that walks through the 'moving' preset."""

    # Walking speed at the middle of each pass, m/s.
    speed: float = 0.7
    # Half-length of the walking line, metres (it walks back and forth along it).
    half_length: float = 2.0
    # Distance of the walking line from the cluster centre along the viewing direction, metres.
    line_offset: float = 0.62


@dataclass
class WalkThroughConfig:
    """The person of the 'walking' preset: it crosses close in front of the camera, then pulls a
    chair away from the table and leaves (trajectory.walk_through_path).

    Times are given for a 10 s (300-frame) sequence and scale with the sequence's duration, so a
    shorter sequence shows the same events, faster.
    """

    # Walking speed, m/s (people walk at 1-1.5 m/s indoors).
    speed: float = 1.1
    # Closest distance of the crossing line to the camera, metres (the issue asks for a pass
    # within 1-1.5 m; at 1 m, seen at pass_angle_deg, the figure covers up to half the view).
    pass_distance: float = 0.8
    # Angle between the crossing line and the image plane, degrees: 0 crosses straight sideways
    # (the figure then shows the camera its narrow profile), larger walks away while crossing.
    pass_angle_deg: float = 45.0
    # Half-length of the straight crossing, metres (at 1 m the view is ~1.2 m wide, so the figure
    # is in view for about a second of the 2.9 s crossing).
    pass_half_length: float = 1.6
    # When it is mid-way through the crossing, seconds (of the nominal 10 s).
    pass_time_s: float = 3.0
    # How far it pulls the chair away from the table, metres.
    pull_distance: float = 0.4
    # Pulling speed, m/s.
    pull_speed: float = 0.3
    # Pause before and after pulling (turning to grab the chair, letting go), seconds.
    pull_pause_s: float = 0.3


@dataclass
class SyntheticConfig:
    """Every parameter of the generator (composed into the application config as ``synthetic``)."""

    camera: CameraConfig = field(default_factory=CameraConfig)
    room: RoomConfig = field(default_factory=RoomConfig)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    depth_noise: DepthNoiseConfig = field(default_factory=DepthNoiseConfig)
    obstacle: ObstacleConfig = field(default_factory=ObstacleConfig)
    walk_through: WalkThroughConfig = field(default_factory=WalkThroughConfig)
    # Side of each square procedural texture tile, texels.
    texture_size: int = 512
    # Worker threads for each ray cast and for the per-pixel shading strips of a frame (0 = all
    # cores, 1 = no extra threads); the output does not depend on it.
    threads: int = 0
    # Frames rendered concurrently while iterating a sequence (1 = one after another); the ray
    # cast of one frame then overlaps the numpy shading of the next.
    render_workers: int = 2
