"""Scene layers of the viewer, each owning one branch of viser's scene tree:

- ``/map/surfels``            the surfel cloud (:class:`MapCloud`)
- ``/objects/<class>_<id>/``  box and label of each object (:class:`ObjectLayer`)
- ``/dynamic/<class>_<id>/``  path and label of each moving object (:class:`DynamicPathLayer`)
- ``/cameras/trajectory``     the camera path; ``/cameras/frame_000123`` frustums (:class:`TrajectoryLayer`)

The layers hold no GUI; the apps (``app.RunViewer``, ``live.LiveView``) wire GUI controls to them.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Optional

import numpy as np
import viser
import viser.transforms as vtf

from objectfusion.run_folder.read import ObjectRecord, SurfelArrays
from objectfusion.viewer.colors import class_colors, surfel_colors
from objectfusion.viewer.config import ViewerConfig


def wxyz_of(R: np.ndarray) -> np.ndarray:
    """viser's (w, x, y, z) quaternion of a 3x3 rotation."""
    return np.asarray(vtf.SO3.from_matrix(np.asarray(R, dtype=np.float64)).wxyz)


def display_subset(n: int, cap: int, seed: int = 0) -> Optional[np.ndarray]:
    """Sorted indices of a uniform random subset of ``cap`` out of ``n`` rows, or None when n <= cap."""
    if n <= cap:
        return None
    return np.sort(np.random.default_rng(seed).choice(n, size=cap, replace=False))


@dataclass
class CloudState:
    """What the cloud shows: surfels in the map, surfels drawn, and whether a subset is drawn."""

    total: int = 0
    shown: int = 0

    @property
    def downsampled(self) -> bool:
        return self.shown < self.total

    def note(self) -> str:
        """One line for the GUI saying how much of the map is drawn."""
        if self.total == 0:
            return "Map: no surfels yet."
        if self.downsampled:
            return (f"**Downsampled for display:** {self.shown:,} of {self.total:,} surfels drawn "
                    f"({100.0 * self.shown / self.total:.0f}%, uniform random subset). Export writes all of them.")
        return f"Map: all {self.total:,} surfels drawn."


