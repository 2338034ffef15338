"""File writers: trimesh for PLY meshes and GLB; numpy for OBJ and the labelled surfel PLY.

All geometry arrives in the export frame (``objectfusion.export.frame``); every file records the
frame and the map -> export transform:

- GLB (glTF 2.0, +Y up, metres): ``asset.extras.objectfusion`` holds the frame; one node per
  object, its translation at the object's centre and its mesh in local coordinates, with name,
  class, class id, score, target id and surfel count in the node's ``extras``; one ``background``
  node; optional wireframe box nodes (``<name>_box``, LINES) as children of their object. glTF
  admits application attributes only with a leading underscore and has no int32 vertex component
  type, so labels are ``_class`` / ``_instance`` float32 accessors (exact for ids < 2^24).
- PLY meshes: vertex properties ``class`` (int32, COCO-80 id, -1 = none) and ``instance`` (int32,
  object id, 0 = none) beside x, y, z, nx, ny, nz, red, green, blue, alpha; the frame and one line
  per object in ``comment objectfusion ...`` header lines.
- OBJ: vertex colours (``v x y z r g b``); one group (``o`` / ``g``) per object and the background,
  each preceded by a ``# objectfusion object ...`` comment; the frame in the header comment.
"""

from __future__ import annotations

import io
import json
import struct
from pathlib import Path
from typing import Optional

import numpy as np
import trimesh

from objectfusion.export.labelled_mesh import MeshPart
from objectfusion.export.meshing import SurfelMesh
from objectfusion.run_folder.read import ObjectRecord, SurfelArrays
from surfels.trajectory import atomic_write_text

# The 12 edges of a box as corner index pairs (corner k has signs of bits 0, 1, 2: OrientedBox.corners).
BOX_EDGES = np.array([[0, 1], [2, 3], [4, 5], [6, 7], [0, 2], [1, 3], [4, 6], [5, 7], [0, 4], [1, 5], [2, 6], [3, 7]])


def object_extras(record: ObjectRecord) -> dict:
    """What a node / group says about its object (JSON-ready)."""
    return {"name": record.name, "class_name": record.class_name, "class_id": int(record.class_id),
            "score": float(record.score), "target_id": int(record.id), "n_surfels": int(record.n_surfels),
            "center": [float(v) for v in record.center]}


def to_trimesh(mesh: SurfelMesh, vertex_class: np.ndarray | None = None,
               vertex_instance: np.ndarray | None = None, offset: Optional[np.ndarray] = None) -> trimesh.Trimesh:
    """A trimesh.Trimesh with vertex colours, normals and (when given) class / instance attributes;
    ``offset`` (3,) is subtracted from the vertices (local coordinates of a node)."""
    rgba = np.concatenate([mesh.vertex_colors, np.full((len(mesh.vertices), 1), 255, np.uint8)], axis=1)
    v = mesh.vertices if offset is None else mesh.vertices - offset
    tm = trimesh.Trimesh(vertices=v, faces=mesh.faces, vertex_normals=mesh.vertex_normals,
                         vertex_colors=rgba, process=False)
    if vertex_class is not None:
        tm.vertex_attributes["class"] = np.asarray(vertex_class, dtype=np.int32)
        tm.vertex_attributes["instance"] = np.asarray(vertex_instance, dtype=np.int32)
    return tm


def frame_comment_lines(frame: dict) -> list[str]:
    """Header comment lines (without the comment marker) recording the export frame."""
    T = np.asarray(frame["map_to_export"], dtype=np.float64).reshape(-1)
    return [f"objectfusion frame up={frame['up_axis']} units=m up_source={frame['up']['source']}",
            "objectfusion map_to_export (4x4 row-major) " + " ".join(f"{v:.9g}" for v in T)]


def object_comment(record: ObjectRecord) -> str:
    c = record.center
    return (f"objectfusion object name={record.name} class={record.class_name.replace(' ', '_')} "
            f"class_id={record.class_id} score={record.score:.4f} target_id={record.id} "
            f"surfels={record.n_surfels} center={c[0]:.6f},{c[1]:.6f},{c[2]:.6f}")


def _ply_with_comments(data: bytes, comments: list[str]) -> bytes:
    """Insert ``comment`` lines after the PLY ``format`` line."""
    head, sep, body = data.partition(b"end_header\n")
    lines = head.decode("ascii").split("\n")
    k = next(i for i, line in enumerate(lines) if line.startswith("format ")) + 1
    lines[k:k] = [f"comment {c}" for c in comments]
    return "\n".join(lines).encode("ascii") + sep + body


