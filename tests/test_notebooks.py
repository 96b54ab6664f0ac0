"""Run every notebook in notebooks/ top to bottom (as ``pytest --nbmake`` does).

Executed here with nbclient in a fresh kernel, so a plain ``pytest`` runs
them without the nbmake plugin; ``pytest --nbmake notebooks`` runs the same
notebooks too. Each notebook is sized to finish in well under 30 s on 2
cores; a cell that raises fails the test with the cell's traceback.
"""
import pathlib
import time

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOKS = sorted((pathlib.Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))
CELL_TIMEOUT_S = 300


def test_notebooks_exist():
    assert {p.stem for p in NOTEBOOKS} >= {"quickstart", "curved_rays", "speed_vs_accuracy"}


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path, tmp_path, monkeypatch, record_property):
    notebook = nbformat.read(path, as_version=4)
    # speed_vs_accuracy makes its own quick results unless told where some are.
    monkeypatch.delenv("NLVRL_RESULTS", raising=False)
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    client = nbclient.NotebookClient(notebook, timeout=CELL_TIMEOUT_S, kernel_name="python3",
                                     resources={"metadata": {"path": str(path.parent)}})
    start = time.perf_counter()
    client.execute()
    elapsed = time.perf_counter() - start
    record_property("seconds", round(elapsed, 1))
    errors = [output for cell in notebook.cells if cell.cell_type == "code"
              for output in cell.get("outputs", []) if output.get("output_type") == "error"]
    assert not errors
    images = sum("image/png" in output.get("data", {}) for cell in notebook.cells if cell.cell_type == "code"
                 for output in cell.get("outputs", []))
    assert images >= 1, "the notebook shows no figure"
