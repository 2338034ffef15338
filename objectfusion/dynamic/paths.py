"""Paths of detected dynamic targets (people, pets, ...): per-frame 3D positions, world frame.

A dynamic target's pixels never enter the static map (they are masked), so its 3D position cannot
come from labelled surfels as a static object's does. It comes from the detection frame's depth:
the median of the object's pixels inside its box (the same depth refinement as the class-prior
mask) back-projected and moved to the world with the frame's pose.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from surfels.camera import Intrinsics
from objectfusion.dynamic.class_prior import ClassPriorConfig, class_prior_mask


def box_position(box, depth: np.ndarray, T_wc: np.ndarray, intrinsics: Intrinsics, config: ClassPriorConfig) -> np.ndarray | None:
    """World-frame (3,) position of the object in ``box`` (pixels of ``depth``), or None without depth."""
    m = class_prior_mask([box], depth, config)
    if not m.any():
        return None
    v, u = np.nonzero(m)
    z = depth[v, u].astype(np.float64)
    p = np.stack([(u - intrinsics.cx) / intrinsics.fx * z, (v - intrinsics.cy) / intrinsics.fy * z, z], 1)
    c = np.median(p, axis=0)
    return np.asarray(T_wc[:3, :3] @ c + T_wc[:3, 3])


class DynamicTracks:
    """The dynamic-class targets seen so far and their paths."""

    def __init__(self, config: ClassPriorConfig) -> None:
        self.config = config
        self._paths: dict[int, list[tuple[float, int, list[float]]]] = defaultdict(list)
        self._class: dict[int, tuple[str, int, float]] = {}

    def is_dynamic(self, box) -> bool:
        return self.config.enabled and box.label in set(self.config.classes)

    def update(self, boxes, depth: np.ndarray, T_wc: np.ndarray, intrinsics: Intrinsics, frame: int,
               timestamp: float) -> list[dict]:
        """Record the dynamic boxes of a detection frame; returns their per-frame records
        (target_id, class_name, class_id, score, box [x_left, y_top, width, height], position_w or None)."""
        out = []
        for b in boxes:
            if not self.is_dynamic(b) or not b.in_view:
                continue
            p = box_position(b, depth, T_wc, intrinsics, self.config)
            rec = {"target_id": int(b.target_id), "class_name": b.label, "class_id": int(b.class_id), "score": float(b.score),
                   "box": [float(b.x_left), float(b.y_top), float(b.width), float(b.height)],
                   "position_w": None if p is None else [float(x) for x in p]}
            out.append(rec)
            if p is not None and b.target_id >= 0:
                self._paths[int(b.target_id)].append((float(timestamp), int(frame), rec["position_w"]))
                self._class[int(b.target_id)] = (b.label, int(b.class_id), float(b.score))
        return out

    def state_dict(self) -> dict:
        """The paths and classes seen so far, JSON-safe (checkpoints)."""
        return {"paths": [[tid, [[t, f, list(p)] for t, f, p in path]] for tid, path in sorted(self._paths.items())],
                "classes": [[tid, list(c)] for tid, c in sorted(self._class.items())]}

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict`."""
        self._paths = defaultdict(list, {int(tid): [(float(t), int(f), [float(x) for x in p]) for t, f, p in path]
                                         for tid, path in state["paths"]})
        self._class = {int(tid): (str(c[0]), int(c[1]), float(c[2])) for tid, c in state["classes"]}

    def records(self) -> list[dict]:
        """objects.json entries of the dynamic targets: ``dynamic: true`` and their ``path``
        ([timestamp, frame, x, y, z] per detection, world metres); ``center`` is the last position."""
        out = []
        for tid, path in sorted(self._paths.items()):
            name, cid, score = self._class[tid]
            out.append({"id": tid, "class_name": name, "class_id": cid, "score": score, "n_surfels": 0, "dynamic": True,
                        "center": path[-1][2], "path": [[t, f, *p] for t, f, p in path]})
        return out
