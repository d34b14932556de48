"""The notebooks in notebooks/: committed executed, with their figures, and re-executed here.

A plotting cell is a code cell that makes or shows a pyplot figure; each must leave a PNG figure in its
outputs, both in the committed notebook (so that it reads on a code-hosting site and in the
documentation site) and when it is run again (nbclient, the inline backend). Re-executing the
notebooks after an edit, outputs kept:
``jupyter nbconvert --to notebook --execute --inplace --ExecutePreprocessor.record_timing=False
notebooks/*.ipynb``. The notebooks tested are those git tracks, not what ``jupyter nbconvert``
writes beside them without --inplace (git-ignored).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from helpers import shared_data_references

REPOSITORY = Path(__file__).resolve().parents[1]


def committed_notebooks(repository: Path) -> list[Path]:
    """The notebooks of ``repository``/notebooks that git tracks: not what ``jupyter nbconvert``
    writes beside them without --inplace (``x.nbconvert.ipynb``: git-ignored), nor a scratch
    notebook never added. Outside a git checkout (an unpacked sdist), every ``*.ipynb`` there but
    nbconvert's ``*.nbconvert.ipynb``."""
    try:
        listed = subprocess.run(["git", "ls-files", "-z", "--", "notebooks"], cwd=repository, capture_output=True,
                                text=True, check=True).stdout.split("\0")
    except (OSError, subprocess.CalledProcessError):
        return sorted(p for p in (repository / "notebooks").glob("*.ipynb") if not p.name.endswith(".nbconvert.ipynb"))
    paths = [repository / name for name in listed if name]
    return sorted(p for p in paths if p.parent == repository / "notebooks" and p.suffix == ".ipynb" and p.is_file())


def reads_shared_data(path: Path) -> bool:
    """Whether a notebook's code reaches ../shared/data (it builds the path itself)."""
    notebook = json.loads(path.read_text(encoding="utf-8"))
    return any(shared_data_references("".join(cell["source"]))
               for cell in notebook["cells"] if cell["cell_type"] == "code")


NOTEBOOKS = committed_notebooks(REPOSITORY)
IDS = [p.name for p in NOTEBOOKS]
#: Executed in place, these read ../shared/data when it is there (each has a fallback without it).
SHARED = [p for p in NOTEBOOKS if reads_shared_data(p)]
PLOTTING = re.compile(r"\bplt\.(subplots|figure|show)\(")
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


def run_and_check(path: Path) -> None:
    notebook = execute(path)
    assert errors_of(notebook) == []
    assert cells_without_figure(notebook) == []


@pytest.mark.slow
@pytest.mark.parametrize("path", [p for p in NOTEBOOKS if p not in SHARED], ids=lambda p: p.name)
def test_notebook_runs_and_draws_every_figure(path):
    run_and_check(path)


@pytest.mark.slow
@pytest.mark.shared_data
@pytest.mark.parametrize("path", SHARED, ids=lambda p: p.name)
def test_notebook_of_the_shared_data_runs_and_draws_every_figure(path, shared_data_if_present):
    # Each looks for ../shared/data itself and runs its fallback without it (the tests below).
    diligent = shared_data_if_present / "diligent" if shared_data_if_present else None
    if path.name == "real_photos.ipynb" and not (diligent and diligent.is_dir()):
        pytest.skip("without ../shared/data/diligent the stand-in test below runs this notebook (once in CI)")
    run_and_check(path)


def test_the_notebooks_that_read_the_shared_data_are_found():
    # Each notebook that tells its reader about ../shared/data builds the path to it in its code.
    mention = re.compile(r"\.\./shared/data\S* \(beside the repository\)")
    telling = [p for p in NOTEBOOKS if mention.search(p.read_text(encoding="utf-8"))]
    assert telling and set(telling) <= set(SHARED), (telling, SHARED)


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


#: A 1 × 1 PNG: a figure output, so that nbconvert's markdown export writes x_files/.
PIXEL = "iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAAAAAA6fptVAAAACklEQVR4nGP4DwABAQEAWk1v8QAAAABJRU5ErkJggg=="


@pytest.mark.slow
def test_what_nbconvert_writes_beside_a_notebook_is_git_ignored_and_not_tested(tmp_path):
    """jupyter nbconvert without --inplace, run on a committed notebook in a repository of its
    own with this repository's .gitignore: git ignores every file it writes, and the notebooks
    tested are the committed one alone, not its x.nbconvert.ipynb nor a scratch notebook. (The
    rst, latex, asciidoc and pdf exports need pandoc or TeX, absent here: .gitignore lists them.)"""
    nbformat = pytest.importorskip("nbformat")
    pytest.importorskip("nbconvert")
    repository = tmp_path / "repository"
    notebooks = repository / "notebooks"
    notebooks.mkdir(parents=True)
    shutil.copy(REPOSITORY / ".gitignore", repository / ".gitignore")
    notebook = nbformat.v4.new_notebook(metadata={
        "kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"},
        "language_info": {"name": "python", "file_extension": ".py"}})
    figure = nbformat.v4.new_output("display_data", data={"image/png": PIXEL, "text/plain": "<Figure>"})
    notebook.cells = [nbformat.v4.new_markdown_cell("# A notebook"),
                      nbformat.v4.new_code_cell("print(1 + 1)", execution_count=1, outputs=[figure])]
    nbformat.write(notebook, notebooks / "tiny.ipynb")

    def git(*arguments):  # this .gitignore alone: no user's or system's ignore rules
        return subprocess.run(["git", "-c", "core.excludesFile=", *arguments], cwd=repository, capture_output=True,
                              text=True, check=True, env=dict(os.environ, GIT_CONFIG_NOSYSTEM="1",
                                                              GIT_CONFIG_GLOBAL=os.devnull)).stdout

    git("init", "-q")
    git("add", ".gitignore", "notebooks/tiny.ipynb")
    for export in (["--to", "notebook", "--execute"], ["--to", "html"], ["--to", "slides"], ["--to", "markdown"],
                   ["--to", "script"]):
        subprocess.run([sys.executable, "-m", "nbconvert", *export, "notebooks/tiny.ipynb"], cwd=repository,
                       capture_output=True, text=True, check=True, timeout=300)
    written = sorted(p.name for p in notebooks.iterdir() if p.name != "tiny.ipynb")
    assert written == ["tiny.html", "tiny.md", "tiny.nbconvert.ipynb", "tiny.py", "tiny.slides.html", "tiny_files"]
    assert git("status", "--porcelain", "--untracked-files=all").splitlines() == [
        "A  .gitignore", "A  notebooks/tiny.ipynb"]
    shutil.copy(notebooks / "tiny.ipynb", notebooks / "scratch.ipynb")  # a notebook never added
    assert committed_notebooks(repository) == [notebooks / "tiny.ipynb"]
