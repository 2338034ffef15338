"""Checkpoints of a run's whole state, written atomically and verified by checksum when read.

A checkpoint is a folder ``DIR/checkpoints/<frame:06d>/`` (frame = frames done) holding:

- ``map.surfels``   the surfel map with every channel (``surfels.map_io``: label state included);
- ``state.npz``     the named numpy arrays of the state (poses, anchors ...), ``allow_pickle=False``;
- ``state.json``    the rest of the state as JSON; each array appears there as ``{"__array__": KEY}``
                    naming its entry in ``state.npz`` (no pickled objects anywhere);
- ``manifest.json`` written last: format and version, frames done, the run's identity (dataset
                    fingerprint and configuration, to refuse a resume with other ones), and the
                    sha256 and size of the three files above.

It is written into a hidden temporary folder beside, each file fsynced, then renamed into place, so
a crash leaves the folder whole or absent; a checkpoint damaged afterwards (or written by a
filesystem that reorders renames) fails its checksum and :func:`latest_checkpoint` falls back to
the previous one. The newest ``keep`` checkpoints are kept.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

import numpy as np

from surfels.map_io import MapFormatError, load_map, save_map

from objectfusion.run_folder.layout import CHECKPOINT_DIR
from objectfusion.run_folder.read import RunFolderError

log = logging.getLogger(__name__)

FORMAT = "objectfusion.checkpoint"
VERSION = 1
MANIFEST = "manifest.json"
STATE_JSON = "state.json"
STATE_ARRAYS = "state.npz"
MAP = "map.surfels"
_ARRAY_TAG = "__array__"


class CheckpointError(RunFolderError):
    """A checkpoint cannot be used: damaged, of another format, or of another run (message says which)."""


@dataclass
class Checkpoint:
    """A verified checkpoint: its folder, frames done, the run identity and the decoded state."""

    path: Path
    frames_done: int
    identity: dict
    state: dict
    surfel_map: Any


# ------------------------------------------------------------------------------ state codec

def split_arrays(tree: Any, arrays: dict[str, np.ndarray], key: str = "s") -> Any:
    """``tree`` with every numpy array moved into ``arrays`` (replaced by a tag naming it) and numpy
    scalars made Python numbers, so the rest is plain JSON."""
    if isinstance(tree, np.ndarray):
        if tree.dtype == object:
            raise TypeError(f"checkpoint state {key}: object arrays cannot be stored")
        arrays[key] = tree
        return {_ARRAY_TAG: key}
    if isinstance(tree, dict):
        out = {}
        for k, v in tree.items():
            if not isinstance(k, str):
                raise TypeError(f"checkpoint state {key}: key {k!r} is not a string")
            out[k] = split_arrays(v, arrays, f"{key}.{k}")
        return out
    if isinstance(tree, (list, tuple)):
        return [split_arrays(v, arrays, f"{key}.{i}") for i, v in enumerate(tree)]
    if isinstance(tree, (np.bool_,)):
        return bool(tree)
    if isinstance(tree, np.integer):
        return int(tree)
    if isinstance(tree, np.floating):
        return float(tree)
    if tree is None or isinstance(tree, (bool, int, float, str)):
        return tree
    raise TypeError(f"checkpoint state {key}: {type(tree).__name__} is not storable (numbers, strings, lists, dicts, arrays)")


def join_arrays(tree: Any, arrays: Any, where: str) -> Any:
    """Inverse of :func:`split_arrays` (``arrays``: the opened npz); a missing array is an error."""
    if isinstance(tree, dict):
        if set(tree) == {_ARRAY_TAG}:
            name = tree[_ARRAY_TAG]
            if not isinstance(name, str) or name not in arrays.files:
                raise CheckpointError(f"{where}: array {name!r} named in {STATE_JSON} is missing from {STATE_ARRAYS}")
            return np.asarray(arrays[name])
        return {k: join_arrays(v, arrays, where) for k, v in tree.items()}
    if isinstance(tree, list):
        return [join_arrays(v, arrays, where) for v in tree]
    return tree


# ------------------------------------------------------------------------------ writing

def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _fsync_write(path: Path, data: bytes) -> None:
    with open(path, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def checkpoint_root(out: Path) -> Path:
    return Path(out) / CHECKPOINT_DIR


def write_checkpoint(out: Path, frames_done: int, identity: dict, state: dict, surfel_map: Any,
                     keep: int = 2) -> Path:
    """Write a checkpoint of ``state`` and ``surfel_map`` after ``frames_done`` frames; keep the newest ``keep``."""
    root = checkpoint_root(out)
    root.mkdir(parents=True, exist_ok=True)
    final = root / f"{int(frames_done):06d}"
    tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{final.name}-", dir=root))
    try:
        arrays: dict[str, np.ndarray] = {}
        tree = split_arrays(state, arrays)
        _fsync_write(tmp / STATE_JSON, (json.dumps(tree, allow_nan=True) + "\n").encode())
        with open(tmp / STATE_ARRAYS, "wb") as fh:
            np.savez(fh, **arrays)
            fh.flush()
            os.fsync(fh.fileno())
        save_map(surfel_map, tmp / MAP, metadata={"checkpoint_frames_done": int(frames_done)})
        files = {name: {"sha256": sha256_file(tmp / name), "bytes": (tmp / name).stat().st_size}
                 for name in (STATE_JSON, STATE_ARRAYS, MAP)}
        manifest = {"format": FORMAT, "version": VERSION, "frames_done": int(frames_done),
                    "identity": identity, "files": files}
        _fsync_write(tmp / MANIFEST, (json.dumps(manifest, indent=2) + "\n").encode())
        _fsync_dir(tmp)
        if final.exists():
            # Same frame count again (a resumed run stopping where it started): replace it.
            shutil.rmtree(final)
        os.rename(tmp, final)
        _fsync_dir(root)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    for old in list_checkpoints(out)[keep:]:
        shutil.rmtree(old, ignore_errors=True)
    return final


def list_checkpoints(out: Path) -> list[Path]:
    """Checkpoint folders of a run folder, newest (most frames done) first."""
    root = checkpoint_root(out)
    if not root.is_dir():
        return []
    found = [p for p in root.iterdir() if p.is_dir() and p.name.isdigit()]
    return sorted(found, key=lambda p: int(p.name), reverse=True)


def clear_temporaries(out: Path) -> None:
    """Remove half-written checkpoint folders left by a crash."""
    root = checkpoint_root(out)
    if root.is_dir():
        for p in root.iterdir():
            if p.name.startswith(".tmp-") and p.is_dir():
                shutil.rmtree(p, ignore_errors=True)


# ------------------------------------------------------------------------------ reading

def read_checkpoint(path: Path, device: str = "cpu") -> Checkpoint:
    """Read and verify one checkpoint folder; raises CheckpointError naming the file and the fault."""
    path = Path(path)
    mpath = path / MANIFEST
    try:
        manifest = json.loads(mpath.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CheckpointError(f"{mpath}: missing (checkpoint not finished)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{mpath}: not a readable JSON manifest ({exc})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT or manifest.get("version") != VERSION:
        raise CheckpointError(f"{mpath}: expected format {FORMAT!r} version {VERSION}")
    files = manifest.get("files")
    if not isinstance(files, dict) or set(files) != {STATE_JSON, STATE_ARRAYS, MAP}:
        raise CheckpointError(f"{mpath}: expected checksums of {STATE_JSON}, {STATE_ARRAYS} and {MAP}")
    for name, info in files.items():
        f = path / name
        if not f.is_file():
            raise CheckpointError(f"{f}: missing")
        if not isinstance(info, dict) or f.stat().st_size != info.get("bytes") or sha256_file(f) != info.get("sha256"):
            raise CheckpointError(f"{f}: checksum mismatch (torn or damaged checkpoint)")
    frames_done = manifest.get("frames_done")
    if not isinstance(frames_done, int) or frames_done < 0:
        raise CheckpointError(f"{mpath}: frames_done must be a non-negative integer, got {frames_done!r}")
    try:
        tree = json.loads((path / STATE_JSON).read_text(encoding="utf-8"))
        with np.load(path / STATE_ARRAYS, allow_pickle=False) as arrays:
            state = join_arrays(tree, arrays, str(path / STATE_ARRAYS))
        surfel_map = load_map(path / MAP, device=device)
    except CheckpointError:
        raise
    except (MapFormatError, ValueError, OSError) as exc:
        raise CheckpointError(f"{path}: checkpoint files do not decode ({exc})") from None
    return Checkpoint(path, frames_done, manifest.get("identity") or {}, state, surfel_map)


def latest_checkpoint(out: Path, device: str = "cpu") -> Optional[Checkpoint]:
    """The newest checkpoint that verifies, falling back past damaged ones (logged); None if none."""
    for path in list_checkpoints(out):
        try:
            return read_checkpoint(path, device)
        except CheckpointError as exc:
            log.warning("skipping damaged checkpoint: %s", exc)
    return None
