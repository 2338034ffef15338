"""Export round trip on a labelled scene with known geometry: two boxes on a floor.

The run folder is written through the real map file format (surfels.map_io) and read back through
objectfusion.run_folder, then exported and re-read with trimesh (and open3d as a second reader).
"""

from __future__ import annotations

import json

import numpy as np
import open3d as o3d
import pytest
import trimesh
from scipy.spatial import cKDTree

from detection.vocabulary import class_id
from objectfusion.export import FORMATS, ExportExistsError, export_run, transfer_labels
from objectfusion.export.demo_scene import DEMO_BOXES, demo_surfels, write_demo_run
from objectfusion.export.labelled_mesh import face_majority, objects_from_labels, submesh
from objectfusion.export.meshing import SurfelMesh
from objectfusion.export.writers import surfel_ply_bytes
from objectfusion.run_folder.read import RunFolder, RunFolderError, SurfelArrays

from gltf_clients import assert_valid_glb

SPACING = 0.03  # m between demo surfels: small map, fast Poisson


def _ply_vertex_fields(path) -> np.ndarray:
    """The vertex element of a PLY as a structured array (trimesh's raw PLY reader)."""
    loaded = trimesh.load(path, process=False)
    return loaded, loaded.metadata["_ply_raw"]["vertex"]["data"]


def _ply_map_to_export(path) -> np.ndarray:
    """The 4x4 map -> export transform a PLY records in its ``comment objectfusion map_to_export`` line."""
    header = open(path, "rb").read().split(b"end_header", 1)[0].decode("ascii")
    line = next(x for x in header.splitlines() if x.startswith("comment objectfusion map_to_export"))
    return np.array([float(v) for v in line.split(")")[1].split()]).reshape(4, 4)


def _to_map(path, points: np.ndarray) -> np.ndarray:
    """Export-frame points of ``path`` back in the run's map frame (through the recorded transform)."""
    T = np.linalg.inv(_ply_map_to_export(path))
    return np.asarray(points, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]


def _box(i: int):
    b = DEMO_BOXES[i]
    lo = np.array([b.center_xy[0] - b.size[0] / 2, b.center_xy[1] - b.size[1] / 2, 0.0])
    return lo, lo + np.array(b.size)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("run")
    write_demo_run(d, n_frames=3, spacing=SPACING)
    return d


@pytest.fixture(scope="module")
def exported(run_dir, tmp_path_factory):
    out = {}
    for fmt in FORMATS:
        folder = tmp_path_factory.mktemp(f"export_{fmt}")
        out[fmt] = (folder, export_run(run_dir, fmt, folder))
    return out


@pytest.fixture(scope="module")
def truth():
    """Dense noise-free samples of the true surface (spacing 5 mm) with their labels."""
    s, _ = demo_surfels(spacing=0.005)
    return s, cKDTree(s.position)


def test_run_folder_reads_back_the_map(run_dir):
    s, objects = demo_surfels(spacing=SPACING)
    run = RunFolder(run_dir)
    loaded = run.load_surfels()
    assert loaded.labelled
    np.testing.assert_array_equal(loaded.position, s.position)
    np.testing.assert_array_equal(loaded.semantic_instance, s.semantic_instance)
    np.testing.assert_array_equal(loaded.semantic_class, s.semantic_class)
    assert [o.name for o in run.objects()] == ["suitcase_1", "cup_2"]
    stamps, poses = run.trajectory()
    assert poses.shape == (3, 4, 4)
    dets = run.detections()
    assert [d.frame for d in dets] == [0, 1, 2]
    assert {f.target_id for f in dets[0].fused} == {1, 2}
    assert sorted(run.segmentation_frames("global")) == [0, 1, 2]


