"""``objectfusion view DIR``: browse a saved run in the browser with viser.

GUI (right panel), following viser's examples: folders "Map", "Objects", "Playback", "Export",
"Run"; the playback folder has the usual frame slider, Play checkbox, FPS and prev/next buttons.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
import viser

from objectfusion.export.labelled_mesh import objects_from_labels
from objectfusion.run_folder.layout import MAP_FILE
from objectfusion.run_folder.read import FrameDetections, ObjectRecord, RunFolder, SurfelArrays
from objectfusion.viewer.colors import COLOR_MODES
from objectfusion.viewer.config import ViewerConfig
from objectfusion.viewer.images import draw_detections, fit_width, read_rgb
from objectfusion.viewer.layers import (DynamicPathLayer, MapCloud, ObjectLayer, TrajectoryLayer, is_dynamic, up_direction,
                                       vertical_fov)

log = logging.getLogger(__name__)


@dataclass
class TimelineEntry:
    """One processed frame: its dataset frame index, timestamp (s) and pose T_wc (4x4)."""

    frame: int
    timestamp: float
    T_wc: np.ndarray
    detections: Optional[FrameDetections] = None


def build_timeline(stamps: np.ndarray, poses: np.ndarray, detections: list[FrameDetections]) -> list[TimelineEntry]:
    """The frames the playback slider steps through.

    With detections.jsonl: its processed frames (those with detections and segmentation), each with
    the trajectory pose of the same timestamp (1 ms); frames without a pose (tracking lost) are
    left out. Without it: every trajectory row, numbered by row.
    """
    if not detections:
        return [TimelineEntry(k, float(t), T) for k, (t, T) in enumerate(zip(stamps, poses))]
    entries = []
    order = np.argsort(stamps)
    sorted_stamps = np.asarray(stamps)[order]
    for d in detections:
        if not np.isfinite(d.timestamp) or len(stamps) == 0:
            continue
        k = int(np.clip(np.searchsorted(sorted_stamps, d.timestamp), 0, len(stamps) - 1))
        best = min((j for j in (k - 1, k) if 0 <= j < len(stamps)), key=lambda j: abs(sorted_stamps[j] - d.timestamp))
        if abs(sorted_stamps[best] - d.timestamp) <= 1e-3:
            row = int(order[best])
            entries.append(TimelineEntry(d.frame, float(stamps[row]), poses[row], d))
    return entries


def _no_surfels() -> SurfelArrays:
    z3, z1 = np.zeros((0, 3), np.float32), np.zeros(0, np.float32)
    return SurfelArrays(z3, z3, z3, z1, z1)


def _object_row_label(o: ObjectRecord) -> str:
    return f"{o.name} | {o.class_name} | {o.score:.2f} | {o.n_surfels:,} surfels"


class RunViewer:
    """A viser server showing one run folder. ``start()`` returns at once; ``run_forever()`` blocks
    and drives playback; ``stop()`` shuts the server down."""

    def __init__(self, run_dir: str | Path, config: Optional[ViewerConfig] = None,
                 host: Optional[str] = None, port: Optional[int] = None) -> None:
        self.config = config or ViewerConfig()
        self.run = RunFolder(run_dir)
        self.host = host or self.config.host
        self.port = int(port if port is not None else self.config.port)
        self.server: Optional[viser.ViserServer] = None
        self.surfels: Optional[SurfelArrays] = None
        self.objects: list[ObjectRecord] = []
        self.timeline: list[TimelineEntry] = []
        self._stop = threading.Event()
        self._export_thread: Optional[threading.Thread] = None
        self.last_export: list[Path] = []

    @property
    def url(self) -> str:
        assert self.server is not None, "RunViewer.start() first"
        return f"http://{self.server.get_host()}:{self.server.get_port()}"

    # ------------------------------------------------------------------ setup

    def start(self) -> "RunViewer":
        """Load the run, start the server, build scene and GUI, print the URL."""
        summary = self.run.summary()
        stamps, poses = self.run.trajectory() if self.run.has("trajectory.txt") else (np.zeros(0), np.zeros((0, 4, 4)))
        # A run saved without its map (output.save_map=false) still shows its cameras and images.
        self.surfels = self.run.load_surfels() if self.run.has(MAP_FILE) else _no_surfels()
        self.objects = objects_from_labels(self.surfels, self.run.objects())
        self.timeline = build_timeline(stamps, poses, self.run.detections())
        self.thumbnails = self.run.thumbnails()
        self.strategies = self.run.segmentation_strategies()

        self.server = viser.ViserServer(host=self.host, port=self.port, label=f"ObjectFusion: {self.run.path.name}",
                                        verbose=False)
        try:
            self._build_scene(summary, poses)
        except BaseException:
            self.server.stop()  # do not leave a half-built server holding the port
            raise
        print(f"ObjectFusion viewer for {self.run.path} at {self.url}", flush=True)
        return self

    def _build_scene(self, summary: dict, poses: np.ndarray) -> None:
        up = up_direction(poses)
        if up is not None:
            self.server.scene.set_up_direction(up)
        if len(self.surfels):
            lo, hi = np.quantile(self.surfels.position, [0.02, 0.98], axis=0)
            center = (lo + hi) / 2
            self.server.initial_camera.look_at = tuple(center)
            # Start a little behind the first camera (1.5 x its distance to the map centre), so the
            # map is seen as the sensor first saw it, with some context.
            eye = center + 1.5 * (poses[0][:3, 3] - center) if len(poses) else center + (hi - lo)
            self.server.initial_camera.position = tuple(eye)

        self.cloud = MapCloud(self.server, self.config)
        self.object_layer = ObjectLayer(self.server, self.config.box_padding_m)
        self.dynamic_layer = DynamicPathLayer(self.server)
        fov, aspect = vertical_fov(summary, self.config)
        self.trajectory = TrajectoryLayer(self.server, self.config, fov, aspect)
        self.full_size = self._frame_size(summary, aspect)

        self._build_map_gui()
        self._build_object_gui()
        self._build_trajectory()
        self._build_playback_gui()
        self._build_export_gui()
        self._build_info_gui(summary)

    def _frame_size(self, summary: dict, aspect: float) -> tuple[int, int]:
        """(H, W) of the processed frames: summary.json, else a segmentation mask, else a 480-row guess."""
        intr = summary.get("intrinsics") if isinstance(summary.get("intrinsics"), dict) else summary
        try:
            return int(intr["height"]), int(intr["width"])
        except (KeyError, TypeError, ValueError):
            pass
        for strategy in self.run.segmentation_strategies():
            frames = self.run.segmentation_frames(strategy)
            if frames:
                img = read_rgb(next(iter(frames.values())))
                if img is not None:
                    return img.shape[:2]
        return 480, int(round(480 * aspect))

    def _build_map_gui(self) -> None:
        gui = self.server.gui
        with gui.add_folder("Map"):
            modes = list(COLOR_MODES) if self.surfels.labelled else ["rgb", "confidence"]
            self.gui_color = gui.add_dropdown("Colour by", modes, initial_value=self.config.color_mode
                                              if self.config.color_mode in modes else "rgb")
            self.gui_point_size = gui.add_slider("Point size (m)", min=0.001, max=0.05, step=0.001,
                                                 initial_value=self.cloud.point_size_for(self.surfels))
            self.gui_cloud_note = gui.add_markdown("")
        self.gui_color.on_update(lambda _: self.cloud.set_mode(self.gui_color.value))
        self.gui_point_size.on_update(lambda _: self.cloud.set_point_size(self.gui_point_size.value))
        self.cloud.mode = self.gui_color.value
        self.cloud.point_size = self.gui_point_size.value
        state = self.cloud.set_surfels(self.surfels)
        self.gui_cloud_note.content = state.note()

    def _build_object_gui(self) -> None:
        gui = self.server.gui
        # Moving objects have no surfels (they are kept out of the map): their paths are drawn.
        self.object_layer.set_objects([o for o in self.objects if not is_dynamic(o)], self.cloud.point_size)
        self.dynamic_layer.set_objects(self.objects)
        self.gui_objects: dict[int, object] = {}
        with gui.add_folder("Objects"):
            if not self.objects:
                gui.add_markdown("No labelled objects in this run (geometry-only map).")
            else:
                gui.add_markdown(f"{len(self.objects)} objects: name | class | score | surfels")
                self.gui_show_boxes = gui.add_checkbox("Boxes and labels", True)
                self.gui_show_boxes.on_update(lambda _: self._apply_object_visibility())
            for o in self.objects:
                cb = gui.add_checkbox(_object_row_label(o), True, hint=f"Show or hide {o.name}: box, label and surfels")
                cb.on_update(lambda _: self._apply_object_visibility())
                self.gui_objects[o.id] = cb

    def _apply_object_visibility(self) -> None:
        boxes = getattr(self, "gui_show_boxes", None)
        show_boxes = True if boxes is None else boxes.value
        hidden = {oid for oid, cb in self.gui_objects.items() if not cb.value}
        for oid in self.gui_objects:
            self.object_layer.set_visible(oid, show_boxes and oid not in hidden)
            self.dynamic_layer.set_visible(oid, show_boxes and oid not in hidden)
        if hidden != self.cloud.hidden_instances:
            self.cloud.set_hidden_instances(hidden)

    def _build_trajectory(self) -> None:
        if not self.timeline:
            return
        self.trajectory.set_path(np.stack([e.T_wc[:3, 3] for e in self.timeline]))
        n = len(self.timeline)
        frustum_rows = set(np.linspace(0, n - 1, min(n, self.config.max_frustums)).round().astype(int).tolist())
        thumb_rows = [k for k, e in enumerate(self.timeline) if e.frame in self.thumbnails]
        if len(thumb_rows) > self.config.max_thumbnails:
            thumb_rows = [thumb_rows[int(i)] for i in np.linspace(0, len(thumb_rows) - 1, self.config.max_thumbnails)]
        for k in sorted(frustum_rows | set(thumb_rows)):
            e = self.timeline[k]
            image = read_rgb(self.thumbnails[e.frame]) if k in thumb_rows else None
            self.trajectory.add_frustum(e.frame, e.T_wc, None if image is None else fit_width(image, 160))

    def _build_playback_gui(self) -> None:
        gui = self.server.gui
        n = len(self.timeline)
        with gui.add_folder("Playback"):
            if n == 0:
                gui.add_markdown("No trajectory in this run.")
                return
            self.gui_frame = gui.add_slider("Frame", min=0, max=max(0, n - 1), step=1, initial_value=0,
                                            disabled=n < 2)
            self.gui_next = gui.add_button("Next frame", disabled=n < 2)
            self.gui_prev = gui.add_button("Prev frame", disabled=n < 2)
            self.gui_playing = gui.add_checkbox("Playing", False, disabled=n < 2)
            self.gui_fps = gui.add_slider("FPS", min=1, max=60, step=1, initial_value=int(self.config.playback_fps))
            if self.strategies:
                self.gui_strategy = gui.add_dropdown("Segmentation", self.strategies,
                                                     initial_value="global" if "global" in self.strategies
                                                     else self.strategies[0])
            self.gui_frame_info = gui.add_markdown("")
            blank = np.full((int(self.config.panel_image_width * 3 / 4), self.config.panel_image_width, 3), 32, np.uint8)
            self.gui_det_image = gui.add_image(blank, label="Fused detections")
            self.gui_seg_image = gui.add_image(blank, label="Segmentation")
        self.gui_next.on_click(lambda _: setattr(self.gui_frame, "value", (self.gui_frame.value + 1) % n))
        self.gui_prev.on_click(lambda _: setattr(self.gui_frame, "value", (self.gui_frame.value - 1) % n))
        self.gui_frame.on_update(lambda _: self.show_frame(self.gui_frame.value))
        if self.strategies:
            self.gui_strategy.on_update(lambda _: self.show_frame(self.gui_frame.value))
        self.show_frame(0)

    def show_frame(self, row: int) -> None:
        """Show processed frame ``row`` of the timeline: camera, fused detections, segmentation."""
        e = self.timeline[int(row)]
        thumb = read_rgb(self.thumbnails[e.frame]) if e.frame in self.thumbnails else None
        fused = e.detections.fused if e.detections is not None else []
        det_img = draw_detections(thumb, fused, self.full_size, self.config.panel_image_width)
        self.trajectory.set_current(e.frame, e.T_wc, fit_width(det_img, 160))
        self.gui_det_image.image = det_img
        seg_path = None
        if self.strategies:
            seg_path = self.run.segmentation_preview(e.frame, self.gui_strategy.value)
        seg = read_rgb(seg_path) if seg_path is not None else None
        if seg is None:
            seg = np.full(det_img.shape, 32, np.uint8)
        self.gui_seg_image.image = fit_width(seg, self.config.panel_image_width)
        names = ", ".join(f"{b.detection.class_name} #{b.target_id}" for b in fused) or "none"
        n_raw = len(e.detections.raw) if e.detections is not None else 0
        self.gui_frame_info.content = (f"Frame **{e.frame}** (t = {e.timestamp:.3f} s): {n_raw} raw, "
                                       f"{len(fused)} fused detections: {names}")

    def _build_export_gui(self) -> None:
        gui = self.server.gui
        with gui.add_folder("Export", expand_by_default=False):
            self.gui_export_fmt = gui.add_dropdown("Format", ["ply", "glb", "obj"], initial_value="glb")
            self.gui_export = gui.add_button("Export to run folder", hint="Writes what `objectfusion export` "
                                                                          "writes, into DIR/export/")
            self.gui_export_status = gui.add_markdown("")
        self.gui_export.on_click(lambda _: self.export_async(self.gui_export_fmt.value))

    def export_async(self, fmt: str) -> threading.Thread:
        """Export the map as ``fmt`` into ``<run>/export/`` on a worker thread (the GUI stays live)."""
        from objectfusion.export import export_surfels

        def work() -> None:
            self.gui_export.disabled = True
            self.gui_export_status.content = f"Exporting {fmt}..."
            try:
                # The button re-exports into the run's own export/ folder: replacing its last export is the point.
                poses = np.stack([e.T_wc for e in self.timeline]) if self.timeline else None
                files = export_surfels(self.surfels, self.objects, fmt, self.run.path / "export", poses=poses,
                                       force=True)
                self.last_export = files
                self.gui_export_status.content = "Wrote " + ", ".join(f"`{p.relative_to(self.run.path)}`" for p in files)
            except Exception as exc:  # shown to the user; the viewer keeps running
                log.exception("export failed")
                self.gui_export_status.content = f"Export failed: {exc}"
            finally:
                self.gui_export.disabled = False

        self._export_thread = threading.Thread(target=work, name="objectfusion-export", daemon=True)
        self._export_thread.start()
        return self._export_thread

    def _build_info_gui(self, summary: dict) -> None:
        keys = [k for k in ("frames", "fps", "surfels", "dataset") if k in summary]
        lines = [f"**{self.run.path.name}**", f"{len(self.surfels):,} surfels, {len(self.objects)} objects, "
                 f"{len(self.timeline)} poses"] + [f"{k}: {summary[k]}" for k in keys]
        with self.server.gui.add_folder("Run", expand_by_default=False):
            self.server.gui.add_markdown("  \n".join(lines))

    # ------------------------------------------------------------------ loop

    def step_playback(self) -> None:
        """Advance the slider by one frame when Playing is ticked (called by the loop)."""
        if getattr(self, "gui_playing", None) is not None and self.gui_playing.value and len(self.timeline) > 1:
            self.gui_frame.value = (self.gui_frame.value + 1) % len(self.timeline)

    def run_forever(self) -> None:
        """Block, driving playback, until ``stop()`` or Ctrl-C."""
        try:
            while not self._stop.is_set():
                self.step_playback()
                fps = self.gui_fps.value if getattr(self, "gui_fps", None) is not None else self.config.playback_fps
                self._stop.wait(1.0 / max(1e-3, float(fps)))
        except KeyboardInterrupt:
            pass
        finally:
            self.stop()

    def stop(self) -> None:
        self._stop.set()
        if self.server is not None:
            self.server.stop()
