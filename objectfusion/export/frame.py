"""Carry a map-frame export (meshes, object records, surfels) into the export frame.

``T`` is the 4x4 rigid map -> export transform of ``objectfusion.export.gravity.export_frame``.
``frame_metadata`` is the record of it that every exported file carries.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from objectfusion.export.gravity import UpEstimate
from objectfusion.export.labelled_mesh import LabelledMesh, MeshPart
from objectfusion.export.meshing import SurfelMesh
from objectfusion.run_folder.read import ObjectRecord, OrientedBox, SurfelArrays


def apply(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 3) points through the 4x4 rigid transform ``T``."""
    return np.asarray(points, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]


def transform_mesh(T: np.ndarray, mesh: SurfelMesh) -> SurfelMesh:
    return SurfelMesh(apply(T, mesh.vertices), mesh.faces, mesh.vertex_colors, mesh.vertex_normals @ T[:3, :3].T)


def transform_labelled(T: np.ndarray, labelled: LabelledMesh) -> LabelledMesh:
    return LabelledMesh(transform_mesh(T, labelled.mesh), labelled.vertex_class, labelled.vertex_instance)


def transform_surfels(T: np.ndarray, surfels: SurfelArrays) -> SurfelArrays:
    return replace(surfels, position=apply(T, surfels.position).astype(np.float32),
                   normal=(surfels.normal.astype(np.float64) @ T[:3, :3].T).astype(np.float32))


def transform_record(T: np.ndarray, record: ObjectRecord, surfel_points: np.ndarray | None = None) -> ObjectRecord:
    """The record in the export frame. The axis-aligned box is the one of the object's surfels
    ``surfel_points`` (export frame) when given, else of the transformed old box's corners."""
    R = T[:3, :3]
    box = record.box()
    obb = None if record.obb is None else OrientedBox(apply(T, box.center[None])[0], box.extent.copy(), R @ box.rotation)
    if surfel_points is not None and len(surfel_points):
        lo, hi = surfel_points.min(0).astype(np.float64), surfel_points.max(0).astype(np.float64)
    else:
        lo_hi = np.stack([record.aabb_min, record.aabb_max])
        corners = np.array([[lo_hi[(k >> a) & 1, a] for a in range(3)] for k in range(8)])
        c = apply(T, corners)
        lo, hi = c.min(0), c.max(0)
    return replace(record, center=apply(T, np.asarray(record.center)[None])[0], aabb_min=lo, aabb_max=hi, obb=obb)


def transform_records(T: np.ndarray, records: list[ObjectRecord], surfels_export: SurfelArrays) -> list[ObjectRecord]:
    out = []
    for r in records:
        pts = None
        if surfels_export.labelled:
            pts = surfels_export.position[surfels_export.semantic_instance == r.id]
        out.append(transform_record(T, r, pts))
    return out


def transform_parts(T: np.ndarray, parts: list[MeshPart], records: list[ObjectRecord]) -> list[MeshPart]:
    """Parts in the export frame, each object part holding its export-frame record."""
    by_id = {r.id: r for r in records}
    return [MeshPart(p.name, transform_mesh(T, p.mesh), p.vertex_class, p.vertex_instance,
                     None if p.record is None else by_id[p.record.id]) for p in parts]


def frame_metadata(T: np.ndarray, up_axis: str, up: UpEstimate) -> dict:
    """What every exported file records about its frame (JSON-ready)."""
    return {
        "units": "m",
        # "none": the map frame kept as it is (not gravity-aligned).
        "up_axis": "none" if up_axis == "none" else f"+{up_axis.upper()}",
        "map_frame": "the run's map frame (map.surfels, trajectory.txt, objects.json of the run)",
        "map_to_export": [[float(v) for v in row] for row in T],
        "up": up.to_dict(),
    }
