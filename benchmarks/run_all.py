"""Run the benchmarks of this folder (bench_*.py, each with a ``main()``), one after another.

    python benchmarks/run_all.py                  # all of them, in name order
    python benchmarks/run_all.py fit render       # bench_fit.py, then bench_render.py
    python benchmarks/run_all.py bench_fit.py     # the same: a name with its prefix, its suffix or both
    python benchmarks/run_all.py 'fit*'           # a pattern: bench_fit.py and bench_fit_floor.py
    python benchmarks/run_all.py --list           # the names

A name picks that benchmark alone (``fit`` is bench_fit.py, not bench_fit_floor.py); a name
with ``*``, ``?`` or ``[`` is a shell-style pattern (quote it) and picks every benchmark it
matches. A name or pattern that picks none is an error (one line, exit 2) before any benchmark
runs. They run in the order given, each once. Each runs with its defaults, as when run alone
without arguments: its ``sys.argv`` is its own file name (the benchmarks with options read them
from ``sys.argv``; run one alone, ``python benchmarks/bench_stream.py --quick``, to give it some).
"""

from __future__ import annotations

import argparse
import fnmatch
import importlib
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
PATTERN_CHARACTERS = "*?["


def benchmarks(folder: Path = HERE) -> list[str]:
    """The benchmarks of ``folder``: the names of its ``bench_*.py`` files, sorted, without ``.py``."""
    return sorted(path.stem for path in folder.glob("bench_*.py"))


def select(words: list[str], available: list[str]) -> list[str]:
    """The benchmarks of ``available`` that ``words`` pick, in their order, each once; all of
    them when ``words`` is empty. Raises ValueError naming the first word that picks none."""
    chosen: list[str] = []
    for word in words:
        stem = Path(word).name.removesuffix(".py")
        stem = stem if stem.startswith("bench_") else f"bench_{stem}"
        pattern = any(character in stem for character in PATTERN_CHARACTERS)
        picked = fnmatch.filter(available, stem) if pattern else [stem] if stem in available else []
        if not picked:
            names = ", ".join(name.removeprefix("bench_") for name in available)
            raise ValueError(f"{word!r} {'matches' if pattern else 'names'} no benchmark; the benchmarks: {names}")
        chosen += [name for name in picked if name not in chosen]
    return chosen if words else list(available)


def run(names: list[str], folder: Path = HERE) -> None:
    """Import each benchmark of ``folder`` and call its ``main()``, with ``sys.argv`` its own file."""
    sys.path.insert(0, str(folder))
    argv = sys.argv
    try:
        for name in names:
            print(f"== {name}", flush=True)
            sys.argv = [str(folder / f"{name}.py")]
            importlib.import_module(name).main()
            print(flush=True)
    finally:
        sys.argv = argv
        sys.path.remove(str(folder))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="run_all.py", description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", metavar="NAME",
                        help="a benchmark (fit, bench_fit or bench_fit.py) or a quoted pattern ('fit*'); default: all")
    parser.add_argument("--list", action="store_true", help="print the benchmarks' names and exit")
    arguments = parser.parse_args(argv)
    available = benchmarks()
    if arguments.list:
        print("\n".join(available))
        return
    try:
        names = select(arguments.names, available)
    except ValueError as error:
        print(f"run_all.py: error: {error}", file=sys.stderr)
        raise SystemExit(2) from None
    run(names)


if __name__ == "__main__":
    main()
