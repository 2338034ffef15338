"""Gravity alignment and objects as objects: the up direction of a map, the export frame, and
object nodes whose transforms sit at the object centres, checked against scenes with known answers."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from objectfusion.export import export_run
from objectfusion.export.config import GravityConfig
from objectfusion.export.demo_scene import DEMO_BOXES, demo_trajectory, write_demo_run
from objectfusion.export.gravity import (angle_deg, camera_up, estimate_up, export_frame, ground_truth_up,
                                         ground_truth_up_from_poses)
from objectfusion.export.writers import read_glb_json
from objectfusion.run_folder.read import RunFolder
from surfels.trajectory import write_tum_trajectory

from gltf_clients import assert_valid_glb

SPACING = 0.03


def _rot(axis, deg):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    a = np.radians(deg)
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


@pytest.fixture(scope="module")
def synthetic_room():
    """Points of the synthetic generator's room (floor, walls, table, objects; sensor noise on) seen
    from a few frames, in the first camera's frame (a run's map frame), with the true floor normal."""
    from objectfusion.synthetic import SyntheticSequence
    from surfels.camera import backproject, transform_points

    seq = SyntheticSequence("multi", frames=40, seed=3, width=160, height=120)
    T0_inv = np.linalg.inv(seq.pose(0))
    pts = []
    for i in range(0, 40, 10):
        f = seq[i]
        ok = f.depth.reshape(-1) > 0
        pts.append(transform_points(T0_inv @ f.gt_pose, backproject(f.depth, seq.intrinsics).reshape(-1, 3)[ok]))
    return np.concatenate(pts), T0_inv[:3, :3] @ np.array([0.0, 0.0, 1.0])


def test_up_from_the_floor_of_a_synthetic_room_within_2_degrees(synthetic_room):
    points, floor_up = synthetic_room
    assert angle_deg(camera_up(np.eye(4)), floor_up) > 10, "the camera alone is far off: the test means something"
    est = estimate_up(points, np.eye(4), "plane")
    assert est.source == "plane" and est.plane_fraction > 0.2
    assert angle_deg(est.up, floor_up) < 2.0
    # The same room with the first camera rolled by 30 degrees: still the floor, not a wall.
    R = _rot([0, 0, 1], 30.0)
    rolled = estimate_up(points @ R.T, np.block([[R, np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]]), "plane")
    assert angle_deg(rolled.up, R @ floor_up) < 2.0


def test_walls_are_not_taken_for_the_floor(synthetic_room):
    """With a threshold that admits no plane near the camera's up, no plane is chosen: the camera's
    -y is the fallback (auto) and an explicit plane request fails."""
    from objectfusion.export import ExportError

    points, _ = synthetic_room
    strict = GravityConfig(max_tilt_deg=1.0)
    assert estimate_up(points, np.eye(4), "auto", strict).source == "camera"
    with pytest.raises(ExportError, match="no large plane"):
        estimate_up(points, np.eye(4), "plane", strict)


def test_ground_truth_up_through_the_aligned_trajectory():
    gt = demo_trajectory(8)  # a z-up world
    R_extra = _rot([1, 2, 3], 40.0)  # the map frame: the first camera's frame, turned once more
    T0 = gt[0].copy()
    T0[:3, :3] = T0[:3, :3] @ R_extra
    est = np.einsum("ij,njk->nik", np.linalg.inv(T0), gt)
    stamps = np.arange(8) / 30.0
    up = ground_truth_up_from_poses(stamps, est, stamps + 0.001, gt, np.array([0, 0, 1.0]))
    np.testing.assert_allclose(up, np.linalg.inv(T0)[:3, :3] @ [0, 0, 1], atol=1e-9)
    assert ground_truth_up_from_poses(stamps, est, stamps + 1.0, gt, np.array([0, 0, 1.0])) is None


def test_ground_truth_up_of_a_run_on_a_tum_folder(tmp_path):
    """A run whose summary names a TUM-layout dataset with ground truth (motion capture, +Z up)."""
    data = tmp_path / "tum"
    data.mkdir()
    gt = demo_trajectory(6)
    stamps = 100.0 + np.arange(6) / 30.0
    for name in ("rgb", "depth"):
        (data / f"{name}.txt").write_text("".join(f"{t:.6f} {name}/{k}.png\n" for k, t in enumerate(stamps)))
    write_tum_trajectory(data / "groundtruth.txt", stamps, gt)
    (data / "camera.json").write_text(json.dumps({"width": 64, "height": 48, "fx": 50.0, "fy": 50.0, "cx": 31.5,
                                                  "cy": 23.5, "depth_scale": 5000.0}))
    run = tmp_path / "run"
    run.mkdir()
    write_tum_trajectory(run / "trajectory.txt", stamps, np.einsum("ij,njk->nik", np.linalg.inv(gt[0]), gt))
    (run / "summary.json").write_text(json.dumps({"dataset": str(data), "layout": "tum"}))
    up = ground_truth_up(RunFolder(run))
    np.testing.assert_allclose(up, gt[0][:3, :3].T @ [0, 0, 1], atol=1e-6)
    (run / "summary.json").write_text(json.dumps({"dataset": str(data), "layout": "7scenes"}))
    assert ground_truth_up(RunFolder(run)) is None  # no known up axis


def test_export_frame_axes():
    up = np.array([0.0, -0.8, -0.6])  # a camera looking down 37 degrees
    fwd = np.array([0.0, 0.0, 1.0])
    Ty = export_frame(up, fwd, "y")
    np.testing.assert_allclose(Ty[:3, :3] @ up, [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(Ty[:3, :3] @ [1, 0, 0], [1, 0, 0], atol=1e-12)  # camera right stays right
    assert (Ty[:3, :3] @ fwd)[2] < -0.7  # the view direction goes to -Z (a glTF viewer's default view)
    Tz = export_frame(up, fwd, "z")
    np.testing.assert_allclose(Tz[:3, :3] @ up, [0, 0, 1], atol=1e-12)
    assert (Tz[:3, :3] @ fwd)[1] > 0.7
    for T in (Ty, Tz):
        np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
        assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    """The demo scene with its map in the demo's z-up world frame (floor z = 0)."""
    d = tmp_path_factory.mktemp("demo")
    write_demo_run(d, n_frames=3, spacing=SPACING)
    return d