def write_ply_mesh(path: Path, mesh: SurfelMesh, vertex_class=None, vertex_instance=None,
                   frame: Optional[dict] = None, records: tuple = ()) -> Path:
    """Binary PLY mesh with colour, normals, label properties and frame / object comments."""
    tm = to_trimesh(mesh, vertex_class, vertex_instance)
    data = trimesh.exchange.ply.export_ply(tm, encoding="binary", vertex_normal=True, include_attributes=True)
    comments = (frame_comment_lines(frame) if frame else []) + [object_comment(r) for r in records]
    _write_bytes(path, _ply_with_comments(data, comments))
    return path


def _rows(fmt: str, arr: np.ndarray) -> str:
    buf = io.StringIO()
    np.savetxt(buf, arr, fmt=fmt)
    return buf.getvalue()


def obj_text(parts: list[MeshPart], frame: Optional[dict] = None) -> str:
    """Wavefront OBJ of the parts: shared vertex list (with colours and normals), one ``o``/``g``
    group per part, ``# objectfusion ...`` comments for the frame and each object."""
    out = ["# ObjectFusion export"] + [f"# {c}" for c in (frame_comment_lines(frame) if frame else [])]
    parts = [p for p in parts if len(p.mesh.faces)]
    verts = [np.column_stack([p.mesh.vertices, p.mesh.vertex_colors / 255.0]) for p in parts]
    norms = [p.mesh.vertex_normals for p in parts]
    out.append(_rows("v %.6f %.6f %.6f %.4f %.4f %.4f", np.concatenate(verts)) if verts else "")
    out.append(_rows("vn %.5f %.5f %.5f", np.concatenate(norms)) if norms else "")
    base = 1
    for p in parts:
        if p.record is not None:
            out.append(f"# {object_comment(p.record)}")
        out += [f"o {p.name}", f"g {p.name}"]
        f = p.mesh.faces + base
        out.append(_rows("f %d//%d %d//%d %d//%d", np.repeat(f, 2, axis=1)))
        base += len(p.mesh.vertices)
    return "\n".join(s.rstrip("\n") for s in out if s) + "\n"


def write_obj(path: Path, parts: list[MeshPart], frame: Optional[dict] = None) -> Path:
    _write_bytes(path, obj_text(parts, frame).encode())
    return path


def box_wireframe(record: ObjectRecord, origin: np.ndarray) -> trimesh.path.Path3D:
    """The object's oriented box as 12 line segments, relative to ``origin`` (3,)."""
    corners = record.box().corners() - origin
    return trimesh.load_path(corners[BOX_EDGES])


def write_glb_scene(path: Path, parts: list[MeshPart], frame: Optional[dict] = None, boxes: bool = False) -> Path:
    """A GLB scene: one node per part at its object's centre (local mesh), the background at the
    origin, optional box wireframe children, labels and records in ``extras`` (module docstring)."""
    scene = trimesh.Scene()
    node_extras: dict[str, dict] = {}
    for part in parts:
        if len(part.mesh.faces) == 0:
            continue
        rec = part.record
        origin = np.zeros(3) if rec is None else np.asarray(rec.center, dtype=np.float64)
        tm = to_trimesh(part.mesh, part.vertex_class, part.vertex_instance, offset=origin)
        scene.add_geometry(tm, node_name=part.name, geom_name=part.name,
                           transform=trimesh.transformations.translation_matrix(origin))
        if rec is None:
            node_extras[part.name] = {"name": part.name, "kind": "background"}
            continue
        node_extras[part.name] = {"kind": "object", **object_extras(rec)}
        if boxes:
            box_name = f"{part.name}_box"
            scene.add_geometry(box_wireframe(rec, origin), node_name=box_name, geom_name=box_name,
                               parent_node_name=part.name)
            b = rec.box()
            node_extras[box_name] = {"kind": "box", "object": part.name, "extent": [float(v) for v in b.extent],
                                     "center": [float(v) for v in b.center]}
    data = scene.export(file_type="glb")
    _write_bytes(path, patch_glb(data, node_extras, {"objectfusion": frame} if frame else None))
    return path


def read_glb_json(data: bytes) -> tuple[dict, bytes]:
    """(JSON chunk as a dict, BIN chunk bytes) of a GLB file's bytes."""
    magic, version, length = struct.unpack("<4sII", data[:12])
    if magic != b"glTF" or version != 2:
        raise ValueError("not a glTF 2.0 binary (GLB)")
    n, kind = struct.unpack("<I4s", data[12:20])
    doc = json.loads(data[20:20 + n])
    rest = data[20 + n:]
    binary = b""
    if len(rest) >= 8:
        m, _ = struct.unpack("<I4s", rest[:8])
        binary = rest[8:8 + m]
    return doc, binary


