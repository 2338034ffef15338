"""Seeded mutation fuzzing of every file the project reads (#14): each case damages one file of a
valid input (truncation, random bytes, flipped bytes, empty, non-UTF-8 text, NaN / infinite
numbers, wrong image dimensions or dtypes, JSON values of the wrong type, a folder or a symlink
loop in its place) and runs the reader. A case passes when the reader either accepts the input
(and what it returns is sane: finite numbers) or raises the project's own error whose message
names the damaged file (or its folder); any other exception is a traceback a user would see.

Used by tests/test_fuzz_inputs.py (a fast subset) and bench/bench_fuzz.py (the full run).
"""

from __future__ import annotations

import json
import os
import re
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import cv2
import numpy as np
import torch

from objectfusion.config import ConfigError, load_run_config
from objectfusion.datasets import DatasetError, open_dataset
from objectfusion.run.checkpoint import CheckpointError, read_checkpoint, write_checkpoint
from objectfusion.run_folder.read import RunFolder, RunFolderError
from surfels.map import SurfelMap
from surfels.map_io import MapFormatError, load_map, save_map

W, H = 8, 6
OWN_ERRORS = (DatasetError, RunFolderError, ConfigError, MapFormatError, CheckpointError)


# ------------------------------------------------------------------------------ valid inputs

def _png(path: Path, img: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), img)


def _camera(folder: Path) -> None:
    (folder / "camera.json").write_text(json.dumps({"width": W, "height": H, "fx": 10.0, "fy": 10.0, "cx": 4.0,
                                                    "cy": 3.0, "depth_scale": 1000.0}))


def make_tum(folder: Path) -> None:
    rng = np.random.default_rng(0)
    rgb, depth, gt = ["# rgb"], ["# depth"], ["# ground truth"]
    for i in range(2):
        t = 1.0 + i / 30
        _png(folder / "rgb" / f"{t:.6f}.png", rng.integers(0, 255, (H, W, 3), dtype=np.uint8))
        _png(folder / "depth" / f"{t:.6f}.png", rng.integers(500, 3000, (H, W), dtype=np.uint16))
        rgb.append(f"{t:.6f} rgb/{t:.6f}.png")
        depth.append(f"{t:.6f} depth/{t:.6f}.png")
        gt.append(f"{t:.6f} 0.1 0.2 0.3 0 0 0 1")
    (folder / "rgb.txt").write_text("\n".join(rgb) + "\n")
    (folder / "depth.txt").write_text("\n".join(depth) + "\n")
    (folder / "groundtruth.txt").write_text("\n".join(gt) + "\n")
    _camera(folder)


def make_plain(folder: Path) -> None:
    rng = np.random.default_rng(1)
    poses = []
    for i in range(2):
        ext = "jpg" if i else "png"
        _png(folder / "color" / f"{i:06d}.{ext}", rng.integers(0, 255, (H, W, 3), dtype=np.uint8))
        _png(folder / "depth" / f"{i:06d}.png", rng.integers(500, 3000, (H, W), dtype=np.uint16))
        poses.append(" ".join(str(v) for v in np.eye(4)[:3].reshape(-1)))
    (folder / "poses.txt").write_text("\n".join(poses) + "\n")
    _camera(folder)


def read_dataset(folder: Path) -> None:
    ds = open_dataset(str(folder))
    intr = ds.intrinsics
    vals = np.array([intr.fx, intr.fy, intr.cx, intr.cy, ds.depth_scale], dtype=np.float64)
    _sane(vals, folder / "camera.json", "intrinsics")
    for i in range(len(ds)):
        f = ds[i]
        _sane(f.depth, folder, "depth")
        if f.gt_pose is not None:
            _sane(f.gt_pose, folder, "ground-truth pose")
    _sane(ds.timestamps, folder, "timestamps")