@pytest.fixture(scope="module")
def glb_export(tmp_path_factory):
    """The demo run re-expressed in its first camera's frame, exported to GLB with boxes."""
    from objectfusion.export.demo_scene import demo_surfels, save_map_file
    from objectfusion.run_folder.read import OrientedBox

    d = tmp_path_factory.mktemp("camframe")
    write_demo_run(d, n_frames=3, spacing=SPACING)
    W = demo_trajectory(3)[0]  # world <- first camera
    M = np.linalg.inv(W)  # map (first camera) <- world
    s, objects = demo_surfels(spacing=SPACING)
    s.position = (s.position @ M[:3, :3].T + M[:3, 3]).astype(np.float32)
    s.normal = (s.normal @ M[:3, :3].T).astype(np.float32)
    save_map_file(d / "map.surfels", s)
    rows = []
    for o in objects:
        c = M[:3, :3] @ o.center + M[:3, 3]
        o.obb = OrientedBox(c, o.obb.extent, M[:3, :3] @ o.obb.rotation)
        o.center, o.aabb_min, o.aabb_max = c, c, c
        rows.append(o.to_dict())
    (d / "objects.json").write_text(json.dumps({"objects": rows}))
    _, poses = RunFolder(d).trajectory()
    write_tum_trajectory(d / "trajectory.txt", np.arange(3) / 30.0, np.einsum("ij,njk->nik", M, poses))
    out = tmp_path_factory.mktemp("glb") / "scene.glb"
    files = export_run(d, "glb", out, boxes=True, with_objects=True)
    return out, files, M


