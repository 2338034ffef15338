"""The exported GLB in a real glTF client: Google's <model-viewer> in headless Debian Chromium.

The page, model-viewer's script (npm @google/model-viewer in .tools/node_modules) and the GLB are
served from a local HTTP server on 127.0.0.1. The demo map is re-expressed in its first camera's
frame (y down, z forward), as a real run's map is; the export must come out +Y up, so the viewer
sees a scene 0.5 m tall (the suitcase on the floor) and about 2 m wide and deep.
Skipped, naming what is missing, when chromium / chromedriver / selenium / the npm package are absent.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from objectfusion.export import export_run
from objectfusion.export.demo_scene import demo_surfels, demo_trajectory, save_map_file, write_demo_run
from objectfusion.run_folder.read import RunFolder
from surfels.trajectory import write_tum_trajectory

from gltf_clients import assert_valid_glb, chromium, load_in_model_viewer, missing_browser

pytestmark = pytest.mark.skipif(missing_browser() is not None, reason=str(missing_browser()))


@pytest.fixture(scope="module")
def camera_frame_glb(tmp_path_factory):
    run = tmp_path_factory.mktemp("run")
    write_demo_run(run, n_frames=3, spacing=0.03)
    M = np.linalg.inv(demo_trajectory(3)[0])  # first camera <- demo world
    s, _ = demo_surfels(spacing=0.03)
    s.position = (s.position @ M[:3, :3].T + M[:3, 3]).astype(np.float32)
    s.normal = (s.normal @ M[:3, :3].T).astype(np.float32)
    save_map_file(run / "map.surfels", s)
    (run / "objects.json").unlink()  # records come from the labels (in the map frame)
    stamps, poses = RunFolder(run).trajectory()
    write_tum_trajectory(run / "trajectory.txt", stamps, np.einsum("ij,njk->nik", M, poses))
    out = tmp_path_factory.mktemp("out") / "demo.glb"
    export_run(run, "glb", out)
    return out, s.position


def _map_box_in_file(glb, map_points):
    """(min, max) of the map's surfels carried into the file's frame by its recorded transform."""
    from objectfusion.export.writers import read_glb_json

    doc, _ = read_glb_json(glb.read_bytes())
    T = np.array(doc["asset"]["extras"]["objectfusion"]["map_to_export"])
    p = map_points.astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    return p.min(0), p.max(0)


def test_model_viewer_loads_the_glb_upright_with_the_maps_bounding_box(camera_frame_glb, tmp_path):
    camera_frame_glb, map_points = camera_frame_glb
    assert_valid_glb(camera_frame_glb)
    expected = trimesh.load(camera_frame_glb, process=False).bounds  # (2, 3) with the node transforms
    with chromium(tmp_path / "profile") as driver:
        state = load_in_model_viewer(driver, camera_frame_glb, tmp_path / "site", screenshot=tmp_path / "shot.png")
    assert state.get("loaded") is True, f"model-viewer did not load the GLB: {json.dumps(state)}"
    size, centre = np.array(state["size"]), np.array(state["center"])
    np.testing.assert_allclose(size, expected[1] - expected[0], atol=2e-3)
    np.testing.assert_allclose(centre, expected.mean(0), atol=2e-3)
    # ... and the map's: its surfels' box in the file's frame. Trimming keeps mesh vertices within
    # 1.5 surfel radii (3.4 cm here) of a surfel, so each face of the box may lie that far out.
    lo, hi = _map_box_in_file(camera_frame_glb, map_points)
    reach = 1.5 * 0.75 * 0.03
    assert np.all(size >= hi - lo - 0.01) and np.all(size <= hi - lo + 2 * reach)
    np.testing.assert_allclose(centre, (lo + hi) / 2, atol=reach)
    # Upright: +Y is the demo's vertical, the suitcase's 0.5 m; the floor spans ~2 m across.
    assert size[1] == pytest.approx(0.5, abs=0.03)
    assert size[0] > 1.8 and size[2] > 1.8
    # Something was drawn (the red suitcase over the white page).
    from PIL import Image

    px = np.asarray(Image.open(tmp_path / "shot.png").convert("RGB")).astype(int)
    red = (px[..., 0] > 150) & (px[..., 0] - px[..., 1] > 60) & (px[..., 0] - px[..., 2] > 60)
    assert red.mean() > 0.002, f"no red suitcase in the screenshot {tmp_path / 'shot.png'}"
