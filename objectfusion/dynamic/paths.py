"""Paths of detected dynamic targets (people, pets, ...): per-frame 3D positions, world frame.

A dynamic target's pixels never enter the static map (they are masked), so its 3D position cannot
come from labelled surfels as a static object's does. It comes from the detection frame's depth:
the median of the object's pixels inside its box (at the depth the class-prior mask finds for it)
back-projected and moved to the world with the frame's pose.

One moving object is one path even when the target map splits it into several targets (a missed
detection or a box that jumps drops the target; the next detection starts another): a detection
whose target has no path yet joins the nearest path of its class that was seen within
``track_gap_s`` and whose last position lies within ``track_gate_m + track_speed_mps * dt``; each
path takes at most one detection per frame (two people stay two paths). A target that already
joined a path stays with it.
"""

from __future__ import annotations

import numpy as np

from surfels.camera import Intrinsics
from objectfusion.dynamic.class_prior import ClassPriorConfig, box_pixels, object_depth


def box_position(box, depth: np.ndarray, T_wc: np.ndarray, intrinsics: Intrinsics, config: ClassPriorConfig) -> np.ndarray | None:
    """World-frame (3,) position of the object in ``box`` (pixels of ``depth``), or None without depth.

    The median of the box's pixels within ``object_window_m`` of the object's depth
    (:func:`objectfusion.dynamic.class_prior.object_depth`: the depth mode the box contains, not
    an occluder in front nor the wall behind), back-projected and moved to the world.
    """
    x0, y0, x1, y1 = box_pixels(box, depth.shape)
    if x1 <= x0 or y1 <= y0:
        return None
    z_obj = object_depth(depth, x0, y0, x1, y1, config)
    if z_obj is None:
        return None
    win = depth[y0:y1, x0:x1]
    v, u = np.nonzero((win > 0) & (np.abs(win - z_obj) <= config.object_window_m))
    if v.size == 0:
        return None
    z = win[v, u].astype(np.float64)
    u, v = u + x0, v + y0
    p = np.stack([(u - intrinsics.cx) / intrinsics.fx * z, (v - intrinsics.cy) / intrinsics.fy * z, z], 1)
    c = np.median(p, axis=0)
    return np.asarray(T_wc[:3, :3] @ c + T_wc[:3, 3])


def _drop_nested_duplicates(found: list, overlap: float) -> list:
    """(box, position) pairs without the boxes that lie mostly inside a higher-scored box of the
    same class in the same frame (a detector's second box on one person's head or torso): at
    least ``overlap`` of the smaller box's area inside the other. 0 keeps every box."""
    if overlap <= 0 or len(found) < 2:
        return found
    order = sorted(range(len(found)), key=lambda k: -float(found[k][0].score))
    kept: list[int] = []
    for k in order:
        b = found[k][0]
        dup = False
        for j in kept:
            a = found[j][0]
            if a.label != b.label:
                continue
            iw = min(a.x_left + a.width, b.x_left + b.width) - max(a.x_left, b.x_left)
            ih = min(a.y_top + a.height, b.y_top + b.height) - max(a.y_top, b.y_top)
            small = min(a.width * a.height, b.width * b.height)
            if iw > 0 and ih > 0 and small > 0 and iw * ih >= overlap * small:
                dup = True
                break
        if not dup:
            kept.append(k)
    return [found[k] for k in sorted(kept)]