def make_map(folder: Path) -> None:
    m = SurfelMap(4)
    n = 5
    g = torch.Generator().manual_seed(0)
    m.append(position=torch.rand(n, 3, generator=g), normal=torch.nn.functional.normalize(torch.rand(n, 3, generator=g), dim=1),
             color=torch.rand(n, 3, generator=g), radius=torch.full((n,), 0.01), confidence=torch.ones(n),
             t0=torch.zeros(n, dtype=torch.int32), t=torch.zeros(n, dtype=torch.int32))
    m.add_channel("semantic_class", None, torch.int32, -1)
    save_map(m, folder / "map.surfels")
    (folder / "summary.json").write_text(json.dumps({"status": "complete", "frames": 2}))


def read_map(folder: Path) -> None:
    m = RunFolder(folder).load_map()
    _sane(m.position.numpy(), folder / "map.surfels", "positions")


def make_run(folder: Path) -> None:
    (folder / "summary.json").write_text(json.dumps({"status": "complete", "frames": 2, "surfels": 5}))
    (folder / "trajectory.txt").write_text("1.0 0 0 0 0 0 0 1\n1.1 0.1 0 0 0 0 0 1\n")
    obj = {"id": 1, "class_name": "cup", "class_id": 41, "score": 0.9, "n_surfels": 10, "center": [0, 0, 1],
           "aabb_min": [-0.1, -0.1, 0.9], "aabb_max": [0.1, 0.1, 1.1],
           "obb": {"center": [0, 0, 1], "extent": [0.2, 0.2, 0.2], "rotation": np.eye(3).tolist()}}
    (folder / "objects.json").write_text(json.dumps({"objects": [obj]}))
    box = {"x_left": 1.0, "y_top": 2.0, "width": 3.0, "height": 4.0, "class_name": "cup", "class_id": 41, "score": 0.8}
    (folder / "detections.jsonl").write_text(
        json.dumps({"frame": 0, "timestamp": 1.0, "raw": [box], "fused": [{**box, "target_id": 1}]}) + "\n")


def read_run(folder: Path) -> None:
    r = RunFolder(folder)
    r.summary()
    _, poses = r.trajectory()
    _sane(poses, folder / "trajectory.txt", "poses")
    for o in r.objects():
        _sane(np.concatenate([o.center, o.aabb_min, o.aabb_max]), folder / "objects.json", "object boxes")
    r.detections()


def make_config(folder: Path) -> None:
    (folder / "run.yaml").write_text("slam:\n  tracking:\n    icp_weight: 10.0\ndetection:\n  every_n: 4\n"
                                     "dataset:\n  stride: 1\n")


def read_config(folder: Path) -> None:
    cfg = load_run_config([folder / "run.yaml"])
    _sane(cfg.slam.tracking.icp_weight, folder / "run.yaml", "slam.tracking.icp_weight")


def make_replay(folder: Path) -> None:
    box = {"x_left": 1.0, "y_top": 2.0, "width": 3.0, "height": 4.0, "class_name": "cup", "score": 0.8}
    (folder / "dets.jsonl").write_text(json.dumps({"frame": 0, "timestamp": 1.0, "detections": [box]}) + "\n"
                                       + json.dumps({"frame": 1, "detections": [{"box": [0, 0, 2, 2], "class_id": 3}]}) + "\n")


def read_replay(folder: Path) -> None:
    from objectfusion.run.detector_choice import replay_detector

    det = replay_detector(folder / "dets.jsonl")
    for i in (0, 1):
        for d in det.detect(np.zeros((H, W, 3), np.uint8), frame_index=i, timestamp=None):
            _sane(np.array([d.x_left, d.y_top, d.width, d.height, d.score]), folder / "dets.jsonl", "boxes")


def make_checkpoint(folder: Path) -> None:
    make_map(folder)
    m = load_map(folder / "map.surfels")
    write_checkpoint(folder, 3, {"dataset": {}, "config": {}}, {"a": np.arange(3.0), "b": {"c": [1, 2]}}, m)


def read_ckpt(folder: Path) -> None:
    read_checkpoint(folder / "checkpoints" / "000003")


@dataclass
class Target:
    name: str
    make: Callable[[Path], None]
    read: Callable[[Path], None]
    files: tuple[str, ...]