def test_scene_ply_has_colour_class_and_instance(exported, truth):
    folder, files = exported["ply"]
    scene, v = _ply_vertex_fields(folder / "scene.ply")
    assert {"red", "green", "blue", "class", "instance"} <= set(v.dtype.names)
    assert v["class"].dtype == np.int32 and v["instance"].dtype == np.int32
    # A second reader agrees on the vertex count.
    o3 = o3d.io.read_triangle_mesh(str(folder / "scene.ply"))
    assert len(o3.vertices) == len(scene.vertices) == len(v) > 1000
    # The file is gravity-aligned +Z up: the demo floor (map z = 0, normal +z) is level in it.
    T = _ply_map_to_export(folder / "scene.ply")
    np.testing.assert_allclose(T[:3, :3] @ [0, 0, 1], [0, 0, 1], atol=1e-3)
    scene.vertices = _to_map(folder / "scene.ply", scene.vertices)
    # Geometry: Poisson + trimming stays on the true surface (the floor and the two boxes).
    t_surf, t_tree = truth
    dist, nearest = t_tree.query(scene.vertices)
    assert np.quantile(dist, 0.95) < 0.01, "mesh vertices should lie within 1 cm of the true surface"
    # Labels: each vertex carries the label of the true surface it lies on (away from edges,
    # where the nearest surfel may be across the box/floor seam).
    clear = dist < 0.005
    for i, b in enumerate(DEMO_BOXES):
        lo, hi = _box(i)
        top = clear & np.all(np.abs(scene.vertices[:, :2] - np.array(b.center_xy)) < np.array(b.size[:2]) / 2 - 0.04, 1) \
            & (np.abs(scene.vertices[:, 2] - hi[2]) < 0.01)
        assert top.sum() > 3
        assert np.all(v["instance"][top] == b.object_id)
        assert np.all(v["class"][top] == class_id(b.class_name))
    floor = clear & (scene.vertices[:, 2] < 0.01) & (np.linalg.norm(scene.vertices[:, :2] - [0.7, -0.7], axis=1) < 0.2)
    assert floor.sum() > 10
    assert np.all(v["instance"][floor] == 0) and np.all(v["class"][floor] == -1)
    # Colour: the suitcase top is red, the floor grey.
    lo, hi = _box(0)
    top0 = clear & (np.abs(scene.vertices[:, 2] - hi[2]) < 0.01) & np.all(np.abs(scene.vertices[:, :2]) < 0.1, 1)
    rgb = np.stack([v["red"], v["green"], v["blue"]], 1).astype(int)
    assert np.all(rgb[top0, 0] > 150) and np.all(rgb[top0, 2] < 90)


def test_one_ply_per_object_matching_its_box(exported):
    folder, files = exported["ply"]
    for i, b in enumerate(DEMO_BOXES):
        path = folder / "objects" / f"{b.class_name}_{b.object_id}.ply"
        assert path in files
        mesh, v = _ply_vertex_fields(path)
        mesh.vertices = _to_map(path, mesh.vertices)
        # Triangles go to the majority vertex instance, so a few seam vertices may belong to the floor.
        assert np.mean(v["instance"] == b.object_id) > 0.9
        lo, hi = _box(i)
        np.testing.assert_allclose(mesh.vertices.min(0), lo, atol=0.035)
        np.testing.assert_allclose(mesh.vertices.max(0), hi, atol=0.035)


def test_glb_has_one_node_per_object_and_the_background(exported):
    folder, files = exported["glb"]
    scene = trimesh.load(folder / "scene.glb", process=False)
    assert isinstance(scene, trimesh.Scene)
    assert sorted(scene.graph.nodes_geometry) == ["background", "cup_2", "suitcase_1"]
    ply_folder, _ = exported["ply"]
    for b in DEMO_BOXES:
        node = scene.geometry[f"{b.class_name}_{b.object_id}"]
        inst = np.asarray(node.vertex_attributes["_instance"]).reshape(-1)
        cls = np.asarray(node.vertex_attributes["_class"]).reshape(-1)
        assert len(inst) == len(node.vertices)
        assert np.mean(inst == b.object_id) > 0.9
        assert np.mean(cls == class_id(b.class_name)) > 0.9
        # Same mesh as the PLY export of the object.
        ply, _ = _ply_vertex_fields(ply_folder / "objects" / f"{b.class_name}_{b.object_id}.ply")
        assert len(node.vertices) == len(ply.vertices)
    bg = scene.geometry["background"]
    assert np.mean(np.asarray(bg.vertex_attributes["_instance"]) == 0) > 0.95
    assert_valid_glb(folder / "scene.glb")