def patch_glb(data: bytes, node_extras: dict[str, dict], asset_extras: Optional[dict]) -> bytes:
    """Set node ``extras`` by node name and ``asset.extras``; nodes whose matrix is a pure
    translation get ``translation`` instead (what the spec and DCC tools read most simply)."""
    doc, binary = read_glb_json(data)
    for node in doc.get("nodes", []):
        if node.get("name") in node_extras:
            node["extras"] = node_extras[node["name"]]
        M = node.get("matrix")
        if M is not None:
            M = np.asarray(M, dtype=np.float64).reshape(4, 4).T  # glTF matrices are column-major
            if np.allclose(M[:3, :3], np.eye(3)) and np.allclose(M[3], [0, 0, 0, 1]):
                del node["matrix"]
                if np.any(M[:3, 3] != 0):
                    node["translation"] = [float(v) for v in M[:3, 3]]
    _set_buffer_view_targets(doc)
    _scan_material(doc)
    doc.setdefault("asset", {})["generator"] = "ObjectFusion export (trimesh)"
    if asset_extras:
        doc["asset"]["extras"] = asset_extras
    js = json.dumps(doc, separators=(",", ":")).encode()
    js += b" " * (-len(js) % 4)
    binary += b"\0" * (-len(binary) % 4)
    chunks = struct.pack("<I4s", len(js), b"JSON") + js
    if binary:
        chunks += struct.pack("<I4s", len(binary), b"BIN\0") + binary
    return struct.pack("<4sII", b"glTF", 2, 12 + len(chunks)) + chunks


def _scan_material(doc: dict) -> None:
    """Give the triangle primitives that have none a material fit for a colour scan: vertex colours
    as they are (white, non-metallic, rough; glTF's default material is fully metallic, which
    shows the colours dark) and double-sided (a scan is open surfaces seen from either side)."""
    prims = [p for m in doc.get("meshes", []) for p in m.get("primitives", [])
             if p.get("mode", 4) == 4 and "material" not in p]
    if not prims:
        return
    materials = doc.setdefault("materials", [])
    materials.append({"name": "objectfusion_scan", "doubleSided": True,
                      "pbrMetallicRoughness": {"baseColorFactor": [1.0, 1.0, 1.0, 1.0], "metallicFactor": 0.0,
                                               "roughnessFactor": 1.0}})
    for p in prims:
        p["material"] = len(materials) - 1


def _set_buffer_view_targets(doc: dict) -> None:
    """bufferView.target for vertex (ARRAY_BUFFER) and index (ELEMENT_ARRAY_BUFFER) data, which the
    Khronos validator asks for and trimesh leaves out."""
    views, accessors = doc.get("bufferViews", []), doc.get("accessors", [])
    for mesh in doc.get("meshes", []):
        for prim in mesh.get("primitives", []):
            pairs = [(a, 34962) for a in prim.get("attributes", {}).values()]
            if "indices" in prim:
                pairs.append((prim["indices"], 34963))
            for acc, target in pairs:
                view = accessors[acc].get("bufferView")
                if view is not None:
                    views[view]["target"] = target


def surfel_ply_bytes(surfels: SurfelArrays, comments: tuple[str, ...] = ()) -> bytes:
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
    header = ["ply", "format binary_little_endian 1.0", "comment ObjectFusion surfel map (metres)"]
    header += [f"comment {c}" for c in comments]
    header.append(f"element vertex {len(surfels)}")
    header += [f"property {ply_type[t]} {n}" for n, t in fields]
    header.append("end_header")
    return ("\n".join(header) + "\n").encode("ascii") + rows.tobytes()


def write_surfel_ply(path: Path, surfels: SurfelArrays, frame: Optional[dict] = None) -> Path:
    _write_bytes(path, surfel_ply_bytes(surfels, tuple(frame_comment_lines(frame)) if frame else ()))
    return path


def write_objects_json(path: Path, parts: list[MeshPart], objects: list, mesh_files: dict[str, str],
                       frame: Optional[dict] = None) -> Path:
    """objects.json of the export: the object records in the export frame (the same frame as the
    exported files, ``frame``), each with its exported mesh name, file and size."""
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
    doc = {"frame": frame, "objects": rows,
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
