"""Screenshot of a GLB as Google's <model-viewer> draws it in headless Chromium.

    .venv/bin/python scripts/model_viewer_screenshot.py SCENE.glb OUT.png [--orbit "0deg 75deg auto"]

Uses the same page, local 127.0.0.1 server and browser set-up as tests/test_export_browser.py
(tests/gltf_clients.py): Debian chromium + chromium-driver, npm @google/model-viewer in .tools/.
``--orbit`` is model-viewer's camera-orbit (azimuth, polar angle from +Y, distance); azimuth 0
looks from +Z towards -Z, the direction the run's first camera looked.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from gltf_clients import chromium, load_in_model_viewer, missing_browser  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("glb", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--orbit", default="0deg 75deg auto")
    ap.add_argument("--fov", default="auto", help="model-viewer field-of-view, e.g. 30deg")
    ap.add_argument("--size", default="1000x700", help="WIDTHxHEIGHT of the viewer in pixels")
    a = ap.parse_args()
    reason = missing_browser()
    if reason:
        raise SystemExit(reason)
    w, h = (int(v) for v in a.size.split("x"))
    with tempfile.TemporaryDirectory() as tmp, chromium(Path(tmp) / "profile", w + 40, h + 140) as driver:
        state = load_in_model_viewer(driver, a.glb, Path(tmp) / "site", orbit=a.orbit, fov=a.fov, size=(w, h),
                                     screenshot=a.out)
    print(json.dumps(state))
    return 0 if state.get("loaded") else 1


if __name__ == "__main__":
    sys.exit(main())
