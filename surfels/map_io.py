"""Surfel map files (format ``"surfels.map"``, version 1; any file name, e.g. ``map.surfels``).

Layout: an uncompressed NumPy ``.npz`` archive (a zip of ``.npy`` arrays, readable without this
package by ``numpy.load``):

- ``header``: a 0-d unicode array holding JSON::

    {"format": "surfels.map", "version": 1, "count": N,
     "fields":   {name: {"dtype": "float32", "width": 3 | null, "unit": "m", "frame": "world"}, ...},
     "channels": {name: {"dtype": "float16", "width": K | null, "fill": 0}, ...},
     "metadata": {...}}            # free-form JSON-serialisable dict given by the caller

- one array per core field: ``position`` (N,3) float32 m world, ``normal`` (N,3) float32 world,
  ``color`` (N,3) float32 RGB [0,1], ``radius`` (N,) float32 m, ``confidence`` (N,) float32,
  ``t0`` (N,) int32 frame, ``t`` (N,) int32 frame;
- one array per extra channel, stored as ``channel.<name>`` with the channel's own dtype.

Size: 52 bytes per surfel for the core fields (3*4 + 3*4 + 3*4 + 4 + 4 + 4 + 4), plus each
channel's width times its element size (e.g. 81 float16 class probabilities: +162 bytes), plus a
few hundred bytes of zip/npy headers per file. Values round-trip bit-exactly.

Writes are atomic: the archive is written to a temporary file in the destination folder, flushed
and fsynced, then renamed over the destination with ``os.replace``; a crash leaves either the old
file or the new one, never a partial file.
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
import zlib
from pathlib import Path

import numpy as np
import torch

from surfels.map import CORE_FIELDS, SurfelMap

FORMAT_NAME = "surfels.map"
FORMAT_VERSION = 1
_CHANNEL_PREFIX = "channel."

_FIELD_DOC = {
    "position": {"unit": "m", "frame": "world"},
    "normal": {"unit": "unit vector", "frame": "world"},
    "color": {"unit": "RGB in [0, 1]", "frame": None},
    "radius": {"unit": "m", "frame": None},
    "confidence": {"unit": "accumulated observation weight", "frame": None},
    "t0": {"unit": "frame index (creation)", "frame": None},
    "t": {"unit": "frame index (last update)", "frame": None},
}


_FINITE_FIELDS = ("position", "normal", "radius", "confidence")
"""Core fields every surfel has finite values in (the engine never writes NaN there)."""


class MapFormatError(ValueError):
    """A file is not a surfel map of a version this code reads."""


def _dtype_name(dtype: torch.dtype) -> str:
    return str(dtype).replace("torch.", "")


def _torch_dtype(name: str, path: Path) -> torch.dtype:
    dt = getattr(torch, name, None)
    if not isinstance(dt, torch.dtype):
        raise MapFormatError(f"{path}: unknown dtype {name!r} in header")
    return dt


def save_map(surfel_map: SurfelMap, path: str | Path, metadata: dict | None = None) -> Path:
    """Write ``surfel_map`` (all surfels, all channels) to ``path`` atomically; returns the path.

    metadata: optional JSON-serialisable dict stored in the header (e.g. intrinsics, frame count).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    header = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "count": len(surfel_map),
        "fields": {
            name: {"dtype": _dtype_name(dtype), "width": width, **_FIELD_DOC[name]} for name, (width, dtype) in CORE_FIELDS.items()
        },
        "channels": {},
        "metadata": metadata or {},
    }
    arrays: dict[str, np.ndarray] = {}
    for name in CORE_FIELDS:
        arrays[name] = surfel_map.field(name).detach().cpu().numpy()
    for name in surfel_map.channel_names:
        spec = surfel_map.channel_spec(name)
        fill = spec.fill.item() if hasattr(spec.fill, "item") else spec.fill
        header["channels"][name] = {"dtype": _dtype_name(spec.dtype), "width": spec.width, "fill": fill}
        t = surfel_map.channel(name).detach().cpu()
        # numpy has no bfloat16: store its bits (documented by the header dtype).
        arrays[_CHANNEL_PREFIX + name] = t.view(torch.int16).numpy() if spec.dtype == torch.bfloat16 else t.numpy()
    arrays["header"] = np.array(json.dumps(header))

    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def read_header(path: str | Path) -> dict:
    """The JSON header of a map file (validated: format name and version)."""
    path = Path(path)
    try:
        with _open(path) as z:
            return _header(z, path)
    except (MapFormatError, FileNotFoundError):
        raise
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, KeyError, AttributeError) as exc:
        raise MapFormatError(f"{path}: damaged surfel map ({type(exc).__name__}: {exc})") from None


