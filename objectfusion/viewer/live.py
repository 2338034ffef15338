"""``objectfusion run ... --view``: watch the map grow while the pipeline runs.

``objectfusion run --view`` passes ``LiveView.on_frame`` as the run's per-frame hook; other callers
use ``LiveView.update(map, T_wc, frame_index, fused)`` directly.
The call is cheap when it is not time to refresh: the point cloud is rebuilt at most every
``live_min_interval_s`` seconds (copying a multi-million surfel map to the browser every frame
would slow the pipeline down; a slow refresh also pushes the next one back so refreshes take at
most ``live_max_overhead`` of the time), the camera and the detection list every call.
"""

from __future__ import annotations

import time
from typing import Any, Callable, Optional, Sequence, Union

import numpy as np
import viser

from objectfusion.run_folder.read import ObjectRecord, SurfelArrays, as_fused_detection, parse_object
from objectfusion.viewer.colors import COLOR_MODES
from objectfusion.viewer.config import ViewerConfig
from objectfusion.viewer.images import draw_detections, fit_width
from objectfusion.viewer.layers import MapCloud, ObjectLayer, TrajectoryLayer, up_direction


class LiveView:
    """A viser server fed frame by frame by the pipeline. Scene tree and GUI as in ``RunViewer``."""

    def __init__(self, config: Optional[ViewerConfig] = None, host: Optional[str] = None,
                 port: Optional[int] = None, fov_rad: float = np.deg2rad(45.0), aspect: float = 4.0 / 3.0) -> None:
        self.config = config or ViewerConfig()
        self.server = viser.ViserServer(host=host or self.config.host,
                                        port=int(port if port is not None else self.config.port),
                                        label="ObjectFusion (live)", verbose=False)
        self.cloud = MapCloud(self.server, self.config)
        self.objects = ObjectLayer(self.server, self.config.box_padding_m)
        self.trajectory = TrajectoryLayer(self.server, self.config, fov_rad, aspect)
        self._positions: list[np.ndarray] = []
        self._recent_images: dict[int, np.ndarray] = {}  # frame index -> RGB, for boxes that arrive late
        self._keep_images = 32
        self._next_cloud = -np.inf  # monotonic time of the next allowed cloud refresh
        self._up_set = False
        self._sized = False
        gui = self.server.gui
        with gui.add_folder("Map"):
            self.gui_color = gui.add_dropdown("Colour by", list(COLOR_MODES), initial_value=self.config.color_mode)
            self.gui_point_size = gui.add_slider("Point size (m)", min=0.001, max=0.05, step=0.001,
                                                 initial_value=self.cloud.point_size)
            self.gui_pause = gui.add_checkbox("Pause map updates", False)
            self.gui_cloud_note = gui.add_markdown("Waiting for the first frame...")
        with gui.add_folder("Frame"):
            self.gui_frame_info = gui.add_markdown("")
            self.gui_det_image = gui.add_image(np.full((90, 120, 3), 32, np.uint8), label="Fused detections",
                                               visible=False)
        self.gui_color.on_update(lambda _: self.cloud.set_mode(self.gui_color.value))
        self.gui_point_size.on_update(lambda _: self.cloud.set_point_size(self.gui_point_size.value))
        print(f"ObjectFusion live viewer at {self.url}", flush=True)

    @property
    def url(self) -> str:
        return f"http://{self.server.get_host()}:{self.server.get_port()}"

    def update(self, surfel_map: Any, T_wc: np.ndarray, frame_index: int,
               fused: Sequence[Any] = (), image: Optional[np.ndarray] = None,
               objects: Union[None, list[ObjectRecord], Callable[[], list[ObjectRecord]]] = None,
               force: bool = False, boxes_frame: Optional[int] = None, segmentation: Any = None) -> bool:
        """Show frame ``frame_index`` at camera pose T_wc (4x4) and refresh the cloud from ``surfel_map``
        (a SurfelMap or SurfelArrays) when it is due (``live_min_interval_s``, ``live_max_overhead``) or
        ``force``. Returns True when the cloud was refreshed.

        fused: the fused boxes (FusedDetection, target-map Box, Detection with extras["target_id"], or
        dict) of frame ``boxes_frame`` (default ``frame_index``), drawn on ``image`` (HxWx3 uint8 RGB of
        that frame) when given. objects: records (or a function returning them, called only on a
        refresh) for the boxes and labels. segmentation: the labeller's SegmentationConfig, for maps
        that carry only the labeller's channels.
        """
        T_wc = np.asarray(T_wc, dtype=np.float64)
        fused = [as_fused_detection(b) for b in fused]
        boxes_frame = frame_index if boxes_frame is None else int(boxes_frame)
        self._positions.append(T_wc[:3, 3].copy())
        if not self._up_set:
            up = up_direction(T_wc[None])
            if up is not None:
                self.server.scene.set_up_direction(up)
                self._up_set = True
        thumb = None
        if image is not None:
            det = draw_detections(image, fused, image.shape[:2], self.config.panel_image_width)
            self.gui_det_image.image = det
            self.gui_det_image.visible = True
            if boxes_frame == frame_index:
                thumb = fit_width(det, 160)
        self.trajectory.set_current(frame_index, T_wc, thumb)
        names = ", ".join(f"{b.detection.class_name} #{b.target_id}" for b in fused) or "none"
        of = "" if boxes_frame == frame_index else f" (boxes of frame {boxes_frame})"
        self.gui_frame_info.content = f"Frame **{frame_index}**{of}: {len(fused)} fused detections: {names}"
        now = time.monotonic()
        if not (force or (now >= self._next_cloud and not self.gui_pause.value)):
            return False
        surfels = surfel_map if isinstance(surfel_map, SurfelArrays) else SurfelArrays.from_map(surfel_map, segmentation)
        self.gui_cloud_note.content = self.cloud.set_surfels(surfels).note()
        if abs(self.gui_point_size.value - self.cloud.point_size) > 1e-9 and not self._sized:
            self.gui_point_size.value = self.cloud.point_size  # the automatic size of the first cloud
        self._sized = True
        self.trajectory.set_path(np.stack(self._positions))
        if objects is not None:
            self.objects.set_objects(objects() if callable(objects) else objects, self.cloud.point_size)
        took = time.monotonic() - now
        self._next_cloud = now + max(self.config.live_min_interval_s, took / max(1e-3, self.config.live_max_overhead))
        return True

    def on_frame(self, pipeline: Any, frame: Any, result: Any, processed: Sequence[Any]) -> bool:
        """The ``on_frame(pipeline, frame, result, processed)`` hook of ``objectfusion.run.run``.

        Shows the SLAM map (``pipeline.slam.map``) at the frame's pose (``result.pose``), and the
        fused boxes of the newest processed frame (detection may lag the camera) drawn on that
        frame's colour image, which is kept from when the frame went by.
        """
        self._recent_images[int(frame.index)] = frame.color
        while len(self._recent_images) > self._keep_images:
            self._recent_images.pop(next(iter(self._recent_images)))
        p = processed[-1] if processed else None
        objects_fn = None
        if hasattr(pipeline, "objects"):
            objects_fn = lambda: [parse_object(d, f"object {k}") for k, d in enumerate(pipeline.objects())]  # noqa: E731
        seg = getattr(getattr(pipeline, "config", None), "segmentation", None)
        return self.update(pipeline.slam.map, result.pose, int(frame.index),
                           fused=p.fused if p is not None else (),
                           image=self._recent_images.get(int(p.index)) if p is not None else None,
                           boxes_frame=int(p.index) if p is not None else None,
                           objects=objects_fn, segmentation=seg)

    def close(self) -> None:
        self.server.stop()
