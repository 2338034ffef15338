"""USD export opened by Pixar's own reader (pxr.Usd.Stage.Open): the expected prims, semantic
labels, object transforms at the object centres, and the same geometry as the GLB export."""

from __future__ import annotations

import numpy as np
import pytest

from objectfusion.export import export_run
from objectfusion.export.demo_scene import DEMO_BOXES, write_demo_run

pxr = pytest.importorskip("pxr", reason="usd-core is not installed (pip install 'objectfusion[usd]')")
from pxr import Usd, UsdGeom, UsdSemantics  # noqa: E402


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("run")
    write_demo_run(d, n_frames=3, spacing=0.03)
    return d


@pytest.mark.parametrize("fmt", ["usd", "usda", "usdz"])
def test_usd_opens_with_the_objects_as_labelled_prims(run_dir, tmp_path, fmt):
    out = export_run(run_dir, fmt, tmp_path / f"scene.{fmt}", boxes=True, with_objects=True)[0]
    stage = Usd.Stage.Open(str(out))
    assert stage is not None
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetDefaultPrim().GetPath() == "/World"
    frame = stage.GetDefaultPrim().GetCustomDataByKey("objectfusion")
    assert frame["up_axis"] == "+Z" and len(frame["map_to_export_row_major"]) == 16
    T = np.array(frame["map_to_export_row_major"]).reshape(4, 4)
    names = sorted(str(p.GetPath()) for p in stage.GetDefaultPrim().GetChildren())
    assert names == ["/World/background", "/World/cup_2", "/World/suitcase_1"]
    assert stage.GetPrimAtPath("/World/background").IsA(UsdGeom.Mesh)
    for b in DEMO_BOXES:
        prim = stage.GetPrimAtPath(f"/World/{b.class_name}_{b.object_id}")
        labels = UsdSemantics.LabelsAPI(prim, "class")
        assert list(labels.GetLabelsAttr().Get()) == [b.class_name]
        assert prim.GetAttribute("semantic:Semantics:params:semanticData").Get() == b.class_name
        assert prim.GetAttribute("objectfusion:targetId").Get() == b.object_id
        assert prim.GetAttribute("objectfusion:score").Get() == pytest.approx(0.9)
        assert prim.GetAttribute("objectfusion:surfelCount").Get() > 0
        # The Xform sits at the object's centre (the demo's z-up world, through the recorded frame).
        centre = np.array([b.center_xy[0], b.center_xy[1], b.size[2] / 2])
        world = UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default())
        np.testing.assert_allclose(np.array(world.ExtractTranslation()), T[:3, :3] @ centre + T[:3, 3], atol=1e-5)
        mesh = UsdGeom.Mesh(stage.GetPrimAtPath(f"/World/{b.class_name}_{b.object_id}/mesh"))
        pts = np.array(mesh.GetPointsAttr().Get())
        assert np.linalg.norm((pts.min(0) + pts.max(0)) / 2) < 0.04  # local coordinates
        assert np.ptp(pts[:, 2]) == pytest.approx(b.size[2], abs=0.04)  # +Z up: the box's height
        inst = np.array(UsdGeom.PrimvarsAPI(mesh).GetPrimvar("objectfusion:instance").Get())
        assert len(inst) == len(pts) and np.mean(inst == b.object_id) > 0.9
        box = UsdGeom.BasisCurves(stage.GetPrimAtPath(f"/World/{b.class_name}_{b.object_id}/box"))
        assert list(box.GetCurveVertexCountsAttr().Get()) == [2] * 12


def test_usd_y_up_and_missing_usd_core_message(run_dir, tmp_path, monkeypatch):
    out = export_run(run_dir, "usda", tmp_path / "y.usda", up_axis="y")[0]
    stage = Usd.Stage.Open(str(out))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    import builtins

    from objectfusion.export import ExportError

    real_import = builtins.__import__

    def no_pxr(name, *args, **kwargs):
        if name == "pxr" or name.startswith("pxr."):
            raise ImportError("no pxr")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_pxr)
    with pytest.raises(ExportError, match=r"objectfusion\[usd\]"):
        export_run(run_dir, "usd", tmp_path / "n.usd")
    assert not (tmp_path / "n.usd").exists()
