"""The documentation site builds with ``mkdocs build --strict``: no broken link or reference.

Also checks what the build must contain beyond "no warning": the README as the home page with
its links rewritten to pages, the notebooks rendered with their figures, and the CLI reference
generated from the commands (every command and option that ``--help`` lists).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    pytest.importorskip("mkdocs", reason="the [docs] extra is not installed (pip install -e '.[docs]')")
    pytest.importorskip("mkdocstrings_handlers.python", reason="the [docs] extra is not installed")
    pytest.importorskip("mkdocs_jupyter", reason="the [docs] extra is not installed")
    output = tmp_path_factory.mktemp("site")
    environment = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    completed = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(output)],
        cwd=ROOT, env=environment, capture_output=True, text=True, timeout=600,
    )
    log = completed.stdout + completed.stderr
    warnings = [line for line in log.splitlines() if line.startswith(("WARNING", "ERROR"))]
    assert completed.returncode == 0 and not warnings, f"mkdocs build --strict failed:\n{log[-4000:]}"
    return output


def text_of(html_file: Path) -> str:
    return re.sub(r"<[^>]+>", " ", html_file.read_text(encoding="utf-8"))


@pytest.mark.slow
def test_home_page_is_the_readme_with_links_to_pages(site):
    home = (site / "index.html").read_text(encoding="utf-8")
    assert "Two commands" in home
    # README links docs/conventions.md and data_synth/README.md as files of the repository;
    # on the site they are the pages.
    assert 'href="conventions/"' in home
    assert 'href="data_synth/"' in home
    assert "docs/conventions.md" not in re.findall(r'href="([^"]*)"', home)


@pytest.mark.slow
def test_notebooks_are_rendered_with_their_figures(site):
    for notebook in sorted((ROOT / "notebooks").glob("*.ipynb")):
        page = site / "notebooks" / notebook.stem / "index.html"
        assert page.is_file(), f"{notebook.name} is not a page of the site"
        assert "data:image/png;base64," in page.read_text(encoding="utf-8"), f"{notebook.name}: no figure"


@pytest.mark.slow
def test_cli_reference_lists_every_command_and_option(site):
    import typer.main

    from invlight.cli import app

    page = text_of(site / "cli" / "index.html")
    root = typer.main.get_command(app)
    context = root.context_class(root, info_name="invlight")
    for name in root.list_commands(context):
        command = root.get_command(context, name)
        assert f"invlight {name}" in page
        for parameter in command.params:
            for option in parameter.opts:
                if option.startswith("-"):
                    assert option in page, f"invlight {name} {option} is missing from the CLI reference"


@pytest.mark.slow
def test_api_reference_documents_the_public_functions(site):
    page = text_of(site / "api" / "fit" / "index.html")
    assert "fit_lighting" in page and "FitResult" in page
    page = text_of(site / "api" / "irradiance" / "index.html")
    assert "irradiance_matrix" in page and "(..., 3)" in page
    # invlight.io lists its names in __init__.pyi (lazy_loader.attach_stub): the stub's names are
    # the page's members (docs/hooks/griffe_extensions.py), loaded from their modules
    html = (site / "api" / "io" / "index.html").read_text(encoding="utf-8")
    for name in ("read_image", "write_coefficients", "ImageStream", "MAX_IMAGE_PIXELS"):
        assert f'id="invlight.io.{name}"' in html, f"invlight.io.{name} has no entry in the API reference"