def test_glb_is_y_up_with_object_nodes_at_the_object_centres(glb_export):
    out, files, M = glb_export
    doc, _ = read_glb_json(out.read_bytes())
    frame = doc["asset"]["extras"]["objectfusion"]
    assert frame["up_axis"] == "+Y" and frame["units"] == "m" and frame["up"]["source"] == "plane"
    T = np.array(frame["map_to_export"])
    # The demo floor's normal (world +z) is +Y in the file.
    up_map = M[:3, :3] @ [0, 0, 1]
    assert angle_deg(T[:3, :3] @ up_map, [0, 1, 0]) < 0.5
    E = T @ M  # export <- demo world
    nodes = {n["name"]: n for n in doc["nodes"]}
    scene = trimesh.load(out, process=False)
    for b in DEMO_BOXES:
        name = f"{b.class_name}_{b.object_id}"
        node = nodes[name]
        centre_world = np.array([b.center_xy[0], b.center_xy[1], b.size[2] / 2])
        np.testing.assert_allclose(node["translation"], E[:3, :3] @ centre_world + E[:3, 3], atol=1e-6)
        assert "matrix" not in node and "rotation" not in node
        ex = node["extras"]
        assert ex["name"] == name and ex["class_name"] == b.class_name and ex["target_id"] == b.object_id
        assert ex["score"] == pytest.approx(0.9) and ex["n_surfels"] > 0 and "class_id" in ex
        # The mesh is in local coordinates: its box is centred on the node's origin.
        local = scene.geometry[name].vertices
        centre_local = (local.min(0) + local.max(0)) / 2
        assert np.linalg.norm(centre_local) < 0.04
        # The object's height (world z) is along +Y, in metres.
        assert local[:, 1].max() - local[:, 1].min() == pytest.approx(b.size[2], abs=0.04)
        # The wireframe box: a child LINES node with the box's 12 edges around the node origin.
        box = nodes[f"{name}_box"]
        assert doc["nodes"].index(box) in node["children"]
        prim = doc["meshes"][box["mesh"]]["primitives"][0]
        assert prim["mode"] == 1 and doc["accessors"][prim["attributes"]["POSITION"]]["count"] == 24
    bg = nodes["background"]
    assert "translation" not in bg and bg["extras"]["kind"] == "background"
    assert_valid_glb(out)  # with the LINES box nodes and the _class / _instance attributes
    # objects.json agrees with the file.
    objs = json.loads(out.with_name("scene_objects.json").read_text())
    assert objs["frame"]["map_to_export"] == frame["map_to_export"]
    for o in objs["objects"]:
        np.testing.assert_allclose(o["center"], nodes[o["mesh"]["name"]]["translation"], atol=1e-9)
        floor_height = (E[:3, :3] @ [0, 0, 0] + E[:3, 3])[1]
        assert o["aabb_min"][1] == pytest.approx(floor_height, abs=0.02)  # the boxes stand on the floor


def test_ply_and_obj_are_z_up_by_default_and_y_up_on_request(demo_run, tmp_path):
    ply = export_run(demo_run, "ply", tmp_path / "a.ply")[0]
    header = ply.read_bytes().split(b"end_header")[0].decode()
    assert "comment objectfusion frame up=+Z units=m" in header
    assert header.count("comment objectfusion object name=") == 2 and "target_id=1" in header
    mesh = trimesh.load(ply, process=False)
    # The demo floor (z = 0 in this map, which is z up) is the lowest level of the mesh, level in z.
    z = mesh.vertices[:, 2]
    floor = np.abs(z - np.quantile(z, 0.02)) < 0.01
    assert floor.mean() > 0.4 and np.ptp(mesh.vertices[floor][:, 2]) < 0.02
    obj = export_run(demo_run, "obj", tmp_path / "a.obj", up_axis="y")[0]
    text = obj.read_text()
    assert "# objectfusion frame up=+Y" in text
    assert text.count("\no ") == 3 and "\ng suitcase_1\n" in text and "\ng background\n" in text
    assert "# objectfusion object name=cup_2 class=cup" in text
    loaded = trimesh.load(obj, process=False, force="mesh")
    assert np.ptp(loaded.vertices[:, 1]) == pytest.approx(0.5, abs=0.03)  # up is y: the suitcase's 0.5 m height
    # Each group holds its object's faces: the cup group's vertices span the cup's 0.15 m height.
    lines = text.splitlines()
    start = lines.index("g cup_2") + 1
    stop = next((k for k in range(start, len(lines)) if lines[k].startswith("o ")), len(lines))
    idx = np.array([[int(t.split("//")[0]) - 1 for t in ln.split()[1:]] for ln in lines[start:stop]
                    if ln.startswith("f ")])
    assert len(idx) > 50
    cup_y = loaded.vertices[idx.reshape(-1), 1]
    assert np.ptp(cup_y) == pytest.approx(0.15, abs=0.03)