def test_objects_json_beside_the_export(exported):
    folder, _ = exported["glb"]
    doc = json.loads((folder / "objects.json").read_text())
    names = [o["mesh"]["name"] for o in doc["objects"]]
    assert names == ["suitcase_1", "cup_2"]
    scene = trimesh.load(folder / "scene.glb", process=False)
    for o in doc["objects"]:
        assert o["mesh"]["file"] == "scene.glb"
        assert o["mesh"]["vertices"] == len(scene.geometry[o["mesh"]["name"]].vertices)
        assert o["obb"]["extent"] == list(next(b.size for b in DEMO_BOXES if b.object_id == o["id"]))


def test_obj_export(exported):
    folder, files = exported["obj"]
    scene = trimesh.load(folder / "scene.obj", process=False, force="mesh")
    ply, _ = _ply_vertex_fields(exported["ply"][0] / "scene.ply")
    assert len(scene.faces) == len(ply.faces)
    assert (folder / "objects" / "suitcase_1.obj").is_file()


def test_labelled_surfel_point_cloud(exported):
    folder, _ = exported["ply"]
    s, _ = demo_surfels(spacing=SPACING)
    _, v = _ply_vertex_fields(folder / "surfels.ply")
    assert list(v.dtype.names) == ["x", "y", "z", "nx", "ny", "nz", "red", "green", "blue", "class", "instance"]
    xyz = _to_map(folder / "surfels.ply", np.stack([v["x"], v["y"], v["z"]], 1))
    np.testing.assert_allclose(xyz, s.position, atol=1e-5)
    np.testing.assert_array_equal(v["instance"], s.semantic_instance)
    np.testing.assert_array_equal(v["class"], s.semantic_class)
    pcd = o3d.io.read_point_cloud(str(folder / "surfels.ply"))
    R = _ply_map_to_export(folder / "surfels.ply")[:3, :3]
    np.testing.assert_allclose(np.asarray(pcd.normals) @ R, s.normal, atol=1e-6)
    np.testing.assert_allclose(np.asarray(pcd.colors), np.rint(s.color * 255) / 255, atol=1e-6)


def test_geometry_only_map_exports(tmp_path):
    run = tmp_path / "run"
    write_demo_run(run, n_frames=2, spacing=SPACING, labelled=False)
    assert not RunFolder(run).load_surfels().labelled
    files = export_run(run, "ply", tmp_path / "out" / "room.ply", with_points=True, with_objects=True)
    assert files == [tmp_path / "out" / n for n in ("room.ply", "room_objects.json", "room_surfels.ply")]
    scene, v = _ply_vertex_fields(files[0])
    assert len(scene.vertices) > 1000 and "class" not in v.dtype.names
    assert not (tmp_path / "out" / "objects").exists()
    _, pv = _ply_vertex_fields(tmp_path / "out" / "room_surfels.ply")
    assert "class" not in pv.dtype.names
    assert json.loads((tmp_path / "out" / "room_objects.json").read_text())["objects"] == []
    glb = export_run(run, "glb", tmp_path / "glb")[0]
    assert list(trimesh.load(glb, process=False).graph.nodes_geometry) == ["background"]
    assert_valid_glb(glb)


