"""File writers: trimesh for the mesh formats (PLY, GLB, OBJ); numpy for the labelled surfel PLY.

Label attributes:
- PLY meshes: vertex properties ``class`` (int32, COCO-80 id, -1 = none) and ``instance``
  (int32, object id, 0 = none) beside x, y, z, nx, ny, nz, red, green, blue, alpha.
- GLB: glTF allows application attributes only with a leading underscore and has no int32 vertex
  component type, so they are ``_class`` / ``_instance`` float32 accessors (exact for ids < 2^24).
- OBJ has no vertex attributes beyond colour: labels are in the node / file names and objects.json.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import trimesh

from objectfusion.export.labelled_mesh import MeshPart
from objectfusion.export.meshing import SurfelMesh
from objectfusion.run_folder.read import SurfelArrays
from surfels.trajectory import atomic_write_text


def to_trimesh(mesh: SurfelMesh, vertex_class: np.ndarray | None = None,
               vertex_instance: np.ndarray | None = None) -> trimesh.Trimesh:
    """A trimesh.Trimesh with vertex colours, normals and (when given) class / instance attributes."""
    rgba = np.concatenate([mesh.vertex_colors, np.full((len(mesh.vertices), 1), 255, np.uint8)], axis=1)
    tm = trimesh.Trimesh(vertices=mesh.vertices, faces=mesh.faces, vertex_normals=mesh.vertex_normals,
                         vertex_colors=rgba, process=False)
    if vertex_class is not None:
        tm.vertex_attributes["class"] = np.asarray(vertex_class, dtype=np.int32)
        tm.vertex_attributes["instance"] = np.asarray(vertex_instance, dtype=np.int32)
    return tm


def write_mesh(path: Path, mesh: SurfelMesh, vertex_class=None, vertex_instance=None) -> Path:
    """One mesh file, format from the suffix (.ply binary with label properties, .obj, .glb)."""
    tm = to_trimesh(mesh, vertex_class, vertex_instance)
    suffix = path.suffix.lower()
    if suffix == ".ply":
        data = trimesh.exchange.ply.export_ply(tm, encoding="binary", vertex_normal=True, include_attributes=True)
    elif suffix == ".obj":
        data = trimesh.exchange.obj.export_obj(tm, include_normals=True, include_color=True)
    elif suffix == ".glb":
        data = trimesh.Scene(tm).export(file_type="glb")
    else:
        raise ValueError(f"write_mesh: unsupported mesh format {suffix!r} for {path}; expected .ply, .obj or .glb")
    _write_bytes(path, data if isinstance(data, bytes) else data.encode())
    return path


def write_glb_scene(path: Path, parts: list[MeshPart]) -> Path:
    """A GLB scene with one node per part (``background``, ``<class>_<id>``...), labels as
    ``_class`` / ``_instance`` vertex attributes and the object record in the node's extras."""
    scene = trimesh.Scene()
    for part in parts:
        if len(part.mesh.faces) == 0:
            continue
        tm = to_trimesh(part.mesh, part.vertex_class, part.vertex_instance)
        if part.record is not None:
            tm.metadata["extras"] = {"id": part.record.id, "class_name": part.record.class_name,
                                     "class_id": part.record.class_id, "score": part.record.score}
        scene.add_geometry(tm, node_name=part.name, geom_name=part.name)
    _write_bytes(path, scene.export(file_type="glb"))
    return path


def surfel_ply_bytes(surfels: SurfelArrays) -> bytes:
    """Binary little-endian PLY of the raw surfels: x y z nx ny nz (float32), red green blue
    (uchar), and class instance (int32) when the map is labelled; readable by open3d, trimesh,
    CloudCompare and MeshLab."""
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4"),
              ("red", "u1"), ("green", "u1"), ("blue", "u1")]
    if surfels.labelled:
        fields += [("class", "<i4"), ("instance", "<i4")]
    rows = np.empty(len(surfels), dtype=fields)
    for k, name in enumerate("xyz"):
        rows[name] = surfels.position[:, k]
        rows["n" + name] = surfels.normal[:, k]
    rgb = np.clip(np.rint(surfels.color * 255.0), 0, 255).astype(np.uint8)
    for k, name in enumerate(("red", "green", "blue")):
        rows[name] = rgb[:, k]
    if surfels.labelled:
        rows["class"] = surfels.semantic_class
        rows["instance"] = surfels.semantic_instance
    ply_type = {"<f4": "float", "u1": "uchar", "<i4": "int"}
    header = ["ply", "format binary_little_endian 1.0", "comment ObjectFusion surfel map (world frame, metres)",
              f"element vertex {len(surfels)}"]
    header += [f"property {ply_type[t]} {n}" for n, t in fields]
    header.append("end_header")
    return ("\n".join(header) + "\n").encode("ascii") + rows.tobytes()


def write_surfel_ply(path: Path, surfels: SurfelArrays) -> Path:
    _write_bytes(path, surfel_ply_bytes(surfels))
    return path


def write_objects_json(path: Path, parts: list[MeshPart], objects: list, mesh_files: dict[str, str]) -> Path:
    """objects.json beside the export: the run's records plus the exported mesh name, file and size."""
    by_name = {p.name: p for p in parts}
    rows = []
    for o in objects:
        d = o.to_dict()
        part = by_name.get(o.name)
        d["mesh"] = None if part is None else {
            "name": o.name, "file": mesh_files.get(o.name), "vertices": int(len(part.mesh.vertices)),
            "faces": int(len(part.mesh.faces))}
        rows.append(d)
    bg = by_name.get("background")
    doc = {"objects": rows,
           "background": None if bg is None else {"name": "background", "file": mesh_files.get("background"),
                                                  "vertices": int(len(bg.mesh.vertices)),
                                                  "faces": int(len(bg.mesh.faces))}}
    atomic_write_text(path, json.dumps(doc, indent=2) + "\n")
    return path


def _write_bytes(path: Path, data: bytes) -> None:
    # Write beside and rename, so a viewer never reads half a file.
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    tmp.replace(path)
