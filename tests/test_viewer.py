"""The viser viewer on a saved small run folder: served over HTTP on localhost, scene and GUI state."""

from __future__ import annotations

import urllib.request

import numpy as np
import pytest
import torch

from objectfusion.export.demo_scene import demo_surfels, to_surfel_map, write_demo_run
from objectfusion.run_folder.read import FusedDetection, SurfelArrays
from objectfusion.viewer import LiveView, RunViewer, ViewerConfig
from objectfusion.viewer.app import build_timeline
from objectfusion.viewer.colors import class_colors, confidence_colors, instance_colors, surfel_colors
from objectfusion.viewer.images import draw_detections
from objectfusion.viewer.layers import CloudState, box_edges, display_subset, up_direction, vertical_fov
from detection.types import Detection


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("run")
    write_demo_run(d, n_frames=6, spacing=0.03)
    return d


@pytest.fixture(scope="module")
def viewer(run_dir):
    v = RunViewer(run_dir, ViewerConfig(max_display_points=3000), port=0).start()
    yield v
    v.stop()


def test_serves_the_page_on_localhost(viewer):
    assert viewer.url.startswith("http://127.0.0.1:")
    with urllib.request.urlopen(viewer.url, timeout=10) as r:
        assert r.status == 200
        assert b"<html" in r.read().lower()


def test_cloud_is_downsampled_and_says_so(viewer):
    n = len(viewer.surfels)
    assert n > 3000
    assert viewer.cloud.state == CloudState(total=n, shown=3000)
    assert "Downsampled for display" in viewer.gui_cloud_note.content and f"{n:,}" in viewer.gui_cloud_note.content
    assert len(viewer.cloud._handle.points) == 3000


def test_object_rows_and_visibility_toggle(viewer):
    labels = {oid: cb.label for oid, cb in viewer.gui_objects.items()}
    assert labels[1].startswith("suitcase_1 | suitcase | 0.90 |") and labels[2].startswith("cup_2 | cup")
    shown = viewer.cloud._shown
    n_cup = int(np.sum(shown.semantic_instance == 2))
    assert n_cup > 0
    viewer.gui_objects[2].value = False
    viewer._apply_object_visibility()
    assert len(viewer.cloud._handle.points) == 3000 - n_cup
    assert viewer.object_layer._handles[2][0].visible is False
    viewer.gui_objects[2].value = True
    viewer._apply_object_visibility()
    assert len(viewer.cloud._handle.points) == 3000


def test_colour_modes(viewer):
    shown = viewer.cloud._shown
    viewer.cloud.set_mode("class")
    np.testing.assert_array_equal(viewer.cloud._handle.colors, class_colors(shown.semantic_class))
    viewer.cloud.set_mode("rgb")
    np.testing.assert_array_equal(viewer.cloud._handle.colors, np.rint(shown.color * 255).astype(np.uint8))


def test_playback_shows_the_frame(viewer):
    viewer.gui_frame.value = 2
    viewer.show_frame(2)
    assert "Frame **2**" in viewer.gui_frame_info.content and "suitcase #1" in viewer.gui_frame_info.content
    assert viewer.gui_seg_image.image.shape[1] == viewer.config.panel_image_width
    viewer.gui_playing.value = True
    viewer.step_playback()
    assert viewer.gui_frame.value == 3
    viewer.gui_playing.value = False


def test_export_button_writes_into_the_run_folder(viewer, run_dir):
    viewer.export_async("ply").join(timeout=120)
    assert (run_dir / "export" / "scene.ply").is_file()
    assert (run_dir / "export" / "objects" / "cup_2.ply").is_file()
    assert "Wrote" in viewer.gui_export_status.content