def _open(path: Path):
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such surfel map file")
    try:
        return np.load(path, allow_pickle=False)
    except Exception as e:  # zipfile.BadZipFile, ValueError, OSError ...
        raise MapFormatError(f"{path}: not a surfel map (.npz) file: {e}") from e


def _header(z, path: Path) -> dict:
    if "header" not in z.files:
        raise MapFormatError(f"{path}: not a surfel map file (no 'header' entry)")
    try:
        header = json.loads(str(z["header"]))
    except json.JSONDecodeError as e:
        raise MapFormatError(f"{path}: header is not valid JSON: {e}") from e
    if header.get("format") != FORMAT_NAME:
        raise MapFormatError(f"{path}: format is {header.get('format')!r}, expected {FORMAT_NAME!r}")
    if header.get("version") != FORMAT_VERSION:
        raise MapFormatError(f"{path}: format version {header.get('version')!r} is not supported (this code reads version {FORMAT_VERSION})")
    return header


def load_map(path: str | Path, device: str | torch.device = "cpu") -> SurfelMap:
    """Read a map file onto ``device``. Raises MapFormatError naming the file on bad input.

    The header (with the caller's metadata) is available from :func:`read_header`."""
    path = Path(path)
    try:
        return _load_map(path, device)
    except (MapFormatError, FileNotFoundError):
        raise
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, KeyError, TypeError, AttributeError,
            OverflowError) as exc:
        # a damaged archive (bad CRC, truncated member) or a header whose values have the wrong types
        raise MapFormatError(f"{path}: damaged surfel map ({type(exc).__name__}: {exc})") from None


def _load_map(path: Path, device) -> SurfelMap:
    with _open(path) as z:
        header = _header(z, path)
        n = int(header["count"])
        arrays = {}
        for name, (width, dtype) in CORE_FIELDS.items():
            if name not in z.files:
                raise MapFormatError(f"{path}: field {name!r} is missing")
            a = z[name]
            expect = (n,) if width is None else (n, width)
            if a.shape != expect or str(a.dtype) != _dtype_name(dtype):
                raise MapFormatError(f"{path}: field {name!r} is {a.shape} {a.dtype}, expected {expect} {_dtype_name(dtype)}")
            if name in _FINITE_FIELDS and not np.isfinite(a).all():
                raise MapFormatError(f"{path}: field {name!r} holds non-finite values (NaN or infinity); "
                                     "expected finite numbers (a damaged map)")
            arrays[name] = torch.from_numpy(np.ascontiguousarray(a))
        m = SurfelMap(max(n, 1), device)
        channels = {}
        for name, spec in header.get("channels", {}).items():
            key = _CHANNEL_PREFIX + name
            if key not in z.files:
                raise MapFormatError(f"{path}: channel {name!r} is in the header but its array is missing")
            dtype = _torch_dtype(spec["dtype"], path)
            m.add_channel(name, spec["width"], dtype, spec.get("fill", 0))
            t = torch.from_numpy(np.ascontiguousarray(z[key]))
            if dtype == torch.bfloat16:
                t = t.view(torch.bfloat16)
            expect = (n,) if spec["width"] is None else (n, spec["width"])
            if tuple(t.shape) != expect or t.dtype != dtype:
                raise MapFormatError(f"{path}: channel {name!r} is {tuple(t.shape)} {t.dtype}, expected {expect} {dtype}")
            channels[name] = t
    m.append(
        position=arrays["position"],
        normal=arrays["normal"],
        color=arrays["color"],
        radius=arrays["radius"],
        confidence=arrays["confidence"],
        t0=arrays["t0"],
        t=arrays["t"],
        **channels,
    )
    return m
