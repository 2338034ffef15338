"""Semantic labels on a mesh: per-vertex class / instance from the nearest surfel, and the split of
the mesh into one piece per object plus the background."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np
from scipy.spatial import cKDTree

from detection.vocabulary import class_name as coco_class_name
from objectfusion.export.meshing import SurfelMesh
from objectfusion.run_folder.read import ObjectRecord, OrientedBox, SurfelArrays


@dataclass
class LabelledMesh:
    """A mesh with per-vertex labels: vertex_class (V,) int32 COCO-80 id (-1 = none) and
    vertex_instance (V,) int32 object id (0 = none); both None for a geometry-only map."""

    mesh: SurfelMesh
    vertex_class: Optional[np.ndarray] = None
    vertex_instance: Optional[np.ndarray] = None

    @property
    def labelled(self) -> bool:
        return self.vertex_class is not None


def transfer_labels(vertices: np.ndarray, surfels: SurfelArrays) -> tuple[np.ndarray, np.ndarray]:
    """Class and instance of the nearest surfel (KD-tree) for each vertex (V, 3) world frame."""
    if not surfels.labelled:
        raise ValueError("transfer_labels: the surfel map has no semantic_class / semantic_instance channels")
    _, idx = cKDTree(surfels.position).query(vertices, k=1, workers=-1)
    return surfels.semantic_class[idx].astype(np.int32), surfels.semantic_instance[idx].astype(np.int32)


def label_mesh(mesh: SurfelMesh, surfels: SurfelArrays) -> LabelledMesh:
    """Attach nearest-surfel labels to ``mesh`` (no labels when the map has none)."""
    if not surfels.labelled:
        return LabelledMesh(mesh)
    if len(mesh.vertices) == 0:
        return LabelledMesh(mesh, np.zeros(0, np.int32), np.zeros(0, np.int32))
    cls, inst = transfer_labels(mesh.vertices, surfels)
    return LabelledMesh(mesh, cls, inst)


def face_majority(faces: np.ndarray, vertex_labels: np.ndarray) -> np.ndarray:
    """(F,) label of each triangle: the label two of its three vertices share, else its first vertex's."""
    a, b, c = (vertex_labels[faces[:, k]] for k in range(3))
    return np.where(b == c, b, a)


def submesh(mesh: SurfelMesh, face_mask: np.ndarray) -> tuple[SurfelMesh, np.ndarray]:
    """The triangles where ``face_mask`` holds, with only the vertices they use.

    Returns (mesh, vertex_index) where vertex_index (V',) maps new vertices to the old ones.
    """
    faces = mesh.faces[face_mask]
    used = np.unique(faces.reshape(-1))
    remap = np.full(len(mesh.vertices), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return SurfelMesh(mesh.vertices[used], remap[faces], mesh.vertex_colors[used], mesh.vertex_normals[used]), used


@dataclass
class MeshPart:
    """One named piece of the labelled scene: an object (record set) or the background (record None)."""

    name: str
    mesh: SurfelMesh
    vertex_class: Optional[np.ndarray]
    vertex_instance: Optional[np.ndarray]
    record: Optional[ObjectRecord] = None


def split_parts(labelled: LabelledMesh, objects: list[ObjectRecord]) -> list[MeshPart]:
    """The background first, then one part per object that owns at least one triangle.

    A triangle belongs to the object its majority vertex instance names; triangles of instance 0
    or of an instance without an object record are background.
    """
    m = labelled.mesh
    if not labelled.labelled or not objects:
        return [MeshPart("background", m, labelled.vertex_class, labelled.vertex_instance)]
    face_inst = face_majority(m.faces, labelled.vertex_instance)
    ids = np.array([o.id for o in objects], dtype=np.int64)
    background = ~np.isin(face_inst, ids)
    parts = []
    for name, mask, rec in [("background", background, None)] + [(o.name, face_inst == o.id, o) for o in objects]:
        if rec is not None and not mask.any():
            continue
        sub, used = submesh(m, mask)
        parts.append(MeshPart(name, sub, labelled.vertex_class[used], labelled.vertex_instance[used], rec))
    return parts


def objects_from_labels(surfels: SurfelArrays, known: list[ObjectRecord]) -> list[ObjectRecord]:
    """``known`` plus a record for every instance id of the map that ``known`` lacks.

    A derived record takes the majority class of its surfels, score 0, and its axis-aligned box.
    Lets a map whose objects.json is missing (or stale) still export one mesh per object.
    """
    if not surfels.labelled:
        return list(known)
    have = {o.id for o in known}
    inst = surfels.semantic_instance
    out = list(known)
    for oid in np.unique(inst[inst > 0]):
        if int(oid) in have:
            continue
        sel = inst == oid
        classes, counts = np.unique(surfels.semantic_class[sel], return_counts=True)
        cid = int(classes[np.argmax(counts)])
        try:
            cname = coco_class_name(cid) if cid >= 0 else "object"
        except (IndexError, KeyError, ValueError):
            cname = "object"
        pts = surfels.position[sel].astype(np.float64)
        lo, hi = pts.min(0), pts.max(0)
        out.append(ObjectRecord(int(oid), cname, cid, 0.0, int(sel.sum()), pts.mean(0), lo, hi,
                                OrientedBox((lo + hi) / 2, hi - lo, np.eye(3))))
    return sorted(out, key=lambda o: o.id)
