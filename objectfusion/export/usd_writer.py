"""USD export (``usd`` binary crate, ``usda`` text, ``usdz`` package) with Pixar's ``usd-core``
(optional extra ``objectfusion[usd]``), for robotics simulators (Isaac Sim) and Apple's AR tools.

Stage: ``metersPerUnit = 1``, ``upAxis`` Z (default) or Y, default prim ``/World`` whose
``customData["objectfusion"]`` holds the export frame (the map -> export transform). Prims:

- ``/World/background``: Mesh of everything that is no object.
- ``/World/<class>_<id>``: an Xform translated to the object's centre, with its semantic label
  twice: ``UsdSemantics.LabelsAPI`` instance ``class`` (``semantics:labels:class = ["cup"]``,
  what Isaac Sim 4.5+ reads) and the older Isaac Sim ``SemanticsAPI:Semantics`` attributes
  (``semantic:Semantics:params:semanticType = "class"``, ``...:semanticData = "cup"``); plus
  ``objectfusion:classId``, ``objectfusion:score``, ``objectfusion:targetId`` and
  ``objectfusion:surfelCount``. Its child ``mesh`` is the Mesh in local coordinates; with boxes a
  child ``box`` (BasisCurves, linear) draws the oriented box.

Meshes carry per-vertex ``displayColor``, normals and ``primvars:objectfusion:class`` /
``primvars:objectfusion:instance`` (int, per vertex).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Optional

import numpy as np

from objectfusion.export.labelled_mesh import MeshPart
from objectfusion.export.paths import ExportError
from objectfusion.export.writers import BOX_EDGES

USD_FORMATS = ("usd", "usda", "usdc", "usdz")


def _pxr():
    try:
        from pxr import Gf, Sdf, Usd, UsdGeom, UsdSemantics, UsdUtils, Vt
    except ImportError:
        raise ExportError("USD export needs Pixar's usd-core: pip install 'objectfusion[usd]' (or usd-core)") from None
    return Gf, Sdf, Usd, UsdGeom, UsdSemantics, UsdUtils, Vt


def require_usd() -> None:
    """Raise :class:`ExportError` with the install hint when usd-core is missing."""
    _pxr()


def _mesh(stage, path: str, part: MeshPart, offset: np.ndarray):
    Gf, Sdf, Usd, UsdGeom, UsdSemantics, UsdUtils, Vt = _pxr()
    m = part.mesh
    mesh = UsdGeom.Mesh.Define(stage, path)
    pts = (m.vertices - offset).astype(np.float32)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(m.faces), 3, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(m.faces.reshape(-1).astype(np.int32)))
    mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(m.vertex_normals.astype(np.float32)))
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    lo, hi = pts.min(0), pts.max(0)
    mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]))
    colour = mesh.CreateDisplayColorPrimvar(UsdGeom.Tokens.vertex)
    colour.Set(Vt.Vec3fArray.FromNumpy((m.vertex_colors / 255.0).astype(np.float32)))
    if part.vertex_class is not None:
        api = UsdGeom.PrimvarsAPI(mesh)
        for name, values in (("objectfusion:class", part.vertex_class), ("objectfusion:instance", part.vertex_instance)):
            pv = api.CreatePrimvar(name, Sdf.ValueTypeNames.IntArray, UsdGeom.Tokens.vertex)
            pv.Set(Vt.IntArray.FromNumpy(np.asarray(values, dtype=np.int32)))
    return mesh


def _label(prim, part: MeshPart) -> None:
    Gf, Sdf, Usd, UsdGeom, UsdSemantics, UsdUtils, Vt = _pxr()
    rec = part.record
    labels = UsdSemantics.LabelsAPI.Apply(prim, "class")
    labels.CreateLabelsAttr(Vt.TokenArray([rec.class_name]))
    # Isaac Sim before 4.5 reads its own applied schema; authored by name (it is not in usd-core).
    prim.AddAppliedSchema("SemanticsAPI:Semantics")
    prim.CreateAttribute("semantic:Semantics:params:semanticType", Sdf.ValueTypeNames.String).Set("class")
    prim.CreateAttribute("semantic:Semantics:params:semanticData", Sdf.ValueTypeNames.String).Set(rec.class_name)
    for name, kind, value in (("objectfusion:classId", Sdf.ValueTypeNames.Int, int(rec.class_id)),
                              ("objectfusion:score", Sdf.ValueTypeNames.Float, float(rec.score)),
                              ("objectfusion:targetId", Sdf.ValueTypeNames.Int, int(rec.id)),
                              ("objectfusion:surfelCount", Sdf.ValueTypeNames.Int, int(rec.n_surfels))):
        prim.CreateAttribute(name, kind).Set(value)


def _box(stage, path: str, part: MeshPart, origin: np.ndarray) -> None:
    Gf, Sdf, Usd, UsdGeom, UsdSemantics, UsdUtils, Vt = _pxr()
    corners = part.record.box().corners() - origin
    curves = UsdGeom.BasisCurves.Define(stage, path)
    curves.CreateTypeAttr(UsdGeom.Tokens.linear)
    curves.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(corners[BOX_EDGES].reshape(-1, 3).astype(np.float32)))
    curves.CreateCurveVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(BOX_EDGES), 2, np.int32)))
    curves.CreateWidthsAttr(Vt.FloatArray([0.005]))
    curves.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(1.0, 0.85, 0.1)]))


def build_stage(parts: list[MeshPart], up_axis: str, frame: Optional[dict], boxes: bool = False):
    """An in-memory Usd.Stage of the parts (export frame, metres; see the module docstring)."""
    Gf, Sdf, Usd, UsdGeom, UsdSemantics, UsdUtils, Vt = _pxr()
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y if up_axis == "y" else UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    world = UsdGeom.Xform.Define(stage, "/World").GetPrim()
    stage.SetDefaultPrim(world)
    if frame:
        world.SetCustomDataByKey("objectfusion", frame_custom_data(frame))
    for part in parts:
        if len(part.mesh.faces) == 0:
            continue
        if part.record is None:
            _mesh(stage, f"/World/{part.name}", part, np.zeros(3))
            continue
        origin = np.asarray(part.record.center, dtype=np.float64)
        xf = UsdGeom.Xform.Define(stage, f"/World/{part.name}")
        xf.AddTranslateOp().Set(Gf.Vec3d(*map(float, origin)))
        _label(xf.GetPrim(), part)
        _mesh(stage, f"/World/{part.name}/mesh", part, origin)
        if boxes:
            _box(stage, f"/World/{part.name}/box", part, origin)
    return stage


def frame_custom_data(frame: dict) -> dict:
    """The export frame as USD customData: strings and a flat row-major 4x4 (16 doubles)."""
    _, _, _, _, _, _, Vt = _pxr()
    T = np.asarray(frame["map_to_export"], dtype=np.float64).reshape(-1)
    return {"units": str(frame["units"]), "up_axis": str(frame["up_axis"]), "up_source": str(frame["up"]["source"]),
            "map_frame": str(frame["map_frame"]), "map_to_export_row_major": Vt.DoubleArray(T.tolist())}


def write_usd(path: Path, parts: list[MeshPart], up_axis: str, frame: Optional[dict], boxes: bool = False) -> Path:
    """Write the stage as ``path``'s format (.usd / .usdc crate, .usda text, .usdz package), atomically."""
    Gf, Sdf, Usd, UsdGeom, UsdSemantics, UsdUtils, Vt = _pxr()
    suffix = path.suffix.lower().lstrip(".")
    if suffix not in USD_FORMATS:
        raise ExportError(f"USD export: {path} should end in .usd, .usda, .usdc or .usdz")
    stage = build_stage(parts, up_axis, frame, boxes)
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=path.parent, prefix=".usd-") as tmp:
        if suffix == "usdz":
            layer = Path(tmp) / f"{path.stem}.usdc"
            stage.GetRootLayer().Export(str(layer))
            staged = Path(tmp) / path.name
            if not UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(layer)), str(staged)):
                raise ExportError(f"USD export: could not package {path}")
        else:
            staged = Path(tmp) / path.name
            stage.GetRootLayer().Export(str(staged))
        os.replace(staged, path)
    return path