TARGETS = [
    Target("tum", make_tum, read_dataset, ("rgb.txt", "depth.txt", "groundtruth.txt", "camera.json",
                                          "rgb/1.000000.png", "depth/1.000000.png")),
    Target("plain", make_plain, read_dataset, ("camera.json", "poses.txt", "color/000000.png", "color/000001.jpg",
                                              "depth/000001.png")),
    Target("map", make_map, read_map, ("map.surfels",)),
    Target("run", make_run, read_run, ("summary.json", "trajectory.txt", "objects.json", "detections.jsonl")),
    Target("config", make_config, read_config, ("run.yaml",)),
    Target("replay", make_replay, read_replay, ("dets.jsonl",)),
    Target("checkpoint", make_checkpoint, read_ckpt, ("checkpoints/000003/manifest.json", "checkpoints/000003/state.json",
                                                      "checkpoints/000003/state.npz", "checkpoints/000003/map.surfels")),
]


class InsaneOutput(AssertionError):
    """A reader accepted damaged input and returned non-finite values."""


def _sane(values, where, what) -> None:
    a = np.asarray(values, dtype=np.float64)
    if not np.isfinite(a).all():
        raise InsaneOutput(f"{where}: reader returned non-finite {what}")


# ------------------------------------------------------------------------------ mutations

_NUMBER = re.compile(rb"-?\d+(\.\d+)?(e-?\d+)?")


def _mut_empty(data, rng, path):
    return b""


def _mut_truncate(data, rng, path):
    return data[: int(rng.integers(0, max(1, len(data))))]


def _mut_random(data, rng, path):
    return rng.integers(0, 256, int(rng.integers(1, 256)), dtype=np.uint8).tobytes()


def _mut_flip(data, rng, path):
    if not data:
        return b"\x00"
    b = bytearray(data)
    for _ in range(int(rng.integers(1, 8))):
        b[int(rng.integers(0, len(b)))] ^= int(rng.integers(1, 256))
    return bytes(b)


def _mut_non_utf8(data, rng, path):
    at = int(rng.integers(0, len(data) + 1))
    return data[:at] + bytes([0xFF, 0xFE, 0x80, 0xC3]) + data[at:]


def _mut_nan(data, rng, path):
    nums = list(_NUMBER.finditer(data))
    if not nums:
        return data + b" nan"
    m = nums[int(rng.integers(0, len(nums)))]
    bad = [b"nan", b"inf", b"-inf", b"1e999", b"NaN", b"Infinity", b".nan", b".inf"][int(rng.integers(0, 8))]
    return data[: m.start()] + bad + data[m.end():]


def _mut_json_type(data, rng, path):
    try:
        doc = json.loads(data.decode())
    except (UnicodeDecodeError, ValueError):
        return _mut_flip(data, rng, path)
    replacement = [None, "x", [], {}, -1, 1e308, [1, 2], True, float("nan")][int(rng.integers(0, 9))]

    def walk(node, depth=0):
        if isinstance(node, dict) and node and (depth == 0 or rng.random() < 0.7):
            k = list(node)[int(rng.integers(0, len(node)))]
            if rng.random() < 0.5 or not isinstance(node[k], (dict, list)):
                node[k] = replacement
            else:
                walk(node[k], depth + 1)
        elif isinstance(node, list) and node:
            i = int(rng.integers(0, len(node)))
            if rng.random() < 0.5 or not isinstance(node[i], (dict, list)):
                node[i] = replacement
            else:
                walk(node[i], depth + 1)
        return node

    return json.dumps(walk(doc)).encode()


def _mut_image(data, rng, path):
    shapes = [(1, 1), (H, W, 3), (H, W), (H + 2, W), (H, W, 4)]
    dtypes = [np.uint8, np.uint16, np.float32]
    shape = shapes[int(rng.integers(0, len(shapes)))]
    dtype = dtypes[int(rng.integers(0, len(dtypes)))]
    img = (rng.random(shape) * 1000).astype(dtype)
    ext = ".tiff" if dtype == np.float32 else ".png"
    ok, buf = cv2.imencode(ext, img)
    return buf.tobytes() if ok else b""


