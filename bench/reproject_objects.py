"""Draw the 3D boxes of a run's objects.json, reprojected with the run's trajectory, into a few
frames of the dataset (a visual check that each object's box contains it).

    python bench/reproject_objects.py DATASET RUN_DIR --frames 0 80 160 240 --out docs/tum_objects.png

Each object's axis-aligned 3D box (aabb_min / aabb_max, world metres) is projected with the
frame's estimated pose (trajectory.txt, T_wc) and drawn as a wireframe with "id class"; the
class mask of the run (segmentation/global) is blended in where the frame was processed.
"""

from __future__ import annotations

import argparse
import colorsys
import json
from pathlib import Path

import cv2
import numpy as np

from objectfusion.datasets import open_dataset
from surfels.trajectory import read_tum_trajectory

EDGES = [(0, 1), (0, 2), (0, 4), (1, 3), (1, 5), (2, 3), (2, 6), (3, 7), (4, 5), (4, 6), (5, 7), (6, 7)]


def colour(i: int) -> tuple[int, int, int]:
    r, g, b = colorsys.hsv_to_rgb((i * 0.618) % 1.0, 0.9, 1.0)
    return int(255 * r), int(255 * g), int(255 * b)


def draw(rgb: np.ndarray, objects: list[dict], T_wc: np.ndarray, K) -> np.ndarray:
    img = rgb.copy()
    R, t = T_wc[:3, :3], T_wc[:3, 3]
    for o in objects:
        if "aabb_min" not in o:  # a dynamic (moving) object: a path, no fixed box
            continue
        lo, hi = np.array(o["aabb_min"]), np.array(o["aabb_max"])
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        pc = (corners - t) @ R
        if (pc[:, 2] < 0.05).any():
            continue
        uv = np.stack([K.fx * pc[:, 0] / pc[:, 2] + K.cx, K.fy * pc[:, 1] / pc[:, 2] + K.cy], 1)
        c = colour(int(o["id"]))
        for a, b in EDGES:
            cv2.line(img, tuple(int(v) for v in uv[a]), tuple(int(v) for v in uv[b]), c, 2, cv2.LINE_AA)
        top = uv[np.argmin(uv[:, 1])]
        cv2.putText(img, f"{o['id']} {o['class_name']}", (int(top[0]), max(12, int(top[1]) - 4)),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.5, c, 2, cv2.LINE_AA)
    return img


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("run")
    ap.add_argument("--frames", type=int, nargs="+", default=[0, 80, 160, 240])
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    ds = open_dataset(args.dataset)
    run = Path(args.run)
    data = json.loads((run / "objects.json").read_text())
    objects = data["objects"] if isinstance(data, dict) else data
    _, poses = read_tum_trajectory(run / "trajectory.txt")
    tiles = []
    for i in args.frames:
        f = ds[i]
        img = draw(f.color, objects, poses[i], ds.intrinsics)
        cv2.putText(img, f"frame {i}", (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 2)
        tiles.append(img)
    while len(tiles) % 2:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.concatenate(tiles[k:k + 2], axis=1) for k in range(0, len(tiles), 2)]
    grid = np.concatenate(rows, axis=0)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(args.out, cv2.cvtColor(grid, cv2.COLOR_RGB2BGR))
    print(f"{len(objects)} objects drawn into frames {args.frames} -> {args.out}")


if __name__ == "__main__":
    main()
