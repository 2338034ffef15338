"""A small labelled surfel scene with known answers: two boxes standing on a floor.

Used by the export and viewer tests, the viewer benchmark, and to try the viewer without a run.
World frame: z up, floor at z = 0, metres. Cameras follow the project convention (T_wc, OpenCV
axes: x right, y down, z forward).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from detection.vocabulary import class_id as coco_class_id
from objectfusion.run_folder.read import ObjectRecord, OrientedBox, SurfelArrays, object_name
from surfels.camera import Intrinsics, project, transform_points


@dataclass(frozen=True)
class DemoBox:
    """An axis-aligned box standing on the floor: centre (x, y) m, size (sx, sy, sz) m."""

    object_id: int
    class_name: str
    center_xy: tuple[float, float]
    size: tuple[float, float, float]
    rgb: tuple[float, float, float]


DEMO_BOXES = (
    DemoBox(1, "suitcase", (0.0, 0.0), (0.4, 0.3, 0.5), (0.85, 0.2, 0.15)),
    DemoBox(2, "cup", (0.55, 0.35), (0.12, 0.12, 0.15), (0.15, 0.35, 0.85)),
)


def _grid(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.stack(np.meshgrid(a, b, indexing="ij"), -1).reshape(-1, 2)


def _axis(lo: float, hi: float, spacing: float) -> np.ndarray:
    n = max(2, int(round((hi - lo) / spacing)) + 1)
    return np.linspace(lo, hi, n)


def _box_faces(box: DemoBox, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points and outward normals on the top and the four sides of a box (not its bottom)."""
    cx, cy = box.center_xy
    sx, sy, sz = box.size
    x0, x1, y0, y1 = cx - sx / 2, cx + sx / 2, cy - sy / 2, cy + sy / 2
    pts, nrm = [], []
    top = _grid(_axis(x0, x1, spacing), _axis(y0, y1, spacing))
    pts.append(np.column_stack([top, np.full(len(top), sz)]))
    nrm.append(np.tile([0.0, 0.0, 1.0], (len(top), 1)))
    zs = _axis(0.0, sz, spacing)[:-1]  # the top edge belongs to the top face
    for x, sign in ((x0, -1.0), (x1, 1.0)):
        g = _grid(_axis(y0, y1, spacing), zs)
        pts.append(np.column_stack([np.full(len(g), x), g]))
        nrm.append(np.tile([sign, 0.0, 0.0], (len(g), 1)))
    for y, sign in ((y0, -1.0), (y1, 1.0)):
        g = _grid(_axis(x0, x1, spacing), zs)
        pts.append(np.column_stack([g[:, 0], np.full(len(g), y), g[:, 1]]))
        nrm.append(np.tile([0.0, sign, 0.0], (len(g), 1)))
    return np.concatenate(pts), np.concatenate(nrm)


