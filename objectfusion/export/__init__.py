"""Export a run's surfel map as labelled meshes (PLY / GLB / OBJ) and a labelled point cloud.

``export_run(run_dir, fmt, out_path)`` is what ``objectfusion export DIR --format F --out PATH`` calls.
``out_path`` is a folder (files go inside it), or a file ending in ``.<fmt>`` (the scene mesh; the
other files go beside it). Written:

- ``scene.<fmt>``: the whole mesh. PLY: per-vertex colour plus ``class`` / ``instance`` int32
  vertex properties. GLB: one node per object (``<class>_<id>``) and one ``background`` node.
  OBJ: vertex colours.
- ``objects/<class>_<id>.<fmt>`` (ply, obj): one mesh per object.
- ``objects.json``: the run's object records plus each object's exported mesh.
- ``surfels.ply``: the raw surfels, x y z nx ny nz red green blue class instance.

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
from objectfusion.export.writers import write_glb_scene, write_mesh, write_objects_json, write_surfel_ply
from objectfusion.run_folder.read import ObjectRecord, RunFolder, SurfelArrays

__all__ = [
    "FORMATS", "ExportConfig", "MeshingConfig", "LabelledMesh", "MeshPart", "SurfelMesh", "MeshingError",
    "export_run", "export_surfels", "build_parts", "mesh_surfels", "label_mesh", "transfer_labels",
]

FORMATS = ("ply", "glb", "obj")
log = logging.getLogger(__name__)


def resolve_out(fmt: str, out_path: str | Path) -> tuple[Path, Path]:
    """(folder, scene file) for ``out_path`` (a folder, or a file ending in ``.<fmt>``)."""
    if fmt not in FORMATS:
        raise ValueError(f"export format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    out = Path(out_path)
    if out.suffix.lower() == f".{fmt}":
        if out.name in ("surfels.ply", "objects.json"):
            raise ValueError(f"export: {out.name} is written beside the scene; choose another scene file name")
        return out.parent, out
    if out.suffix and not out.is_dir():
        raise ValueError(f"export --out {out}: expected a folder or a file ending in .{fmt}")
    return out, out / f"scene.{fmt}"


def build_parts(surfels: SurfelArrays, objects: list[ObjectRecord],
                config: Optional[ExportConfig] = None) -> tuple[LabelledMesh, list[ObjectRecord], list[MeshPart]]:
    """Mesh the surfels, label the vertices, and split into background + one part per object."""
    config = config or ExportConfig()
    objects = objects_from_labels(surfels, objects)
    labelled = label_mesh(mesh_surfels(surfels, config.meshing), surfels)
    return labelled, objects, split_parts(labelled, objects)


def export_surfels(surfels: SurfelArrays, objects: list[ObjectRecord], fmt: str, out_path: str | Path,
                   config: Optional[ExportConfig] = None) -> list[Path]:
    """Export in-memory surfels and object records (see the module docstring); returns the files written."""
    config = config or ExportConfig()
    folder, scene_file = resolve_out(fmt, out_path)
    labelled, objects, parts = build_parts(surfels, objects, config)
    written: list[Path] = []
    mesh_files: dict[str, str] = {}
    if fmt == "glb":
        written.append(write_glb_scene(scene_file, parts))
        mesh_files = {p.name: scene_file.name for p in parts}
    else:
        written.append(write_mesh(scene_file, labelled.mesh, labelled.vertex_class, labelled.vertex_instance))
        mesh_files["background"] = scene_file.name
        if config.write_object_files:
            for part in parts:
                if part.record is None:
                    continue
                p = folder / "objects" / f"{part.name}.{fmt}"
                written.append(write_mesh(p, part.mesh, part.vertex_class, part.vertex_instance))
                mesh_files[part.name] = str(p.relative_to(folder))
    written.append(write_objects_json(folder / "objects.json", parts, objects, mesh_files))
    if config.write_point_cloud:
        written.append(write_surfel_ply(folder / "surfels.ply", surfels))
    log.info("exported %d surfels -> %d vertices, %d objects into %s", len(surfels),
             len(labelled.mesh.vertices), sum(p.record is not None for p in parts), folder)
    return written


def export_run(run_dir: str | Path, fmt: str, out_path: str | Path,
               config: Optional[ExportConfig] = None) -> list[Path]:
    """Export the map of the run folder ``run_dir`` as ``fmt`` (ply | glb | obj) to ``out_path``."""
    resolve_out(fmt, out_path)  # fail on a bad format / path before the (slow) map load
    run = RunFolder(run_dir)
    return export_surfels(run.load_surfels(), run.objects(), fmt, out_path, config)
