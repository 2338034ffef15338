"""Export a run's surfel map as labelled meshes (PLY / GLB / OBJ) and a labelled point cloud.

``export_run(run_dir, fmt, out_path)`` is what ``objectfusion export DIR --format F --out PATH`` calls.
Only named paths are written (``objectfusion.export.paths``): ``out_path`` ending in ``.<fmt>`` is
that one file (the labelled point cloud and objects.json only with ``with_points`` /
``with_objects``); a folder receives the set ``FOLDER_SET``. An existing file is replaced only
with ``force``. Files:

- the scene (``scene.<fmt>`` in a folder): the whole mesh. PLY: per-vertex colour plus ``class`` /
  ``instance`` int32 vertex properties. GLB: one node per object (``<class>_<id>``) and one
  ``background`` node. OBJ: vertex colours.
- ``objects/<class>_<id>.<fmt>`` (ply, obj; folder only): one mesh per object.
- objects.json: the run's object records plus each object's exported mesh.
- the point cloud (``surfels.ply``): the raw surfels, x y z nx ny nz red green blue class instance.

A geometry-only map (no semantic channels) exports the mesh, a background-only scene and the
point cloud without the label properties.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Optional

from objectfusion.export.config import ExportConfig, MeshingConfig
from objectfusion.export.labelled_mesh import (LabelledMesh, MeshPart, label_mesh, objects_from_labels,
                                               split_parts, transfer_labels)
from objectfusion.export.meshing import MeshingError, SurfelMesh, mesh_surfels
from objectfusion.export.paths import (FOLDER_SET, ExportError, ExportExistsError, SideFile, plan_paths,
                                       refuse_existing)
from objectfusion.export.writers import write_glb_scene, write_mesh, write_objects_json, write_surfel_ply
from objectfusion.run_folder import ObjectRecord, RunFolder, SurfelArrays

__all__ = [
    "FORMATS", "ExportConfig", "MeshingConfig", "LabelledMesh", "MeshPart", "SurfelMesh", "MeshingError",
    "export_run", "export_surfels", "ExportError", "ExportExistsError", "FOLDER_SET", "build_parts", "mesh_surfels", "label_mesh", "transfer_labels",
]

FORMATS = ("ply", "glb", "obj")
log = logging.getLogger(__name__)


def build_parts(surfels: SurfelArrays, objects: list[ObjectRecord],
                config: Optional[ExportConfig] = None) -> tuple[LabelledMesh, list[ObjectRecord], list[MeshPart]]:
    """Mesh the surfels, label the vertices, and split into background + one part per object."""
    config = config or ExportConfig()
    objects = objects_from_labels(surfels, objects)
    labelled = label_mesh(mesh_surfels(surfels, config.meshing), surfels)
    return labelled, objects, split_parts(labelled, objects)


def export_surfels(surfels: SurfelArrays, objects: list[ObjectRecord], fmt: str, out_path: str | Path,
                   config: Optional[ExportConfig] = None, *, with_points: SideFile = None,
                   with_objects: SideFile = None, force: bool = False) -> list[Path]:
    """Export in-memory surfels and object records (see the module docstring); returns the files written."""
    config = config or ExportConfig()
    paths = plan_paths(fmt, out_path, FORMATS, with_points, with_objects)
    refuse_existing(paths.fixed(), force)
    labelled, objects, parts = build_parts(surfels, objects, config)
    object_files = {}
    if paths.object_dir is not None:
        object_files = {p.name: paths.object_file(p.name) for p in parts if p.record is not None}
    refuse_existing(object_files.values(), force)
    written: list[Path] = []
    # Every part is in the scene file; ply / obj folder exports also give each object its own file.
    mesh_files = {p.name: paths.scene.name for p in parts}
    if fmt == "glb":
        written.append(write_glb_scene(paths.scene, parts))
    else:
        written.append(write_mesh(paths.scene, labelled.mesh, labelled.vertex_class, labelled.vertex_instance))
        for part in parts:
            if part.name in object_files:
                f = object_files[part.name]
                written.append(write_mesh(f, part.mesh, part.vertex_class, part.vertex_instance))
                mesh_files[part.name] = str(f.relative_to(paths.scene.parent))
    if paths.objects_json is not None:
        written.append(write_objects_json(paths.objects_json, parts, objects, mesh_files))
    if paths.points is not None:
        written.append(write_surfel_ply(paths.points, surfels))
    log.info("exported %d surfels -> %d vertices, %d objects: %s", len(surfels),
             len(labelled.mesh.vertices), sum(p.record is not None for p in parts), ", ".join(map(str, written)))
    return written


def export_run(run_dir: str | Path, fmt: str, out_path: str | Path, config: Optional[ExportConfig] = None, *,
               with_points: SideFile = None, with_objects: SideFile = None, force: bool = False) -> list[Path]:
    """Export the map of the run folder ``run_dir`` as ``fmt`` to ``out_path`` (see the module docstring)."""
    # Fail on a bad format / path / existing file before the (slow) map load.
    refuse_existing(plan_paths(fmt, out_path, FORMATS, with_points, with_objects).fixed(), force)
    run = RunFolder(run_dir)
    return export_surfels(run.load_surfels(), run.objects(), fmt, out_path, config, with_points=with_points,
                          with_objects=with_objects, force=force)
