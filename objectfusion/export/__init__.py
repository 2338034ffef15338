"""Export a run's surfel map as labelled meshes (PLY / GLB / OBJ / USD) and a labelled point cloud.

``export_run(run_dir, fmt, out_path)`` is what ``objectfusion export DIR --format F --out PATH`` calls.
Only named paths are written (``objectfusion.export.paths``): ``out_path`` ending in ``.<fmt>`` is
that one file (the labelled point cloud and objects.json only with ``with_points`` /
``with_objects``); a folder receives the set ``FOLDER_SET``. An existing file is replaced only
with ``force``.

Everything is written in one gravity-aligned export frame (``objectfusion.export.gravity``): glTF
+Y up, the others +Z up unless ``up_axis="y"``, metres; each file records the map -> export
transform (``objectfusion.export.frame.frame_metadata``). Files:

- the scene (``scene.<fmt>`` in a folder): the whole mesh. PLY: per-vertex colour plus ``class`` /
  ``instance`` int32 vertex properties and one comment per object. GLB: one node per object
  (``<class>_<id>``) at its centre with a local mesh and its record in ``extras``, one
  ``background`` node, optional box wireframes. OBJ: vertex colours, one group per object. USD
  (usd / usda / usdz): labelled object prims (``objectfusion.export.usd_writer``).
- ``objects/<class>_<id>.<fmt>`` (ply, obj; folder only): one mesh per object (export frame).
- objects.json: the object records in the export frame plus each object's exported mesh.
- the point cloud (``surfels.ply``): the raw surfels, x y z nx ny nz red green blue class instance.

A geometry-only map (no semantic channels) exports the mesh, a background-only scene and the
point cloud without the label properties.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Optional

import numpy as np

from objectfusion.export.config import ExportConfig, MeshingConfig
from objectfusion.export.labelled_mesh import (LabelledMesh, MeshPart, label_mesh, objects_from_labels,
                                               split_parts, transfer_labels)
from objectfusion.export.meshing import MeshingError, SurfelMesh, mesh_surfels
from objectfusion.export.paths import (FOLDER_SET, SCENE_GRAPH_FORMATS, ExportError, ExportExistsError, SideFile, plan_paths,
                                       refuse_existing)
from objectfusion.export.frame import (frame_metadata, transform_labelled, transform_parts, transform_records,
                                       transform_surfels)
from objectfusion.export.gravity import UP_METHODS, UpMethod, estimate_up, export_frame, ground_truth_up
from objectfusion.export.usd_writer import USD_FORMATS, require_usd, write_usd
from objectfusion.export.writers import (write_glb_scene, write_obj, write_objects_json, write_ply_mesh,
                                         write_surfel_ply)
from objectfusion.run_folder.layout import TRAJECTORY_FILE
from objectfusion.run_folder.read import ObjectRecord, RunFolder, SurfelArrays

__all__ = [
    "FORMATS", "ExportConfig", "MeshingConfig", "LabelledMesh", "MeshPart", "SurfelMesh", "MeshingError",
    "export_run", "export_surfels", "ExportError", "ExportExistsError", "FOLDER_SET", "build_parts", "mesh_surfels", "label_mesh", "transfer_labels",
]

FORMATS = ("ply", "glb", "obj", "usd", "usda", "usdz")
log = logging.getLogger(__name__)


def build_parts(surfels: SurfelArrays, objects: list[ObjectRecord],
                config: Optional[ExportConfig] = None) -> tuple[LabelledMesh, list[ObjectRecord], list[MeshPart]]:
    """Mesh the surfels, label the vertices, and split into background + one part per object."""
    config = config or ExportConfig()
    objects = objects_from_labels(surfels, objects)
    labelled = label_mesh(mesh_surfels(surfels, config.meshing), surfels)
    return labelled, objects, split_parts(labelled, objects)


def resolve_up_axis(fmt: str, up_axis: Optional[str]) -> str:
    """The export's up axis: glTF is +Y up by its spec; ply / obj / usd default to +Z."""
    if fmt == "glb":
        if up_axis not in (None, "y"):
            raise ExportError("export: glTF (glb) is +Y up by specification; --up z applies to ply, obj and usd")
        return "y"
    up_axis = up_axis or "z"
    if up_axis not in ("y", "z"):
        raise ExportError(f"export: --up must be y or z, got {up_axis!r}")
    return up_axis


