"""Tunable parameters of the viser viewer (``objectfusion view`` and ``run --view``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass
class ViewerConfig:
    """What the viewer shows and how much of it it sends to the browser."""

    # Interface to bind the web server to. 127.0.0.1 keeps the map on this machine; 0.0.0.0 shares it
    # with the network.
    host: str = "127.0.0.1"
    # TCP port of the web server (viser moves to the next free port when it is taken; 0 = any free port).
    port: int = 8080
    # Most surfels sent to the browser; larger maps are shown as a uniform random subset (the GUI
    # says so). Count. Each drawn point costs 9 bytes on the wire (float16 xyz + RGB) and GPU memory.
    max_display_points: int = 1_500_000
    # Initial point size (edge of each drawn point), metres; 0 = the surfel diameter (2 x the median
    # surfel radius).
    point_size: float = 0.0
    # Point colouring at start: rgb, class, instance or confidence.
    color_mode: Literal["rgb", "class", "instance", "confidence"] = "rgb"
    # Point positions are sent as float16 (half the bandwidth; relative to the map centre, with
    # steps of 1 mm within 1 m of it and 4 mm at 2-4 m) or float32 (exact).
    point_precision: Literal["float16", "float32"] = "float16"
    # Object boxes are drawn this much (plus half the point size) larger than the object on every
    # side, so the edges are not hidden inside the object's own points. Metres.
    box_padding_m: float = 0.01
    # Camera frustums drawn along the trajectory (evenly spaced over the processed frames). Count.
    max_frustums: int = 60
    # Thumbnails shown inside frustums (frames with a thumbnail in the run folder). Count.
    max_thumbnails: int = 30
    # Depth of a drawn camera frustum, metres.
    frustum_scale: float = 0.08
    # Vertical field of view used when the run does not record intrinsics, degrees.
    default_vfov_deg: float = 45.0
    # Playback speed of the frame slider, frames per second.
    playback_fps: float = 10.0
    # Width of the detection / segmentation images in the GUI panel, pixels (downscaled to it).
    panel_image_width: int = 320
    # Live view (run --view): least time between two point-cloud refreshes, seconds.
    live_min_interval_s: float = 0.5
    # Live view: most of the pipeline's wall time that point-cloud refreshes may take (a refresh
    # that took d seconds is followed by none for d / live_max_overhead). Fraction, (0, 1].
    live_max_overhead: float = 0.2