def demo_surfels(spacing: float = 0.02, floor_half_size: float = 1.0, noise_m: float = 0.0,
                 seed: int = 0, labelled: bool = True) -> tuple[SurfelArrays, list[ObjectRecord]]:
    """Surfels every ``spacing`` m on a square floor and on two boxes, with their object records.

    Floor surfels: class -1, instance 0. Box surfels: the box's COCO class and id (``DEMO_BOXES``).
    ``noise_m`` adds Gaussian position noise (metres). ``labelled=False`` gives a geometry-only map.
    """
    rng = np.random.default_rng(seed)
    floor = _grid(_axis(-floor_half_size, floor_half_size, spacing), _axis(-floor_half_size, floor_half_size, spacing))
    inside_any = np.zeros(len(floor), dtype=bool)
    for b in DEMO_BOXES:
        half = np.array(b.size[:2]) / 2
        inside_any |= np.all(np.abs(floor - np.array(b.center_xy)) < half, axis=1)
    floor = floor[~inside_any]
    checker = ((np.floor(floor[:, 0] / 0.25) + np.floor(floor[:, 1] / 0.25)) % 2)[:, None]
    pos = [np.column_stack([floor, np.zeros(len(floor))])]
    nrm = [np.tile([0.0, 0.0, 1.0], (len(floor), 1))]
    col = [0.55 + 0.2 * checker * np.ones((1, 3))]
    cls = [np.full(len(floor), -1)]
    inst = [np.zeros(len(floor))]
    records = []
    for b in DEMO_BOXES:
        p, n = _box_faces(b, spacing)
        cid = coco_class_id(b.class_name)
        pos.append(p)
        nrm.append(n)
        col.append(np.tile(b.rgb, (len(p), 1)))
        cls.append(np.full(len(p), cid))
        inst.append(np.full(len(p), b.object_id))
        cx, cy = b.center_xy
        center = np.array([cx, cy, b.size[2] / 2])
        extent = np.array(b.size, dtype=np.float64)
        records.append(ObjectRecord(b.object_id, b.class_name, cid, 0.9, len(p), center,
                                    center - extent / 2, center + extent / 2,
                                    OrientedBox(center, extent, np.eye(3))))
    position = np.concatenate(pos)
    if noise_m > 0:
        position = position + rng.normal(0.0, noise_m, position.shape)
    n = len(position)
    surfels = SurfelArrays(
        position=position.astype(np.float32),
        normal=np.concatenate(nrm).astype(np.float32),
        color=np.clip(np.concatenate(col), 0, 1).astype(np.float32),
        radius=np.full(n, 0.75 * spacing, np.float32),
        confidence=rng.uniform(1.0, 20.0, n).astype(np.float32),
        semantic_class=np.concatenate(cls).astype(np.int32) if labelled else None,
        semantic_instance=np.concatenate(inst).astype(np.int32) if labelled else None,
    )
    return surfels, records


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """T_wc of a camera at ``eye`` looking at ``target`` (OpenCV axes: z forward, y down)."""
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, up)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = eye
    return T


def demo_trajectory(n_frames: int = 12, radius: float = 1.6, height: float = 1.0) -> np.ndarray:
    """(n, 4, 4) T_wc on a half circle around the scene, looking at its centre."""
    angles = np.linspace(-0.5 * np.pi, 0.5 * np.pi, n_frames)
    target = np.array([0.1, 0.1, 0.2])
    return np.stack([look_at(np.array([radius * np.cos(a), radius * np.sin(a), height]), target) for a in angles])


DEMO_INTRINSICS = Intrinsics(width=160, height=120, fx=120.0, fy=120.0, cx=79.5, cy=59.5)