class MapCloud:
    """The surfel cloud at ``/map/surfels``: colour mode, point size, hidden objects, display cap."""

    name = "/map/surfels"

    def __init__(self, server: viser.ViserServer, config: ViewerConfig) -> None:
        self.server = server
        self.config = config
        self.mode = config.color_mode
        self.point_size = config.point_size if config.point_size > 0 else 0.01
        self._auto_point_size = config.point_size <= 0  # sized from the first surfels shown
        self.hidden_instances: set[int] = set()
        self.state = CloudState()
        self._surfels: Optional[SurfelArrays] = None
        self._shown: Optional[SurfelArrays] = None
        self._handle = None
        self._origin = np.zeros(3)
        self._lock = threading.Lock()

    @property
    def surfels(self) -> Optional[SurfelArrays]:
        return self._surfels

    def set_surfels(self, surfels: SurfelArrays) -> CloudState:
        """Show ``surfels`` (a uniform subset of at most ``max_display_points`` of them)."""
        with self._lock:
            self._surfels = surfels
            if self._auto_point_size and len(surfels):
                self.point_size = self.point_size_for(surfels)
                self._auto_point_size = False
            idx = display_subset(len(surfels), self.config.max_display_points)
            self._shown = surfels if idx is None else surfels.subset(idx)
            self.state = CloudState(total=len(surfels), shown=len(self._shown))
            # float16 positions: shift the cloud so its values are small (precision is relative).
            if len(surfels):
                self._origin = np.round(np.median(self._shown.position[:: max(1, len(self._shown) // 10000)], 0), 2)
            self._send()
            return self.state

    def point_size_for(self, surfels: SurfelArrays) -> float:
        """``config.point_size``, or when that is <= 0, the surfel diameter (2 x median radius) in [1, 50] mm."""
        if self.config.point_size > 0:
            return float(self.config.point_size)
        r = surfels.radius[surfels.radius > 0] if len(surfels) else np.zeros(0)
        size = 2.0 * float(np.median(r)) if r.size else 0.01
        return float(np.clip(round(size, 3), 0.001, 0.05))

    def set_mode(self, mode: str) -> None:
        with self._lock:
            self.mode = mode
            self._send(colors_only=True)

    def set_point_size(self, size: float) -> None:
        self.point_size = float(size)
        if self._handle is not None:
            self._handle.point_size = self.point_size

    def set_hidden_instances(self, hidden: set[int]) -> None:
        with self._lock:
            self.hidden_instances = set(hidden)
            self._send()

    def _visible(self) -> Optional[np.ndarray]:
        s = self._shown
        if not self.hidden_instances or s is None or not s.labelled:
            return None
        return ~np.isin(s.semantic_instance, np.fromiter(self.hidden_instances, dtype=np.int64))

    def _send(self, colors_only: bool = False) -> None:
        s = self._shown
        if s is None:
            return
        keep = self._visible()
        if keep is not None:
            s = s.subset(keep)
        colors = surfel_colors(s, self.mode)
        if colors_only and self._handle is not None and len(colors) == len(self._handle.colors):
            self._handle.colors = colors
            return
        points = (s.position - self._origin).astype(np.float32)
        self._handle = self.server.scene.add_point_cloud(
            self.name, points=points, colors=colors, point_size=self.point_size, point_shape="rounded",
            precision=self.config.point_precision, position=tuple(self._origin), point_shading="flat")


def _object_color(obj: ObjectRecord) -> tuple[int, int, int]:
    c = class_colors(np.array([obj.class_id]))[0]
    return int(c[0]), int(c[1]), int(c[2])


def box_edges(extent: np.ndarray) -> np.ndarray:
    """(12, 2, 3) float32 edges of a box of side lengths ``extent`` centred at the origin."""
    signs = np.array([[(k >> 0) & 1, (k >> 1) & 1, (k >> 2) & 1] for k in range(8)])
    corners = (signs * 2 - 1) * (np.asarray(extent, dtype=np.float64) / 2)
    pairs = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
    return corners[np.array(pairs)].astype(np.float32)


class ObjectLayer:
    """Per object: an oriented box (12 edges) ``/objects/<name>/box`` and a label ``/objects/<name>/label``,
    both under the frame ``/objects/<name>`` placed at the box centre with the box rotation."""

    def __init__(self, server: viser.ViserServer, padding_m: float = 0.0) -> None:
        self.server = server
        self.padding_m = float(padding_m)
        self.objects: dict[int, ObjectRecord] = {}
        self._handles: dict[int, tuple] = {}

    def set_objects(self, objects: list[ObjectRecord], point_size: float = 0.0) -> None:
        """Draw ``objects``; boxes grow by the padding plus half the drawn point size (points are
        screen-facing squares that would otherwise cover the box edges)."""
        pad = self.padding_m + 0.5 * float(point_size)
        for oid in list(self._handles):
            self._handles.pop(oid)[0].remove()  # the object's frame; viser removes its children with it
        self.objects = {o.id: o for o in objects}
        for o in objects:
            box = o.box()
            root = f"/objects/{o.name}"
            color = _object_color(o)
            frame = self.server.scene.add_frame(root, show_axes=False, wxyz=wxyz_of(box.rotation),
                                                position=tuple(box.center))
            box_h = self.server.scene.add_line_segments(
                f"{root}/box", points=box_edges(np.maximum(box.extent, 1e-3) + 2 * pad),
                colors=color, thickness=2.5, thickness_units="screen")
            label_h = self.server.scene.add_label(f"{root}/label", f"{o.class_name} #{o.id} ({o.score:.2f})",
                                                  anchor="bottom-center")
            self._handles[o.id] = (frame, box_h, label_h)

    def set_visible(self, object_id: int, visible: bool) -> None:
        handles = self._handles.get(object_id)
        if handles is not None:
            handles[0].visible = bool(visible)


def is_dynamic(obj: ObjectRecord) -> bool:
    """Whether an objects.json entry is a moving object (``dynamic: true``, issue 12)."""
    return bool(obj.extras.get("dynamic", False))


def dynamic_path(obj: ObjectRecord) -> np.ndarray:
    """(M, 3) world positions (metres) of a moving object's ``path`` rows ([timestamp, frame, x,
    y, z], objects.json), in path order; (0, 3) when it has none."""
    rows = obj.extras.get("path") or []
    try:
        pts = np.asarray([r[2:5] for r in rows], dtype=np.float64).reshape(-1, 3)
    except (TypeError, ValueError, IndexError):
        raise ValueError(f"objects.json object {obj.id}: path rows must be [timestamp, frame, x, y, z]") from None
    return pts[np.isfinite(pts).all(axis=1)]


class DynamicPathLayer:
    """Per moving object: its path as a polyline ``/dynamic/<name>/path``, its positions as points
    ``/dynamic/<name>/points`` and a label at the last position ``/dynamic/<name>/label``."""

    def __init__(self, server: viser.ViserServer) -> None:
        self.server = server
        self._handles: dict[int, tuple] = {}
        self.paths: dict[int, np.ndarray] = {}

    def set_objects(self, objects: list[ObjectRecord]) -> None:
        """Draw the paths of the dynamic ones among ``objects`` (others are ignored)."""
        for oid in list(self._handles):
            self._handles.pop(oid)[0].remove()
        self.paths = {}
        for o in objects:
            pts = dynamic_path(o) if is_dynamic(o) else np.zeros((0, 3))
            if len(pts) == 0:
                continue
            root = f"/dynamic/{o.name}"
            color = _object_color(o)
            frame = self.server.scene.add_frame(root, show_axes=False)
            handles = [frame]
            if len(pts) >= 2:
                seg = np.stack([pts[:-1], pts[1:]], axis=1).astype(np.float32)
                handles.append(self.server.scene.add_line_segments(f"{root}/path", points=seg, colors=color,
                                                                   thickness=3.0, thickness_units="screen"))
            handles.append(self.server.scene.add_point_cloud(f"{root}/points", points=pts.astype(np.float32),
                                                             colors=color, point_size=0.03, point_shape="circle",
                                                             precision="float32"))
            handles.append(self.server.scene.add_label(f"{root}/label", f"{o.class_name} #{o.id} (moving)",
                                                       position=tuple(pts[-1]), anchor="bottom-center"))
            self._handles[o.id] = tuple(handles)
            self.paths[o.id] = pts

    def set_visible(self, object_id: int, visible: bool) -> None:
        handles = self._handles.get(object_id)
        if handles is not None:
            handles[0].visible = bool(visible)


def vertical_fov(summary: dict, config: ViewerConfig) -> tuple[float, float]:
    """(vertical fov rad, aspect W/H) from summary.json's intrinsics when recorded, else the default."""
    intr = summary.get("intrinsics") if isinstance(summary.get("intrinsics"), dict) else summary
    try:
        h, w, fy = float(intr["height"]), float(intr["width"]), float(intr["fy"])
        # fy < 0 (e.g. ICL-NUIM) flips the image rows; the frustum's opening angle is its magnitude.
        return abs(2.0 * math.atan(h / (2.0 * fy))), w / h
    except (KeyError, TypeError, ValueError, ZeroDivisionError):
        pass
    try:
        aspect = float(summary["width"]) / float(summary["height"])
    except (KeyError, TypeError, ValueError, ZeroDivisionError):
        aspect = 4.0 / 3.0
    return math.radians(config.default_vfov_deg), aspect


class TrajectoryLayer:
    """Camera path ``/cameras/trajectory``, frustums ``/cameras/frame_XXXXXX`` and the current camera
    ``/cameras/current`` (the playback frame, showing its detection image)."""

    def __init__(self, server: viser.ViserServer, config: ViewerConfig, fov: float, aspect: float) -> None:
        self.server = server
        self.config = config
        self.fov, self.aspect = fov, aspect
        self._frustums: dict[int, object] = {}
        self._current = None

    def set_path(self, positions: np.ndarray) -> None:
        """Polyline through the camera centres (M, 3), world frame."""
        if len(positions) < 2:
            return
        seg = np.stack([positions[:-1], positions[1:]], axis=1).astype(np.float32)
        self.server.scene.add_line_segments("/cameras/trajectory", points=seg, colors=(230, 120, 20),
                                            thickness=2.0, thickness_units="screen")

    def add_frustum(self, frame: int, T_wc: np.ndarray, image: Optional[np.ndarray] = None) -> None:
        self._frustums[frame] = self.server.scene.add_camera_frustum(
            f"/cameras/frame_{frame:06d}", fov=self.fov, aspect=self.aspect, scale=self.config.frustum_scale,
            thickness=1.5, thickness_units="screen", color=(90, 90, 90), image=image, format="jpeg",
            wxyz=wxyz_of(T_wc[:3, :3]), position=tuple(T_wc[:3, 3]))

    def set_current(self, frame: int, T_wc: np.ndarray, image: Optional[np.ndarray] = None) -> None:
        """Highlighted frustum of the playback / live frame, its image inside."""
        self._current = self.server.scene.add_camera_frustum(
            "/cameras/current", fov=self.fov, aspect=self.aspect, scale=1.6 * self.config.frustum_scale,
            thickness=3.0, thickness_units="screen", color=(20, 200, 60), image=image, format="jpeg",
            wxyz=wxyz_of(T_wc[:3, :3]), position=tuple(T_wc[:3, 3]))


def up_direction(poses: np.ndarray) -> Optional[np.ndarray]:
    """World 'up' guessed from the cameras: the mean of their -y axes (OpenCV: y points down)."""
    if len(poses) == 0:
        return None
    up = -poses[:, :3, 1].mean(0)
    n = np.linalg.norm(up)
    return up / n if n > 1e-6 else None
