"""``realsense:`` dataset specs: a RealSense camera live through ``pyrealsense2`` (optional extra
``pip install 'objectfusion[realsense]'``), or a RealSense recording played back through the same
librealsense pipeline.

- ``realsense:`` the first camera found; ``realsense:SERIAL`` that camera; ``realsense:FILE``
  (.bag or .db3) a recording, played as fast as it is read (never dropping frames).
- Live streams are colour rgb8 and depth z16 at 640x480, 30 Hz (a mode every D400 camera has);
  librealsense's ``align`` re-projects depth into the colour camera, so depth is registered to
  colour as the pipeline expects. Intrinsics are the colour stream's, the depth scale the depth
  sensor's units.
- A live camera has no end: ``dataset.max_frames`` (``--frames N``) says how many frames to take.
  A recording ends when its frames do (at most ``max_frames``).
- Frames come in capture order only: this dataset is iterated once, front to back.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from surfels.camera import Intrinsics

from objectfusion.datasets.base import Dataset, DatasetConfig, FrameSource
from objectfusion.datasets.errors import DatasetError, StreamEnded

REALSENSE_PREFIX = "realsense:"
LIVE_SIZE = (640, 480)
LIVE_FPS = 30
WAIT_MS = 5000
"""How long to wait for a frame before deciding the stream has ended (playback) or failed (live)."""


class LiveRealSense(Dataset):
    """A Dataset whose frames come from a running librealsense pipeline, in order."""

    def __iter__(self):
        for i in range(len(self)):
            try:
                frame = self[i]
            except StreamEnded:
                return
            yield frame


class _Stream:
    """A started pipeline; ``next()`` gives the next (colour RGB, depth metres, seconds)."""

    def __init__(self, target: str, spec: str) -> None:
        try:
            import pyrealsense2 as rs
        except ImportError:
            raise DatasetError(f"{spec}: RealSense capture needs pyrealsense2: pip install 'objectfusion[realsense]'") from None
        self.rs, self.spec = rs, spec
        cfg = rs.config()
        self.playback = bool(target) and Path(target).suffix.lower() in (".bag", ".db3")
        if self.playback:
            if not Path(target).is_file():
                raise DatasetError(f"{spec}: recording {target} not found")
            cfg.enable_device_from_file(target, repeat_playback=False)
        else:
            if target:
                cfg.enable_device(target)
            cfg.enable_stream(rs.stream.depth, *LIVE_SIZE, rs.format.z16, LIVE_FPS)
            cfg.enable_stream(rs.stream.color, *LIVE_SIZE, rs.format.rgb8, LIVE_FPS)
        self.pipe = rs.pipeline()
        try:
            profile = self.pipe.start(cfg)
        except RuntimeError as exc:
            what = f"recording {target}" if self.playback else (f"camera {target}" if target else "a RealSense camera")
            raise DatasetError(f"{spec}: cannot start {what} ({exc})") from None
        device = profile.get_device()
        if self.playback:
            device.as_playback().set_real_time(False)  # wait for the reader instead of dropping frames
        units = float(f"{device.first_depth_sensor().get_depth_scale():.7g}")  # float32 metres per unit
        self.depth_scale = 1.0 / units
        ci = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        self.intrinsics = Intrinsics(ci.width, ci.height, ci.fx, ci.fy, ci.ppx, ci.ppy)
        self.align = rs.align(rs.stream.color)
        self._last = None

    def next(self) -> tuple[np.ndarray, np.ndarray, float]:
        rs = self.rs
        while True:
            ok, frames = self.pipe.try_wait_for_frames(WAIT_MS)
            if not ok:
                if self.playback:
                    raise StreamEnded
                raise DatasetError(f"{self.spec}: no frames from the camera for {WAIT_MS / 1000:.0f} s")
            frames = self.align.process(frames)
            depth, color = frames.get_depth_frame(), frames.get_color_frame()
            if not depth or not color:
                continue
            # The syncer emits a frameset per arriving frame, pairing it with the other stream's
            # latest: a frame is a pair in which both images are new.
            key = (depth.get_frame_number(), color.get_frame_number())
            if self._last is not None and (key[0] == self._last[0] or key[1] == self._last[1]):
                continue
            self._last = key
            rgb = np.asanyarray(color.get_data()).copy()
            if color.get_profile().format() == rs.format.bgr8:
                rgb = rgb[:, :, ::-1].copy()
            metres = np.asanyarray(depth.get_data()).astype(np.float32) / np.float32(self.depth_scale)
            return rgb, metres, frames.get_timestamp() / 1000.0

    def close(self) -> None:
        self.pipe.stop()


def _recorded_frames(path: Path) -> int | None:
    """Colour frames in a recording (from the bag's index), None when unknown."""
    try:
        from objectfusion.datasets.rosbag import BagFile

        bag = BagFile(path)
    except DatasetError:
        return None
    try:
        counts = [info.msgcount for t, info in bag.reader.topics.items() if "/Color_" in t and "/image/data" in t]
    finally:
        bag.close()
    return max(counts) if counts else None


def open_realsense(spec: str, config: DatasetConfig) -> Dataset:
    """Open ``realsense:[SERIAL|FILE]`` (see the module docstring)."""
    target = spec[len(REALSENSE_PREFIX):]
    is_file = bool(target) and Path(target).suffix.lower() in (".bag", ".db3")
    if config.start != 0 or config.stride != 1 or config.stop is not None:
        raise DatasetError(f"{spec}: a RealSense stream is read in order from its start; dataset.start, stop and "
                           "stride do not apply (record it, then run on the recording's bag)")
    n = config.max_frames
    if n is None:
        n = _recorded_frames(Path(target)) if is_file else None
        if n is None:
            raise DatasetError(f"{spec}: a live camera has no end; say how many frames to take with --frames N "
                               "(or --set dataset.max_frames=N)")
    stream = _Stream(target, spec)
    sources = [FrameSource(timestamp=0.0, key=i) for i in range(n)]
    state = {"next": 0}

    def load(src: FrameSource):
        if src.key != state["next"]:
            raise DatasetError(f"{spec}: frames of a RealSense stream come in order; asked for {src.key}, "
                               f"next is {state['next']}")
        try:
            color, depth, t = stream.next()
        except StreamEnded:
            stream.close()
            raise
        state["next"] += 1
        if state["next"] == n:
            stream.close()  # the last frame: release the camera
        src.timestamp = t
        return color, depth, {}

    return LiveRealSense(layout="realsense", path=spec, intrinsics=stream.intrinsics, depth_scale=stream.depth_scale,
                         sources=sources, load_pixels=load, config=config,
                         intrinsics_source=f"{spec} colour stream")
