"""The notebooks in notebooks/: committed executed, with their figures, and re-executed here.

A plotting cell is a code cell that makes or shows a pyplot figure; each must leave a PNG figure in its
outputs, both in the committed notebook (so that it reads on a code-hosting site and in the
documentation site) and when it is run again (nbclient, the inline backend). Re-executing the
notebooks after an edit, outputs kept:
``jupyter nbconvert --to notebook --execute --inplace --ExecutePreprocessor.record_timing=False
notebooks/*.ipynb``.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))
IDS = [p.name for p in NOTEBOOKS]
PLOTTING = re.compile(r"\bplt\.(subplots|figure|show)\(")
#: The real photographs of notebooks/real_photos.ipynb, beside the repository.
DILIGENT = Path(__file__).resolve().parents[2] / "shared" / "data" / "diligent"
#: Embedded figures stay small enough to read on a code-hosting site and to keep in git.
MAX_NOTEBOOK_BYTES = 600_000


def code_cells(notebook):
    return [cell for cell in notebook.cells if cell.cell_type == "code"]


def errors_of(notebook):
    return [o for cell in code_cells(notebook) for o in cell.get("outputs", []) if o.get("output_type") == "error"]


def cells_without_figure(notebook):
    """The plotting cells that have no image/png output, by their first line."""
    return [
        cell.source.splitlines()[0]
        for cell in code_cells(notebook)
        if PLOTTING.search(cell.source)
        and not any("image/png" in output.get("data", {}) for output in cell.get("outputs", []))
    ]


def stdout_of(notebook) -> str:
    return "".join(
        output.get("text", "")
        for cell in code_cells(notebook)
        for output in cell.get("outputs", [])
        if output.get("output_type") == "stream"
    )


def execute(path: Path):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    notebook = nbformat.read(path, as_version=4)
    for cell in code_cells(notebook):
        cell.outputs = []
    client = nbclient.NotebookClient(
        notebook, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}
    )
    client.execute()
    return notebook


def test_there_are_notebooks():
    assert NOTEBOOKS, "notebooks/ holds no notebook"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=IDS)
def test_committed_notebook_is_executed_with_its_figures(path):
    nbformat = pytest.importorskip("nbformat")
    notebook = nbformat.read(path, as_version=4)
    assert "matplotlib.use(" not in path.read_text(encoding="utf-8"), "a non-interactive backend embeds no figure"
    assert all(cell.execution_count is not None for cell in code_cells(notebook)), "commit it executed"
    assert errors_of(notebook) == []
    assert cells_without_figure(notebook) == []
    assert path.stat().st_size < MAX_NOTEBOOK_BYTES


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=IDS)
def test_notebook_runs_and_draws_every_figure(path):
    if path.name == "real_photos.ipynb" and not DILIGENT.is_dir():
        pytest.skip("without ../shared/data/diligent the stand-in test below runs this notebook (once in CI)")
    notebook = execute(path)
    assert errors_of(notebook) == []
    assert cells_without_figure(notebook) == []


def execute_without_shared_data(tmp_path, name: str):
    """Run a copy of notebook ``name`` two levels under ``tmp_path`` (no ../shared/data beside
    it): it must run without errors and every cell that should show a figure does."""
    copy = tmp_path / "repository" / "notebooks" / name
    copy.parent.mkdir(parents=True)
    shutil.copy(next(p for p in NOTEBOOKS if p.name == name), copy)
    notebook = execute(copy)
    assert errors_of(notebook) == []
    assert cells_without_figure(notebook) == []
    return notebook


@pytest.mark.slow
def test_prefilter_notebook_without_shared_data_says_so_and_uses_the_bundled_map(tmp_path):
    # The notebook looks for ../shared/data beside the repository: a copy two levels under
    # tmp_path has none.
    notebook = execute_without_shared_data(tmp_path, "prefilter.ipynb")
    text = stdout_of(notebook)
    assert "../shared/data (beside the repository) is absent" in text
    assert "grace_probe.hdr is not shipped" in text
    assert "against its resampling to a cube" in text
    # every section still computes something: the error table of each order is printed
    assert all(f"L = {order}:" in text for order in (0, 1, 2, 4))


@pytest.mark.slow
def test_real_photos_notebook_without_diligent_says_so_and_fits_a_stand_in(tmp_path):
    # A copy two levels under tmp_path has no ../shared/data/diligent beside it.
    notebook = execute_without_shared_data(tmp_path, "real_photos.ipynb")
    text = stdout_of(notebook)
    assert "../shared/data/diligent (beside the repository) is absent" in text and "SYNTHETIC stand-in" in text
    # The stand-in is the model plus highlights and 0.5% noise: its lights come back to within 1°.
    mean = float(re.search(r"direction error: mean ([0-9.]+)°", text).group(1))
    assert mean < 1.0, text
    assert "all converged: True" in text and "cauchy : success True" in text
