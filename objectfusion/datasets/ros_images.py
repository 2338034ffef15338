"""Decoding ROS image messages (deserialised by ``rosbags``) into the project's image conventions.

- Colour: ``sensor_msgs/Image`` with encoding rgb8, bgr8, rgba8, bgra8, mono8 (8UC1/8UC3/8UC4 are
  read as OpenCV's mono/BGR/BGRA, as cv_bridge does), yuv422/uyvy or yuyv, or ``sensor_msgs/CompressedImage`` (JPEG/PNG)
  -> HxWx3 uint8 RGB.
- Depth: ``sensor_msgs/Image`` 16UC1 (mono16) in stored units (millimetres by REP 118, i.e.
  ``depth_scale`` 1000 per metre) or 32FC1 in metres; ``CompressedImage`` from image_transport's
  ``compressedDepth`` plugin (a 12-byte header, then a PNG) or a plain 16-bit PNG
  -> HxW float32 metres, 0 = no measurement (NaN, inf and negative values become 0 as well).

Every error names ``where`` (the bag, topic and time) and what was expected.
"""

from __future__ import annotations

import struct

import cv2
import numpy as np

from objectfusion.datasets.errors import DatasetError

IMAGE_TYPE = "sensor_msgs/msg/Image"
COMPRESSED_TYPE = "sensor_msgs/msg/CompressedImage"
IMAGE_TYPES = (IMAGE_TYPE, COMPRESSED_TYPE)

# Channels and conversion to RGB of each 8-bit raw encoding.
_COLOR_ENCODINGS = {
    "rgb8": (3, None),
    "bgr8": (3, cv2.COLOR_BGR2RGB),
    "8uc3": (3, cv2.COLOR_BGR2RGB),
    "rgba8": (4, cv2.COLOR_RGBA2RGB),
    "bgra8": (4, cv2.COLOR_BGRA2RGB),
    "8uc4": (4, cv2.COLOR_BGRA2RGB),
    "mono8": (1, cv2.COLOR_GRAY2RGB),
    "8uc1": (1, cv2.COLOR_GRAY2RGB),
    # YUV 4:2:2 with 2 bytes per pixel: ROS's "yuv422" is UYVY; RealSense also records YUYV.
    "yuv422": (2, cv2.COLOR_YUV2RGB_UYVY),
    "uyvy": (2, cv2.COLOR_YUV2RGB_UYVY),
    "yuyv": (2, cv2.COLOR_YUV2RGB_YUYV),
    "yuv422_yuy2": (2, cv2.COLOR_YUV2RGB_YUYV),
}
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# image_transport's compressedDepth header: int32 format, then float32 depthQuantA, depthQuantB.
_COMPRESSED_DEPTH_HEADER = 12


def _raw_rows(msg, itemsize: int, channels: int, where: str) -> np.ndarray:
    """The raw image's bytes as an (H, W*channels*itemsize) uint8 array, row padding (step) removed."""
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    row = w * channels * itemsize
    data = np.frombuffer(memoryview(msg.data), dtype=np.uint8)
    if step < row or data.size < h * step:
        raise DatasetError(
            f"{where}: {msg.encoding} image of {w}x{h} needs {h} rows of at least {row} bytes "
            f"(step {step}), got {data.size} bytes"
        )
    return data[: h * step].reshape(h, step)[:, :row]


def _to_rgb(img: np.ndarray, where: str) -> np.ndarray:
    """A decoded OpenCV image (grey, BGR or BGRA, 8 bit) as RGB."""
    if img.dtype != np.uint8:
        raise DatasetError(f"{where}: expected an 8-bit colour image, got {img.dtype}")
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def decode_color(msg, msgtype: str, where: str) -> np.ndarray:
    """HxWx3 uint8 RGB from an Image or CompressedImage message."""
    if msgtype == COMPRESSED_TYPE:
        img = cv2.imdecode(np.frombuffer(memoryview(msg.data), dtype=np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise DatasetError(f"{where}: cannot decode the compressed colour image (format {msg.format!r})")
        return _to_rgb(img, where)
    if msgtype != IMAGE_TYPE:
        raise DatasetError(f"{where}: expected a sensor_msgs/Image or CompressedImage colour topic, got {msgtype}")
    enc = msg.encoding.lower()
    if enc not in _COLOR_ENCODINGS:
        raise DatasetError(
            f"{where}: colour encoding {msg.encoding!r} is not supported; expected one of {', '.join(_COLOR_ENCODINGS)}"
        )
    channels, code = _COLOR_ENCODINGS[enc]
    img = _raw_rows(msg, 1, channels, where).reshape(int(msg.height), int(msg.width), channels)
    if code is None:
        return np.ascontiguousarray(img)
    return cv2.cvtColor(img if channels > 1 else img[:, :, 0], code)


def _valid_metres(depth: np.ndarray) -> np.ndarray:
    depth = depth.astype(np.float32, copy=False)
    return np.where(np.isfinite(depth) & (depth > 0), depth, np.float32(0)).astype(np.float32)


def decode_depth(msg, msgtype: str, depth_scale: float, where: str) -> np.ndarray:
    """HxW float32 metres from an Image or CompressedImage depth message.

    ``depth_scale``: stored units per metre of 16-bit depth (1000 for millimetres); 32-bit float
    depth is metres already.
    """
    if msgtype == COMPRESSED_TYPE:
        return _decode_compressed_depth(msg, depth_scale, where)
    if msgtype != IMAGE_TYPE:
        raise DatasetError(f"{where}: expected a sensor_msgs/Image or CompressedImage depth topic, got {msgtype}")
    enc = msg.encoding.lower()
    h, w = int(msg.height), int(msg.width)
    order = ">" if msg.is_bigendian else "<"
    if enc in ("16uc1", "mono16"):
        raw = _raw_rows(msg, 2, 1, where).copy().view(f"{order}u2").reshape(h, w)
        return raw.astype(np.float32) / np.float32(depth_scale)
    if enc == "32fc1":
        raw = _raw_rows(msg, 4, 1, where).copy().view(f"{order}f4").reshape(h, w)
        return _valid_metres(raw)
    raise DatasetError(f"{where}: depth encoding {msg.encoding!r} is not supported; expected 16UC1 (mm) or 32FC1 (m)")


def _decode_compressed_depth(msg, depth_scale: float, where: str) -> np.ndarray:
    data = bytes(memoryview(msg.data))
    fmt = msg.format.lower()
    header = b""
    if not data.startswith(_PNG_SIGNATURE) and len(data) > _COMPRESSED_DEPTH_HEADER:
        header, data = data[:_COMPRESSED_DEPTH_HEADER], data[_COMPRESSED_DEPTH_HEADER:]
    img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.dtype != np.uint16 or img.ndim != 2:
        raise DatasetError(
            f"{where}: cannot decode compressed depth (format {msg.format!r}); expected a 16-bit single-channel PNG, "
            "as image_transport's compressedDepth writes"
        )
    if fmt.startswith("32fc1"):
        # compressedDepth stores float depth as quantised inverse depth: d = A / (v - B), v = 0 none.
        if not header:
            raise DatasetError(f"{where}: 32FC1 compressedDepth image without its 12-byte quantisation header")
        _, quant_a, quant_b = struct.unpack("<iff", header)
        v = img.astype(np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = np.where(v > 0, np.float32(quant_a) / (v - np.float32(quant_b)), np.float32(0))
        return _valid_metres(depth)
    return img.astype(np.float32) / np.float32(depth_scale)
