"""MkDocs hook of the documentation site (mkdocs.yml ``hooks:``).

Three jobs that no maintained plugin does for this layout:

- **Repository files as pages.** The home page is the repository's README.md, and the notebooks,
  ``data_synth/README.md`` and ``benchmarks/README.md`` are pages too, read where they live
  rather than copied into docs/ (where copies would drift).
- **Links between repository files.** Those files, and the pages in docs/, link to each other
  by their paths in the repository (``docs/conventions.md``, ``../data_synth/README.md``), so that
  they read on a code-hosting site. Each link whose target is a file of the site is rewritten
  into the link between the two pages; any other relative link is left for MkDocs to check
  (``--strict`` fails on a broken one).
- **The CLI reference** (``cli.md``), generated from the typer commands themselves: usage line,
  help text and every argument and option with the help record ``--help`` prints. (mkdocs-click
  cannot read the commands: typer ships its own copy of click, whose classes it does not know.)
"""

from __future__ import annotations

import html
import posixpath
import re
import sys
from pathlib import Path

from mkdocs.plugins import event_priority
from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parents[2]

#: Repository files shown as pages: site path ← repository path.
REPOSITORY_PAGES = {
    "index.md": "README.md",
    "data_synth/README.md": "data_synth/README.md",
    "benchmarks/README.md": "benchmarks/README.md",
    # not what `jupyter nbconvert` writes beside a notebook (x.nbconvert.ipynb, git-ignored)
    **{f"notebooks/{path.name}": f"notebooks/{path.name}" for path in sorted((ROOT / "notebooks").glob("*.ipynb"))
       if not path.name.endswith(".nbconvert.ipynb")},
}

# A Markdown link or image target: ](target) or ](target "title").
_LINK = re.compile(r"(\]\()([^)\s]+)((?:\s+\"[^\"]*\")?\))")
_FENCE = re.compile(r"^\s*(```|~~~)")


@event_priority(100)  # before mkdocs-jupyter's on_files, which turns the .ipynb files into pages
def on_files(files, config):
    for site_path, repository_path in REPOSITORY_PAGES.items():
        if site_path == repository_path:  # a plain file (mkdocs-jupyter wraps these)
            files.append(File(site_path, src_dir=str(ROOT), dest_dir=config.site_dir,
                              use_directory_urls=config.use_directory_urls))
        else:
            files.append(File.generated(config, site_path, abs_src_path=str(ROOT / repository_path)))
    files.append(File.generated(config, "cli.md", content=cli_reference()))
    return files


def on_page_markdown(markdown, page, config, files):
    if page.file.abs_src_path is None:  # generated (the CLI reference): no repository links
        return markdown
    by_source = {Path(f.abs_src_path).resolve(): f for f in files if f.abs_src_path is not None}
    here = Path(page.file.abs_src_path).resolve().parent
    page_directory = posixpath.dirname(page.file.src_uri)

    def rewrite(match):
        target = match.group(2)
        if re.match(r"^[a-z][a-z0-9+.-]*:|^#|^/", target):  # a URL, an anchor, a site-absolute path
            return match.group(0)
        path, hash_, anchor = target.partition("#")
        page_file = by_source.get((here / path).resolve()) if path else None
        if page_file is None:
            return match.group(0)
        relative = posixpath.relpath(page_file.src_uri, page_directory or ".")
        return f"{match.group(1)}{relative}{hash_}{anchor}{match.group(3)}"

    lines, fenced = [], False
    for line in markdown.split("\n"):
        if _FENCE.match(line):
            fenced = not fenced
        lines.append(line if fenced else _LINK.sub(rewrite, line))
    return "\n".join(lines)


def cli_reference() -> str:
    """The CLI reference page: every command of ``invlight`` as its ``--help`` describes it."""
    sys.path.insert(0, str(ROOT))  # document the checkout being built, whatever is installed
    import typer.main

    from invlight.cli import app

    root = typer.main.get_command(app)
    root_context = root.context_class(root, info_name="invlight")
    parts = [
        "# Command line",
        "",
        "Generated from the commands themselves when the site is built: what `invlight COMMAND "
        "--help` prints, as tables. Every command prints one line `invlight: error: …` and exits "
        "non-zero on bad input.",
        "",
        html.escape(root.help or ""),
        "",
        "| command | what it does |",
        "|---|---|",
    ]
    names = [name for name in root.list_commands(root_context) if not root.get_command(root_context, name).hidden]
    for name in names:
        command = root.get_command(root_context, name)
        parts.append(f"| [`invlight {name}`](#invlight-{name}) | {_cell(command.get_short_help_str(limit=200))} |")
    parts += ["", "Options of `invlight` itself:", "", *_parameter_table(root, root_context)]
    for name in names:
        command = root.get_command(root_context, name)
        context = command.context_class(command, info_name=name, parent=root_context)
        parts += [
            "",
            f"## invlight {name}",
            "",
            "```text",
            command.get_usage(context),
            "```",
            "",
            html.escape(command.help or ""),
            "",
            *_parameter_table(command, context),
        ]
    return "\n".join(parts) + "\n"


def _parameter_table(command, context) -> list[str]:
    rows = ["| argument or option | description |", "|---|---|"]
    for parameter in command.get_params(context):
        record = parameter.get_help_record(context)
        if record is None:  # hidden
            continue
        names, description = record
        rows.append(f"| `{names.replace('|', '¦')}` | {_cell(description)} |")
    return rows


def _cell(text: str) -> str:
    """Help text as one Markdown table cell: one line, no HTML, no table or emphasis syntax."""
    text = html.escape(" ".join(text.split()))
    return re.sub(r"([|*_`\[\]])", r"\\\1", text)