def export_surfels(surfels: SurfelArrays, objects: list[ObjectRecord], fmt: str, out_path: str | Path,
                   config: Optional[ExportConfig] = None, *, poses: Optional[np.ndarray] = None,
                   up_from: UpMethod = "auto", gt_up: Optional[np.ndarray] = None, up_axis: Optional[str] = None,
                   boxes: bool = False, with_points: SideFile = None, with_objects: SideFile = None,
                   force: bool = False) -> list[Path]:
    """Export in-memory surfels and object records (map frame; see the module docstring).

    ``poses`` (N, 4, 4) T_wc of the run (the first one checks and orients the up estimate),
    ``up_from`` / ``gt_up`` as in ``gravity.estimate_up``, ``up_axis`` "y" | "z" (None: the
    format's default), ``boxes`` adds wireframe box nodes (glb). Returns the files written.
    """
    config = config or ExportConfig()
    paths = plan_paths(fmt, out_path, FORMATS, with_points, with_objects)
    axis = resolve_up_axis(fmt, up_axis)
    if boxes and fmt not in SCENE_GRAPH_FORMATS:
        raise ExportError(f"export: --boxes needs a scene-graph format ({', '.join(SCENE_GRAPH_FORMATS)}), not {fmt}")
    refuse_existing(paths.fixed(), force)
    if fmt in USD_FORMATS:
        require_usd()  # before the slow part
    first = None if poses is None or len(poses) == 0 else np.asarray(poses[0], dtype=np.float64)
    up = estimate_up(surfels.position, first, up_from, config.gravity, gt_up)
    if up_from == "none":
        T, axis_name = np.eye(4), "none"
    else:
        T, axis_name = export_frame(up.up, np.array([0.0, 0.0, 1.0]) if first is None else first[:3, 2], axis), axis
    frame = frame_metadata(T, axis_name, up)
    labelled, objects, parts = build_parts(surfels, objects, config)
    surfels_x = transform_surfels(T, surfels)
    objects = transform_records(T, objects, surfels_x)
    parts = transform_parts(T, parts, objects)
    labelled = transform_labelled(T, labelled)
    object_files = {}
    if paths.object_dir is not None:
        object_files = {p.name: paths.object_file(p.name) for p in parts if p.record is not None}
    refuse_existing(object_files.values(), force)
    written: list[Path] = []
    # Every part is in the scene file; ply / obj folder exports also give each object its own file.
    mesh_files = {p.name: paths.scene.name for p in parts}
    records = tuple(p.record for p in parts if p.record is not None)
    if fmt == "glb":
        written.append(write_glb_scene(paths.scene, parts, frame, boxes=boxes))
    elif fmt in USD_FORMATS:
        written.append(write_usd(paths.scene, parts, axis, frame, boxes=boxes))
    elif fmt == "ply":
        written.append(write_ply_mesh(paths.scene, labelled.mesh, labelled.vertex_class, labelled.vertex_instance,
                                      frame, records))
    else:
        written.append(write_obj(paths.scene, parts, frame))
    for part in parts:
        if part.name in object_files:
            f = object_files[part.name]
            if fmt == "ply":
                written.append(write_ply_mesh(f, part.mesh, part.vertex_class, part.vertex_instance, frame,
                                              (part.record,)))
            else:
                written.append(write_obj(f, [part], frame))
            mesh_files[part.name] = str(f.relative_to(paths.scene.parent))
    if paths.objects_json is not None:
        written.append(write_objects_json(paths.objects_json, parts, objects, mesh_files, frame))
    if paths.points is not None:
        written.append(write_surfel_ply(paths.points, surfels_x, frame))
    log.info("exported %d surfels -> %d vertices, %d objects (up from %s): %s", len(surfels),
             len(labelled.mesh.vertices), len(records), up.source, ", ".join(map(str, written)))
    return written


def export_run(run_dir: str | Path, fmt: str, out_path: str | Path, config: Optional[ExportConfig] = None, *,
               up_from: UpMethod = "auto", up_axis: Optional[str] = None, boxes: bool = False,
               with_points: SideFile = None, with_objects: SideFile = None, force: bool = False) -> list[Path]:
    """Export the map of the run folder ``run_dir`` as ``fmt`` to ``out_path`` (see the module docstring).

    The up direction (``up_from``, default auto) comes from the run's dataset's ground truth when
    it is there with a known up axis, else from the map's dominant horizontal plane.
    """
    # Fail on a bad format / path / option / existing file before the (slow) map load.
    resolve_up_axis(fmt, up_axis)
    if up_from not in UP_METHODS:
        raise ExportError(f"export: up source must be one of {', '.join(UP_METHODS)}, got {up_from!r}")
    refuse_existing(plan_paths(fmt, out_path, FORMATS, with_points, with_objects).fixed(), force)
    if fmt in USD_FORMATS:
        require_usd()
    run = RunFolder(run_dir)
    poses = run.trajectory()[1] if run.has(TRAJECTORY_FILE) else None
    gt_up = ground_truth_up(run) if up_from in ("auto", "ground_truth") else None
    return export_surfels(run.load_surfels(), run.objects(), fmt, out_path, config, poses=poses, up_from=up_from,
                          gt_up=gt_up, up_axis=up_axis, boxes=boxes, with_points=with_points,
                          with_objects=with_objects, force=force)