def splat(surfels: SurfelArrays, T_wc: np.ndarray, intr: Intrinsics) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest-surfel image of the map from a camera: (index (H, W) int64, -1 = none, u (N,), v (N,)).

    One pixel per surfel, nearest wins (painter's order): enough for demo pictures, not a renderer.
    """
    pc = transform_points(np.linalg.inv(T_wc), surfels.position.astype(np.float64))
    u, v, z = project(pc, intr)
    ok = np.isfinite(u) & (z > 0)
    ui, vi = np.floor(u[ok]).astype(np.int64), np.floor(v[ok]).astype(np.int64)
    inside = (ui >= 0) & (ui < intr.width) & (vi >= 0) & (vi < intr.height)
    rows = np.nonzero(ok)[0][inside]
    ui, vi, zi = ui[inside], vi[inside], z[rows]
    order = np.argsort(-zi)  # far first, so near surfels overwrite them
    index = np.full((intr.height, intr.width), -1, dtype=np.int64)
    index[vi[order], ui[order]] = rows[order]
    return index, u, v


def write_demo_run(run_dir: str | Path, n_frames: int = 12, spacing: float = 0.02, labelled: bool = True,
                   write_map=None) -> tuple[SurfelArrays, list[ObjectRecord]]:
    """Write a complete run folder of the demo scene (the run-folder contract of objectfusion.run_folder.layout).

    ``write_map(path, surfels)`` writes map.surfels; by default ``surfels.map_io.save_map`` of a
    SurfelMap built from the arrays.
    """
    import cv2

    from surfels.trajectory import write_tum_trajectory

    run = Path(run_dir)
    run.mkdir(parents=True, exist_ok=True)
    surfels, objects = demo_surfels(spacing=spacing, labelled=labelled)
    poses = demo_trajectory(n_frames)
    stamps = 1000.0 + np.arange(n_frames) / 30.0
    write_tum_trajectory(run / "trajectory.txt", stamps, poses)
    (write_map or save_map_file)(run / "map.surfels", surfels)
    (run / "summary.json").write_text(json.dumps({"frames": n_frames, "fps": 30.0, "surfels": len(surfels),
                                                  "width": DEMO_INTRINSICS.width, "height": DEMO_INTRINSICS.height}))
    (run / "config.yaml").write_text("# demo run\n")
    if labelled:
        (run / "objects.json").write_text(json.dumps({"objects": [o.to_dict() for o in objects]}, indent=2))
    (run / "thumbnails").mkdir(exist_ok=True)
    for strategy in ("global", "active"):
        (run / "segmentation" / strategy).mkdir(parents=True, exist_ok=True)
    rgb8 = np.clip(surfels.color * 255, 0, 255).astype(np.uint8)
    palette = (np.random.default_rng(7).uniform(60, 255, (81, 3))).astype(np.uint8)
    with open(run / "detections.jsonl", "w") as fh:
        for i, T in enumerate(poses):
            index, u, v = splat(surfels, T, DEMO_INTRINSICS)
            hit = index >= 0
            image = np.zeros((DEMO_INTRINSICS.height, DEMO_INTRINSICS.width, 3), np.uint8)
            image[hit] = rgb8[index[hit]]
            if i % 3 == 0:
                cv2.imwrite(str(run / "thumbnails" / f"{i:06d}.jpg"), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
            fused = []
            if labelled:
                mask = np.zeros(index.shape, np.uint8)
                mask[hit] = (surfels.semantic_class[index[hit]] + 1).astype(np.uint8)
                for strategy in ("global", "active"):
                    cv2.imwrite(str(run / "segmentation" / strategy / f"{i:06d}.png"), mask)
                    cv2.imwrite(str(run / "segmentation" / strategy / f"{i:06d}_color.png"),
                                cv2.cvtColor(np.where(mask[..., None] > 0, palette[mask], 0).astype(np.uint8),
                                             cv2.COLOR_RGB2BGR))
                for o in objects:
                    px = np.isin(index, np.nonzero(surfels.semantic_instance == o.id)[0]) & hit
                    if px.sum() < 4:
                        continue
                    ys, xs = np.nonzero(px)
                    fused.append({"x_left": float(xs.min()), "y_top": float(ys.min()),
                                  "width": float(xs.max() - xs.min() + 1), "height": float(ys.max() - ys.min() + 1),
                                  "class_name": o.class_name, "class_id": o.class_id, "score": o.score,
                                  "target_id": o.id})
            raw = [{k: b[k] for k in b if k != "target_id"} for b in fused]
            fh.write(json.dumps({"frame": i, "timestamp": float(stamps[i]), "raw": raw, "fused": fused}) + "\n")
    return surfels, objects


def to_surfel_map(surfels: SurfelArrays):
    """A ``surfels.map.SurfelMap`` holding the arrays (semantic channels when labelled)."""
    import torch

    from objectfusion.run_folder.layout import SEMANTIC_CLASS_CHANNEL, SEMANTIC_INSTANCE_CHANNEL
    from surfels.map import SurfelMap

    m = SurfelMap(capacity=max(1, len(surfels)))
    channels = {}
    if surfels.labelled:
        m.add_channel(SEMANTIC_CLASS_CHANNEL, None, torch.int32, -1)
        m.add_channel(SEMANTIC_INSTANCE_CHANNEL, None, torch.int32, 0)
        channels = {SEMANTIC_CLASS_CHANNEL: torch.from_numpy(surfels.semantic_class),
                    SEMANTIC_INSTANCE_CHANNEL: torch.from_numpy(surfels.semantic_instance)}
    m.append(torch.from_numpy(surfels.position), torch.from_numpy(surfels.normal), torch.from_numpy(surfels.color),
             torch.from_numpy(surfels.radius), torch.from_numpy(surfels.confidence), 0, **channels)
    return m


def save_map_file(path: Path, surfels: SurfelArrays) -> None:
    """map.surfels through ``surfels.map_io.save_map``."""
    from surfels.map_io import save_map

    save_map(to_surfel_map(surfels), path)


__all__ = ["DEMO_BOXES", "DemoBox", "demo_surfels", "demo_trajectory", "write_demo_run", "to_surfel_map",
           "look_at", "object_name", "splat"]