def _mut_jsonl_line(data, rng, path):
    lines = data.split(b"\n")
    i = int(rng.integers(0, len(lines)))
    lines[i] = [b"{", b"[]", b"null", b'{"frame": "x"}', b'{"frame": 0, "detections": 5}', b"\xff"][int(rng.integers(0, 6))]
    return b"\n".join(lines)


def _mut_npz_arrays(data, rng, path):
    """A well-formed archive whose arrays are wrong: another dtype, shape, NaN/inf, or one missing."""
    import io
    import zipfile

    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (ValueError, OSError, zipfile.BadZipFile, EOFError):
        return _mut_flip(data, rng, path)
    names = [k for k in arrays if arrays[k].dtype.kind in "fiub"] or list(arrays)
    k = names[int(rng.integers(0, len(names)))]
    a = arrays[k]
    how = int(rng.integers(0, 4))
    if how == 0:
        arrays[k] = a.astype(np.float64 if a.dtype != np.float64 else np.int16)
    elif how == 1:
        arrays[k] = a.reshape(-1)[: max(0, a.size - 1)]
    elif how == 2 and a.dtype.kind == "f" and a.size:
        b = a.copy()
        b.reshape(-1)[int(rng.integers(0, b.size))] = [np.nan, np.inf, -np.inf][int(rng.integers(0, 3))]
        arrays[k] = b
    else:
        del arrays[k]
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


BYTE_MUTATIONS = [_mut_empty, _mut_truncate, _mut_random, _mut_flip, _mut_non_utf8, _mut_nan, _mut_json_type,
                  _mut_image, _mut_jsonl_line, _mut_npz_arrays]
PATH_MUTATIONS = ["directory", "symlink_loop", "missing"]


@dataclass
class CaseResult:
    target: str
    file: str
    mutation: str
    outcome: str  # "accepted", "own_error", "unnamed_error", "traceback"
    detail: str = ""


def _names(message: str, folder: Path, rel: str) -> bool:
    p = Path(rel)
    return p.name in message or str(folder) in message or p.parent.name in message and p.parent.name != ""


def run_case(target: Target, workdir: Path, rel: str, mutation, rng: np.random.Generator) -> CaseResult:
    folder = workdir
    folder.mkdir(parents=True, exist_ok=True)
    target.make(folder)
    path = folder / rel
    name = mutation if isinstance(mutation, str) else mutation.__name__[5:]
    if mutation == "directory":
        path.unlink()
        path.mkdir()
    elif mutation == "symlink_loop":
        path.unlink()
        os.symlink(path.name, path)  # points at itself
    elif mutation == "missing":
        path.unlink()
    else:
        path.write_bytes(mutation(path.read_bytes(), rng, path))
    try:
        target.read(folder)
    except OWN_ERRORS as exc:
        msg = str(exc)
        ok = _names(msg, folder, rel)
        return CaseResult(target.name, rel, name, "own_error" if ok else "unnamed_error", msg[:300])
    except InsaneOutput as exc:
        return CaseResult(target.name, rel, name, "traceback", f"InsaneOutput: {exc}")
    except Exception:  # noqa: BLE001 - the point: anything else is a traceback
        return CaseResult(target.name, rel, name, "traceback", traceback.format_exc()[-1500:])
    return CaseResult(target.name, rel, name, "accepted")


def cases(n: int, seed: int):
    """``n`` (target, file, mutation, rng, k) cases over every target, file and mutation (cycled)."""
    rng = np.random.default_rng(seed)
    plan = []
    for t in TARGETS:
        for f in t.files:
            for m in BYTE_MUTATIONS + PATH_MUTATIONS:
                plan.append((t, f, m))
    # every target in a short prefix: interleave the targets, each one's cases shuffled
    by_target = [[c for c in plan if c[0] is t] for t in TARGETS]
    for group in by_target:
        rng.shuffle(group)
    mixed = [g[i % len(g)] for i in range(max(len(g) for g in by_target)) for g in by_target]
    for k in range(n):
        t, f, m = mixed[k % len(mixed)]
        yield t, f, m, np.random.default_rng([seed, k]), k
