"""The example notebook runs top to bottom in a real Jupyter kernel, and its objects show as HTML tables.

Oracle: nbclient executing examples/quickstart.ipynb (an error in a cell fails
it); the outputs' MIME bundles (``text/html`` from ``_repr_html_``, an image
for the figure).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

NOTEBOOK = Path(__file__).resolve().parents[1] / "examples" / "quickstart.ipynb"


def test_the_example_notebook_runs_and_shows_tables(tmp_path, monkeypatch):
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(NOTEBOOK.parents[1] / "src"), os.environ.get("PYTHONPATH", "")]))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbclient.NotebookClient(nb, timeout=120, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    outputs = [cell.outputs for cell in nb.cells if cell.cell_type == "code"]
    html = [o["data"]["text/html"] for out in outputs[:3] for o in out if "text/html" in o.get("data", {})]
    assert len(html) == 3
    assert "paper-dynamic" in html[0] and "Scenario" in html[0] and "SimulationResult" in html[1] and "StabilityReport" in html[2]
    assert any("image/png" in o.get("data", {}) for o in outputs[3])