def test_out_file_writes_that_file_only(tmp_path, run_dir):
    """--out FILE: nothing beside it, even where an objects.json of the user's already sits."""
    mine = tmp_path / "objects.json"
    mine.write_text("the user's own file")
    files = export_run(run_dir, "glb", tmp_path / "desk.glb")
    assert files == [tmp_path / "desk.glb"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["desk.glb", "objects.json"]
    assert mine.read_text() == "the user's own file"
    assert_valid_glb(tmp_path / "desk.glb")


def test_side_files_only_when_asked_and_where_named(tmp_path, run_dir):
    files = export_run(run_dir, "obj", tmp_path / "a" / "desk.obj", with_points=tmp_path / "pts" / "cloud.ply",
                       with_objects=True)
    assert files == [tmp_path / "a" / "desk.obj", tmp_path / "a" / "desk_objects.json", tmp_path / "pts" / "cloud.ply"]
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == ["desk.obj", "desk_objects.json"]
    doc = json.loads((tmp_path / "a" / "desk_objects.json").read_text())
    assert [o["mesh"]["file"] for o in doc["objects"]] == ["desk.obj", "desk.obj"]


def test_folder_receives_the_documented_set(exported):
    folder, files = exported["ply"]
    assert sorted(str(p.relative_to(folder)) for p in files) == [
        "objects.json", "objects/cup_2.ply", "objects/suitcase_1.ply", "scene.ply", "surfels.ply"]
    folder, files = exported["glb"]
    assert sorted(p.name for p in files) == ["objects.json", "scene.glb", "surfels.ply"]


def test_existing_files_are_never_replaced_without_force(tmp_path, run_dir):
    target = tmp_path / "desk.glb"
    target.write_bytes(b"old")
    with pytest.raises(ExportExistsError, match=r"desk\.glb already exists.*--force"):
        export_run(run_dir, "glb", target)
    assert target.read_bytes() == b"old"
    # A side file that exists stops the export before the scene file is written.
    (tmp_path / "room_objects.json").write_text("{}")
    with pytest.raises(ExportExistsError, match="room_objects.json"):
        export_run(run_dir, "ply", tmp_path / "room.ply", with_objects=True)
    assert not (tmp_path / "room.ply").exists()
    # In a folder export a per-object file counts too, and nothing else is written.
    (tmp_path / "f" / "objects").mkdir(parents=True)
    (tmp_path / "f" / "objects" / "cup_2.ply").write_text("mine")
    with pytest.raises(ExportExistsError, match=r"cup_2\.ply"):
        export_run(run_dir, "ply", tmp_path / "f")
    assert sorted(p.name for p in (tmp_path / "f").rglob("*")) == ["cup_2.ply", "objects"]
    # --force replaces.
    files = export_run(run_dir, "glb", target, force=True)
    assert files == [target] and target.read_bytes()[:4] == b"glTF"
    assert_valid_glb(target)


def test_cli_refuses_to_overwrite_and_names_the_file(tmp_path, run_dir, capsys):
    from objectfusion.cli import main

    (tmp_path / "desk.glb").write_bytes(b"old")
    assert main(["export", str(run_dir), "--format", "glb", "--out", str(tmp_path / "desk.glb")]) == 2
    err = capsys.readouterr().err
    assert str(tmp_path / "desk.glb") in err and "--force" in err


def test_ball_pivoting_also_exports(tmp_path, run_dir):
    from objectfusion.export import ExportConfig, MeshingConfig

    files = export_run(run_dir, "ply", tmp_path, ExportConfig(meshing=MeshingConfig(method="ball_pivoting")))
    scene, v = _ply_vertex_fields(files[0])
    assert len(scene.faces) > 1000 and "instance" in v.dtype.names


def test_bad_input_errors_name_the_problem(tmp_path, run_dir):
    with pytest.raises(ValueError, match="ply, glb, obj"):
        export_run(run_dir, "stl", tmp_path)
    with pytest.raises(ValueError, match=r"\.glb"):
        export_run(run_dir, "glb", tmp_path / "scene.ply")
    (tmp_path / "empty").mkdir()
    with pytest.raises(RunFolderError, match="is not a run folder"):
        export_run(tmp_path / "empty", "ply", tmp_path / "o")
    with pytest.raises(RunFolderError, match="does not exist"):
        RunFolder(tmp_path / "nope")
    (tmp_path / "empty" / "summary.json").write_text('{"status": "failed"}')
    with pytest.raises(RunFolderError, match="map.surfels"):
        export_run(tmp_path / "empty", "ply", tmp_path / "o")
    (tmp_path / "empty" / "objects.json").write_text('{"objects": [{"id": 1, "class_name": "cup"}]}')
    with pytest.raises(RunFolderError, match=r"objects.json: objects\[0\]: missing field 'class_id'"):
        RunFolder(tmp_path / "empty").objects()
    with pytest.raises(RunFolderError, match="trajectory.txt"):
        RunFolder(tmp_path / "empty").trajectory()


def test_transfer_labels_takes_the_nearest_surfel():
    s = SurfelArrays(np.array([[0, 0, 0], [1, 0, 0], [0, 2, 0]], np.float32), np.zeros((3, 3), np.float32),
                     np.zeros((3, 3), np.float32), np.ones(3, np.float32), np.ones(3, np.float32),
                     np.array([5, 7, -1], np.int32), np.array([1, 2, 0], np.int32))
    cls, inst = transfer_labels(np.array([[0.4, 0.0, 0.0], [0.6, 0.1, 0.0], [0.0, 1.5, 0.3]]), s)
    assert cls.tolist() == [5, 7, -1] and inst.tolist() == [1, 2, 0]


def test_face_majority_and_submesh():
    faces = np.array([[0, 1, 2], [1, 2, 3], [2, 3, 4]])
    labels = np.array([1, 1, 0, 0, 2])
    assert face_majority(faces, labels).tolist() == [1, 0, 0]
    m = SurfelMesh(np.arange(15, dtype=float).reshape(5, 3), faces, np.zeros((5, 3), np.uint8), np.zeros((5, 3)))
    sub, used = submesh(m, np.array([False, True, True]))
    assert used.tolist() == [1, 2, 3, 4]
    np.testing.assert_array_equal(sub.vertices[sub.faces], m.vertices[faces[1:]])


def test_objects_missing_from_objects_json_are_derived_from_the_labels():
    s, records = demo_surfels(spacing=0.05)
    derived = objects_from_labels(s, records[:1])
    assert [o.id for o in derived] == [1, 2]
    cup = derived[1]
    assert cup.class_name == "cup" and cup.n_surfels == int(np.sum(s.semantic_instance == 2))
    np.testing.assert_allclose(cup.aabb_max, [0.61, 0.41, 0.15], atol=1e-6)


def test_surfel_ply_header_is_exact():
    s, _ = demo_surfels(spacing=0.5, labelled=False)
    data = surfel_ply_bytes(s)
    header, body = data.split(b"end_header\n", 1)
    assert f"element vertex {len(s)}".encode() in header
    assert len(body) == len(s) * (9 * 4 - 3 * 3)  # 6 float32 + 3 uchar per surfel


def test_labels_from_the_labellers_channels_when_no_semantic_channels():
    """A live map carries only the labeller's channels; the per-surfel class / instance then follow
    the labeller's rule (top label with probability >= min_probability, else none)."""
    import torch

    from objectfusion.labelling.map_channels import ensure_label_channels, label_state
    from surfels.map import SurfelMap

    m = SurfelMap(8)
    ensure_label_channels(m)
    m.append(torch.zeros(3, 3), torch.zeros(3, 3), torch.zeros(3, 3), torch.ones(3), torch.ones(3), 0)
    st = label_state(m)
    st.top[:] = torch.tensor([[41], [255], [28]], dtype=torch.uint8)  # cup, none, suitcase
    st.top_p[:] = torch.tensor([[0.9], [0.9], [0.2]], dtype=torch.float16)  # the suitcase is unsure
    st.instance[:] = torch.tensor([[4], [0], [5]], dtype=torch.int32)
    s = SurfelArrays.from_map(m)
    assert s.semantic_class.tolist() == [41, -1, -1]
    assert s.semantic_instance.tolist() == [4, 0, 0]


def test_cli_options_that_do_not_apply_are_refused(tmp_path, run_dir, capsys):
    from objectfusion.cli import main

    assert main(["export", str(run_dir), "--format", "glb", "--up", "z", "--out", str(tmp_path / "a.glb")]) == 2
    assert "+Y up" in capsys.readouterr().err
    assert main(["export", str(run_dir), "--format", "ply", "--boxes", "--out", str(tmp_path / "a.ply")]) == 2
    assert "--boxes" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())
    assert main(["export", str(run_dir), "--format", "obj", "--up", "y", "--with-objects",
                 "--out", str(tmp_path / "a.obj")]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.obj", "a_objects.json"]
    assert json.loads((tmp_path / "a_objects.json").read_text())["frame"]["up_axis"] == "+Y"
