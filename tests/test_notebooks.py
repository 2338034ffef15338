"""The notebooks run top to bottom (with few frames) and are saved with their outputs."""

from __future__ import annotations

import os
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

from conftest import TUM_SAMPLE

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"


@pytest.mark.parametrize("name", ["01_quickstart.ipynb", "02_target_maps.ipynb", "03_real_data.ipynb"])
def test_notebook_runs_top_to_bottom(name, monkeypatch):
    if name.startswith("03") and not (TUM_SAMPLE / "associations.txt").is_file():
        pytest.skip("TUM sample absent")
    path = NOTEBOOKS / name
    saved = nbformat.read(path, as_version=4)
    # Saved with outputs, so the notebook reads well on a web page without running it.
    assert any(c.get("outputs") for c in saved.cells if c.cell_type == "code")
    monkeypatch.setenv("OBJECTFUSION_NB_FRAMES", "24")
    monkeypatch.setenv("OBJECTFUSION_TUM", str(TUM_SAMPLE))
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(NOTEBOOKS)}}).execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert not errors