class DynamicTracks:
    """The dynamic-class objects seen so far and their paths (see the module docstring).

    A path's id is the target id of its first detection; ``target_ids`` lists every target that
    joined it.
    """

    def __init__(self, config: ClassPriorConfig) -> None:
        self.config = config
        self._paths: dict[int, list[tuple[float, int, list[float]]]] = {}  # path id -> (t, frame, xyz)
        self._class: dict[int, tuple[str, int, float]] = {}  # path id -> (name, class id, last score)
        self._alias: dict[int, int] = {}  # target id -> path id

    def is_dynamic(self, box) -> bool:
        return self.config.enabled and box.label in set(self.config.classes)

    def _join(self, target_id: int, label: str, p: np.ndarray, timestamp: float, taken: set[int]) -> int:
        """The path a detection of target ``target_id`` at world position ``p`` belongs to."""
        cfg = self.config
        if target_id in self._alias and self._alias[target_id] not in taken:
            return self._alias[target_id]
        best, best_d = None, np.inf
        for pid, path in self._paths.items():
            if pid in taken or self._class[pid][0] != label:
                continue
            t_last, _, q = path[-1]
            dt = max(0.0, timestamp - t_last)
            if dt > cfg.track_gap_s:
                continue
            d = float(np.linalg.norm(np.asarray(q) - p))
            if d <= cfg.track_gate_m + cfg.track_speed_mps * dt and d < best_d:
                best, best_d = pid, d
        pid = target_id if best is None else best
        if best is None and pid in self._paths:  # the id names another path already (its own target's)
            pid = min(-1, min(self._paths) - 1) if target_id < 0 else max(self._paths) + 1
        if target_id >= 0:
            self._alias[target_id] = pid
        return pid

    def update(self, boxes, depth: np.ndarray, T_wc: np.ndarray, intrinsics: Intrinsics, frame: int,
               timestamp: float) -> list[dict]:
        """Record the dynamic boxes of a detection frame; returns their per-frame records
        (target_id, path_id or None, class_name, class_id, score, box [x_left, y_top, width, height],
        position_w or None)."""
        out = []
        found = []
        for b in boxes:
            if not self.is_dynamic(b) or not b.in_view:
                continue
            p = box_position(b, depth, T_wc, intrinsics, self.config)
            found.append((b, p))
        found = _drop_nested_duplicates(found, self.config.duplicate_overlap)
        # Detections whose target already has a path first, then the others nearest-first to the
        # paths (a greedy one-to-one association).
        found.sort(key=lambda bp: (int(bp[0].target_id) not in self._alias, -float(bp[0].score)))
        taken: set[int] = set()
        for b, p in found:
            rec = {"target_id": int(b.target_id), "path_id": None, "class_name": b.label, "class_id": int(b.class_id),
                   "score": float(b.score), "box": [float(b.x_left), float(b.y_top), float(b.width), float(b.height)],
                   "position_w": None if p is None else [float(x) for x in p]}
            if p is not None and b.target_id >= 0:
                pid = self._join(int(b.target_id), b.label, p, float(timestamp), taken)
                taken.add(pid)
                self._paths.setdefault(pid, []).append((float(timestamp), int(frame), rec["position_w"]))
                self._class[pid] = (b.label, int(b.class_id), float(b.score))
                rec["path_id"] = int(pid)
            out.append(rec)
        return out

    def state_dict(self) -> dict:
        """The paths, classes and target-to-path map so far, JSON-safe (checkpoints)."""
        return {"paths": [[pid, [[t, f, list(p)] for t, f, p in path]] for pid, path in sorted(self._paths.items())],
                "classes": [[pid, list(c)] for pid, c in sorted(self._class.items())],
                "aliases": [[tid, pid] for tid, pid in sorted(self._alias.items())]}

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict`."""
        self._paths = {int(pid): [(float(t), int(f), [float(x) for x in p]) for t, f, p in path]
                       for pid, path in state["paths"]}
        self._class = {int(pid): (str(c[0]), int(c[1]), float(c[2])) for pid, c in state["classes"]}
        # a checkpoint from before paths joined targets: every path is its own target's
        self._alias = {int(t): int(p) for t, p in state.get("aliases", [[pid, pid] for pid in self._paths])}

    def records(self) -> list[dict]:
        """objects.json entries of the dynamic objects: ``dynamic: true``, their ``path``
        ([timestamp, frame, x, y, z] per detection, world metres), ``target_ids`` (the targets that
        joined it); ``center`` is the last position. Paths of fewer than ``min_path_detections``
        detections are left out (a single box is more often a false detection than a visit)."""
        out = []
        for pid, path in sorted(self._paths.items()):
            if len(path) < self.config.min_path_detections:
                continue
            name, cid, score = self._class[pid]
            tids = sorted(t for t, p in self._alias.items() if p == pid)
            out.append({"id": pid, "class_name": name, "class_id": cid, "score": score, "n_surfels": 0, "dynamic": True,
                        "target_ids": tids, "center": path[-1][2], "path": [[t, f, *p] for t, f, p in path]})
        return out