def test_live_view_refreshes_at_most_every_interval():
    s, objects = demo_surfels(spacing=0.1)
    live = LiveView(ViewerConfig(live_min_interval_s=3600.0), port=0)
    try:
        m = to_surfel_map(s)
        T = np.eye(4)
        from types import SimpleNamespace

        # A target-map box (objectfusion.targets.boxes.Box's fields), a Detection carrying its target id.
        box = SimpleNamespace(x_left=5, y_top=5, width=8, height=8, score=0.7, label="suitcase", class_id=28, target_id=1)
        fused = [FusedDetection(Detection(1, 2, 10, 10, "cup", 41, 0.8), 2), box,
                 Detection(0, 0, 4, 4, "cup", 41, 0.6, extras={"target_id": 3})]
        assert live.update(m, T, 0, fused, image=np.zeros((48, 64, 3), np.uint8), objects=objects)
        assert live.cloud.state.total == len(s)
        assert "cup #2, suitcase #1, cup #3" in live.gui_frame_info.content
        m.append(torch.zeros(5, 3), torch.zeros(5, 3), torch.zeros(5, 3), torch.ones(5), torch.ones(5), 1)
        assert not live.update(m, T, 1)  # within the interval: camera only
        assert live.cloud.state.total == len(s)
        assert live.update(m, T, 2, force=True)
        assert live.cloud.state.total == len(s) + 5
        assert "Frame **2**" in live.gui_frame_info.content
    finally:
        live.close()


def test_timeline_pairs_poses_with_detection_frames(run_dir):
    from objectfusion.run_folder.read import RunFolder

    run = RunFolder(run_dir)
    stamps, poses = run.trajectory()
    dets = run.detections()[::2]  # frames 0, 2, 4 were processed
    tl = build_timeline(stamps, poses, dets)
    assert [e.frame for e in tl] == [0, 2, 4]
    for e, k in zip(tl, (0, 2, 4)):
        np.testing.assert_array_equal(e.T_wc, poses[k])
    # A processed frame without a pose (tracking lost: not in trajectory.txt) is left out.
    tl = build_timeline(np.delete(stamps, 2), np.delete(poses, 2, axis=0), dets)
    assert [e.frame for e in tl] == [0, 4]
    # No detections.jsonl: every pose, numbered by row.
    assert [e.frame for e in build_timeline(stamps, poses, [])] == list(range(len(stamps)))


def test_display_subset_and_colours():
    assert display_subset(10, 20) is None
    idx = display_subset(1000, 100)
    assert len(idx) == len(np.unique(idx)) == 100 and np.all(np.diff(idx) > 0)
    c = class_colors(np.array([-1, 0, 1, 56, 56]))
    assert c[0].tolist() == [128, 128, 128] and len({tuple(x) for x in c[1:4]}) == 3 and (c[3] == c[4]).all()
    assert instance_colors(np.array([0]))[0].tolist() == [128, 128, 128]
    ramp = confidence_colors(np.array([0.0, 1.0, 2.0, 100.0] + [1.0] * 100))
    assert ramp[0].tolist() == [68, 1, 84] and ramp[3].tolist() == [253, 231, 37]
    s = SurfelArrays(np.zeros((2, 3), np.float32), np.zeros((2, 3), np.float32), np.zeros((2, 3), np.float32),
                     np.ones(2, np.float32), np.ones(2, np.float32))
    assert (surfel_colors(s, "class") == 128).all()
    with pytest.raises(ValueError, match="colour mode"):
        surfel_colors(s, "depth")


def test_camera_geometry_helpers():
    # Cameras looking horizontally with OpenCV y down: world up is +z.
    T = np.eye(4)
    T[:3, :3] = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], float)  # columns: x, y=-z_world, z=+y_world
    np.testing.assert_allclose(up_direction(T[None]), [0, 0, 1])
    fov, aspect = vertical_fov({"intrinsics": {"width": 640, "height": 480, "fx": 500, "fy": -480}}, ViewerConfig())
    assert fov == pytest.approx(2 * np.arctan(240 / 480)) and aspect == pytest.approx(4 / 3)


def test_draw_detections_marks_the_box_in_its_colour():
    det = FusedDetection(Detection(20, 10, 40, 30, "cup", 41, 0.9), 3)
    img = draw_detections(None, [det], (120, 160), 320)  # drawn at twice the frame size
    assert img.shape == (240, 320, 3)
    colour = instance_colors(np.array([3]))[0]
    assert (img[20 + 30, 40] == colour).all()  # left edge, x = 2 * 20, y inside the box
    assert (img[120, 200] == 32).all()  # untouched canvas


def test_box_edges_are_the_twelve_unit_edges():
    e = box_edges(np.array([2.0, 4.0, 6.0]))
    assert e.shape == (12, 2, 3)
    lengths = np.sort(np.linalg.norm(e[:, 1] - e[:, 0], axis=1))
    np.testing.assert_allclose(lengths, [2.0] * 4 + [4.0] * 4 + [6.0] * 4)
    np.testing.assert_allclose(np.abs(e).max(axis=(0, 1)), [1.0, 2.0, 3.0])


