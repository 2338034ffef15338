"""The viewer in a real browser: headless Chromium (Debian packages chromium + chromium-driver)
driven by selenium opens the page of a saved small run, renders the map, lists the objects.

Skipped when chromium, chromedriver or selenium are absent. CI installs them with
``apt-get install -y chromium chromium-driver`` and ``pip install selenium``. No browser is
downloaded: selenium is pointed at the system binaries (Selenium Manager stays unused).
"""

from __future__ import annotations

import io
import os
import shutil
import time

import numpy as np
import pytest

from objectfusion.export.demo_scene import write_demo_run
from objectfusion.viewer import RunViewer, ViewerConfig

webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed (pip install selenium)")
from selenium.webdriver.chrome.service import Service  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")
pytestmark = pytest.mark.skipif(not (CHROMIUM and CHROMEDRIVER),
                                reason="needs Debian packages chromium and chromium-driver")


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    os.environ.setdefault("SE_OFFLINE", "true")  # Selenium Manager must never fetch a browser or driver
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 f"--user-data-dir={tmp_path_factory.mktemp('chromium-profile')}", "--window-size=1280,800",
                 # WebGL without a GPU: Chromium's software rasteriser.
                 "--enable-unsafe-swiftshader", "--use-angle=swiftshader"):
        opts.add_argument(flag)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)
    driver.set_page_load_timeout(60)
    yield driver
    driver.quit()


def _wait_for(predicate, timeout_s: float = 45.0, every_s: float = 0.5):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(every_s)
    return predicate()


def test_page_renders_the_map_and_lists_the_objects(browser, tmp_path):
    from PIL import Image

    run = tmp_path / "run"
    write_demo_run(run, n_frames=4, spacing=0.03)
    viewer = RunViewer(run, ViewerConfig(), port=0).start()
    try:
        # Look at the scene from a fixed point (viser's URL parameters) so the map fills the canvas.
        browser.get(viewer.url + "/?initialCameraPosition=1.0,-1.0,0.9&initialCameraLookAt=0,0,0.2")
        body = _wait_for(lambda: "cup_2" in browser.find_element(By.TAG_NAME, "body").text
                         and browser.find_element(By.TAG_NAME, "body").text)
        assert "suitcase_1 | suitcase | 0.90" in body.replace("\n", " ")
        assert "cup_2 | cup | 0.90" in body.replace("\n", " ")
        assert "Playback" in body and "Export" in body

        canvas = _wait_for(lambda: next((c for c in browser.find_elements(By.TAG_NAME, "canvas")
                                         if c.size["width"] > 300 and c.size["height"] > 300), None))
        assert canvas is not None, "no 3D canvas on the page"

        def canvas_pixels():
            png = canvas.screenshot_as_png
            return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))

        def rendered():
            px = canvas_pixels()
            # Not blank: the map's red suitcase and grey floor are drawn over the white background.
            red = (px[..., 0] > 150) & (px[..., 1] < 110) & (px[..., 2] < 110)
            background = np.all(np.abs(px.astype(int) - px[0, 0].astype(int)) < 8, axis=-1)
            return (px,) if red.mean() > 0.005 and background.mean() < 0.9 else None

        found = _wait_for(rendered)
        browser.save_screenshot(str(tmp_path / "viewer.png"))
        assert found is not None, f"canvas looks blank (screenshot: {tmp_path / 'viewer.png'})"
        assert len(np.unique(found[0].reshape(-1, 3) // 16, axis=0)) > 8
    finally:
        viewer.stop()
