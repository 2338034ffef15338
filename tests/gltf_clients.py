"""Real glTF clients for the export tests (and scripts/model_viewer_screenshot.py):

- the Khronos glTF-Validator (npm ``gltf-validator``) through ``scripts/validate_gltf.js``;
- Google's ``<model-viewer>`` (npm ``@google/model-viewer``) in headless Debian Chromium driven by
  selenium, the page and the GLB served from a local HTTP server on 127.0.0.1.

Both npm packages live in ``.tools/node_modules`` of the checkout (``scripts/setup.sh --test``
installs them; git ignores the folder). ``missing_*`` say what is absent so tests can skip with
that reason.
"""

from __future__ import annotations

import contextlib
import functools
import http.server
import json
import os
import shutil
import subprocess
import threading
import time
from pathlib import Path
from typing import Iterator, Optional

REPO = Path(__file__).resolve().parents[1]
NODE_MODULES = Path(os.environ.get("OBJECTFUSION_NODE_MODULES", REPO / ".tools" / "node_modules"))
VALIDATE_JS = REPO / "scripts" / "validate_gltf.js"
MODEL_VIEWER_JS = NODE_MODULES / "@google" / "model-viewer" / "dist" / "model-viewer.min.js"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")
SETUP_HINT = "run `bash scripts/setup.sh --test` (apt nodejs npm, chromium chromium-driver; npm packages in .tools/)"


def missing_validator() -> Optional[str]:
    if not shutil.which("node"):
        return f"node is not installed; {SETUP_HINT}"
    if not (NODE_MODULES / "gltf-validator").is_dir():
        return f"npm package gltf-validator not in {NODE_MODULES}; {SETUP_HINT}"
    return None


def missing_browser() -> Optional[str]:
    if not (CHROMIUM and CHROMEDRIVER):
        return f"Debian packages chromium and chromium-driver are not installed; {SETUP_HINT}"
    try:
        import selenium  # noqa: F401
    except ImportError:
        return "selenium is not installed (pip install selenium)"
    if not MODEL_VIEWER_JS.is_file():
        return f"npm package @google/model-viewer not in {NODE_MODULES}; {SETUP_HINT}"
    return None


def validate_gltf(*paths: Path) -> list[dict]:
    """The validator's JSON report of each file (``issues.numErrors`` etc.)."""
    env = dict(os.environ, NODE_PATH=str(NODE_MODULES))
    proc = subprocess.run(["node", str(VALIDATE_JS), *map(str, paths)], capture_output=True, text=True,
                          env=env, timeout=120)
    if proc.returncode not in (0, 1):
        raise RuntimeError(f"gltf-validator failed to run: {proc.stderr.strip()}")
    return [json.loads(line) for line in proc.stdout.splitlines() if line.strip()]


def validation_problems(report: dict) -> list[str]:
    """The errors and warnings of a report, one line each."""
    return [f"{m['code']} at {m.get('pointer', '?')}: {m['message']}" for m in report["issues"]["messages"]
            if m["severity"] <= 1]


PAGE = """<!doctype html>
<html><head><meta charset="utf-8"><title>ObjectFusion export</title>
<script type="module" src="model-viewer.min.js"></script>
<style>html, body {{ margin: 0; background: #ffffff; }} model-viewer {{ width: {w}px; height: {h}px; }}</style>
</head><body>
<model-viewer id="mv" src="{glb}" camera-orbit="{orbit}" field-of-view="{fov}" interaction-prompt="none"
  shadow-intensity="0" exposure="1.0" environment-image="neutral"></model-viewer>
<script>
  window.mvState = {{loaded: false, error: null}};
  const mv = document.getElementById("mv");
  mv.addEventListener("load", () => {{
    const d = mv.getDimensions(), c = mv.getBoundingBoxCenter();
    window.mvState = {{loaded: mv.loaded, size: [d.x, d.y, d.z], center: [c.x, c.y, c.z]}};
  }});
  mv.addEventListener("error", (e) => {{ window.mvState.error = JSON.stringify(e.detail || "error"); }});
</script></body></html>
"""


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    extensions_map = {**http.server.SimpleHTTPRequestHandler.extensions_map, ".glb": "model/gltf-binary",
                      ".js": "text/javascript"}

    def log_message(self, *args) -> None:
        pass


@contextlib.contextmanager
def serve_folder(folder: Path) -> Iterator[str]:
    """Serve ``folder`` over HTTP on 127.0.0.1 (a free port); yields the base URL."""
    handler = functools.partial(_QuietHandler, directory=str(folder))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()


@contextlib.contextmanager
def chromium(profile_dir: Path, width: int = 1024, height: int = 768):
    """Headless Debian Chromium under selenium (no browser or driver is ever downloaded)."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    os.environ.setdefault("SE_OFFLINE", "true")
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 f"--user-data-dir={profile_dir}", f"--window-size={width},{height}",
                 "--enable-unsafe-swiftshader", "--use-angle=swiftshader"):
        opts.add_argument(flag)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)
    driver.set_page_load_timeout(60)
    driver.set_script_timeout(60)
    try:
        yield driver
    finally:
        driver.quit()


def load_in_model_viewer(driver, glb: Path, site: Path, orbit: str = "0deg 75deg auto", fov: str = "auto",
                         size: tuple[int, int] = (800, 600), timeout_s: float = 90.0,
                         screenshot: Optional[Path] = None) -> dict:
    """Open ``glb`` in <model-viewer> (page and script copied into ``site``, served on 127.0.0.1);
    returns the page's state: loaded, size (bounding box x, y, z, metres), center, or error.
    ``screenshot``: also save a PNG of the drawn model there."""
    site.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(MODEL_VIEWER_JS, site / "model-viewer.min.js")
    shutil.copyfile(glb, site / glb.name)
    (site / "index.html").write_text(PAGE.format(glb=glb.name, orbit=orbit, fov=fov, w=size[0], h=size[1]))
    with serve_folder(site) as url:
        driver.get(url + "/index.html")
        end = time.monotonic() + timeout_s
        state = {}
        from selenium.common.exceptions import TimeoutException

        while time.monotonic() < end:
            try:
                state = driver.execute_script("return window.mvState || {};")
            except TimeoutException:  # the page is busy parsing / drawing a large model
                continue
            if state.get("loaded") or state.get("error"):
                break
            time.sleep(0.25)
        if state.get("loaded"):
            # Give the software renderer time to draw the first frames.
            time.sleep(2.0)
            if screenshot is not None:
                screenshot.write_bytes(driver.find_element("id", "mv").screenshot_as_png)
        state["url"] = url
        return state


def assert_valid_glb(*paths: Path) -> None:
    """Fail with the validator's messages unless every file has no errors and no warnings; skip
    (naming what is missing) when node or the validator package is absent."""
    import pytest

    reason = missing_validator()
    if reason:
        pytest.skip(reason)
    for report in validate_gltf(*paths):
        problems = validation_problems(report)
        assert report["issues"]["numErrors"] == 0 and not problems, f"{report['file']}: " + "; ".join(problems)