def test_geometry_only_run_is_viewable(tmp_path):
    write_demo_run(tmp_path, n_frames=3, spacing=0.1, labelled=False)
    v = RunViewer(tmp_path, port=0).start()
    try:
        assert v.objects == [] and v.gui_objects == {}
        assert list(v.gui_color.options) == ["rgb", "confidence"]
        assert "all" in v.gui_cloud_note.content  # small map: nothing downsampled
        v.show_frame(1)
        assert "0 fused detections" in v.gui_frame_info.content
    finally:
        v.stop()


def test_live_view_on_frame_hook_draws_late_boxes_on_their_frame():
    """objectfusion.run.run calls on_frame(pipeline, frame, result, processed) after every frame;
    detection lags, so the boxes of frame 0 arrive with frame 2 and go on frame 0's image."""
    from types import SimpleNamespace

    s, objects = demo_surfels(spacing=0.1)
    m = to_surfel_map(s)
    pipeline = SimpleNamespace(slam=SimpleNamespace(map=m), config=SimpleNamespace(segmentation=None),
                               objects=lambda: [o.to_dict() for o in objects])
    live = LiveView(ViewerConfig(live_min_interval_s=0.0), port=0)
    try:
        images = [np.full((60, 80, 3), 40 * k, np.uint8) for k in range(3)]
        box = SimpleNamespace(x_left=10, y_top=10, width=20, height=20, score=0.9, label="cup", class_id=41,
                              target_id=2)
        for k in range(3):
            frame = SimpleNamespace(index=k, color=images[k])
            processed = [SimpleNamespace(index=0, fused=[box])] if k == 2 else []
            live.on_frame(pipeline, frame, SimpleNamespace(pose=np.eye(4)), processed)
        assert "Frame **2** (boxes of frame 0)" in live.gui_frame_info.content
        # Drawn on frame 0's image (value 0), not on frame 2's (value 80): the box interior keeps 0.
        det = live.gui_det_image.image
        assert det[int(det.shape[0] * 20 / 60), int(det.shape[1] * 20 / 80)].tolist() == [0, 0, 0]
        assert set(live.objects.objects) == {1, 2}
    finally:
        live.close()


def test_run_without_map_file_still_shows_cameras(tmp_path):
    write_demo_run(tmp_path, n_frames=3, spacing=0.1)
    (tmp_path / "map.surfels").unlink()
    v = RunViewer(tmp_path, port=0).start()
    try:
        assert "no surfels" in v.gui_cloud_note.content
        assert len(v.timeline) == 3 and [o.name for o in v.objects] == ["suitcase_1", "cup_2"]
        v.export_async("ply").join(timeout=60)
        assert "Export failed" in v.gui_export_status.content and "10 surfels" in v.gui_export_status.content
    finally:
        v.stop()


def test_dynamic_objects_are_drawn_as_their_paths(tmp_path):
    import json

    write_demo_run(tmp_path, n_frames=3, spacing=0.1)
    objs = json.loads((tmp_path / "objects.json").read_text())
    path = [[0.0, 0, 0.0, 0.0, 2.0], [0.5, 8, 0.4, 0.0, 2.0], [1.0, 16, 0.8, 0.1, 2.0]]
    objs["objects"].append({"id": 9, "class_name": "person", "class_id": 0, "score": 0.8, "n_surfels": 0,
                            "dynamic": True, "center": path[-1][2:], "path": path})
    (tmp_path / "objects.json").write_text(json.dumps(objs))
    v = RunViewer(tmp_path, port=0).start()
    try:
        assert 9 in v.gui_objects and 9 not in v.object_layer._handles  # a row, but no box
        frame, line, points, label = v.dynamic_layer._handles[9]
        np.testing.assert_allclose(line.points, [[path[0][2:], path[1][2:]], [path[1][2:], path[2][2:]]], atol=1e-6)
        np.testing.assert_allclose(points.points, [p[2:] for p in path], atol=1e-6)
        assert "person #9" in label.text and np.allclose(label.position, path[-1][2:])
        assert [o for o in v.dynamic_layer.paths] == [9]  # static objects have no path
        v.gui_objects[9].value = False
        v._apply_object_visibility()
        assert frame.visible is False
    finally:
        v.stop()
