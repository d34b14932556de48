"""benchmarks/run_all.py picks benchmarks by name or pattern and runs each as if alone; no
benchmark runs here (planted ones in a temporary folder stand in for them)."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

RUN_ALL = Path(__file__).resolve().parents[1] / "benchmarks" / "run_all.py"


@pytest.fixture(scope="module")
def run_all():
    # benchmarks/ is a folder of scripts, not a package: the module is loaded from its file.
    spec = importlib.util.spec_from_file_location("run_all", RUN_ALL)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_benchmarks_are_the_bench_files(run_all):
    available = run_all.benchmarks()
    assert available == sorted(p.name[:-3] for p in RUN_ALL.parent.iterdir() if p.name.startswith("bench_")
                               and p.suffix == ".py")
    assert {"bench_fit", "bench_fit_floor", "bench_render"} <= set(available)


def test_a_name_picks_that_benchmark_alone_in_the_order_given(run_all):
    available = run_all.benchmarks()
    assert run_all.select([], available) == available
    # "fit" is bench_fit, not also bench_fit_floor (a substring match took both)
    assert run_all.select(["fit"], available) == ["bench_fit"]
    assert run_all.select(["render", "bench_fit", "benchmarks/bench_fit_floor.py"], available) == [
        "bench_render", "bench_fit", "bench_fit_floor"]
    assert run_all.select(["fit", "fit"], available) == ["bench_fit"]


def test_a_pattern_picks_every_benchmark_it_matches(run_all):
    available = ["bench_fit", "bench_fit_floor", "bench_render"]
    assert run_all.select(["fit*"], available) == ["bench_fit", "bench_fit_floor"]
    assert run_all.select(["*floor", "bench_f*"], available) == ["bench_fit_floor", "bench_fit"]
    assert run_all.select(["[rf]*"], available) == available


def test_a_word_that_picks_no_benchmark_is_an_error_naming_it(run_all):
    available = ["bench_fit", "bench_render"]
    with pytest.raises(ValueError, match=r"^'fitt' names no benchmark; the benchmarks: fit, render$"):
        run_all.select(["fit", "fitt"], available)
    with pytest.raises(ValueError, match=r"^'x\*' matches no benchmark"):
        run_all.select(["x*"], available)


def test_the_command_line_refuses_an_unknown_name_in_one_line_before_running_any(tmp_path):
    # bench_fit is named first: had it run, its output would be on stdout.
    result = subprocess.run([sys.executable, str(RUN_ALL), "fit", "no_such_bench"], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 2
    assert result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("run_all.py: error: 'no_such_bench' names no benchmark; "
                                                   "the benchmarks: batch, "), result.stderr


def test_each_benchmark_runs_with_its_own_argv(run_all, tmp_path, capsys, monkeypatch):
    # A benchmark that reads sys.argv (bench_exposure: int(sys.argv[1])) was given run_all's
    # selection; now each sees its own file name alone, and run_all's argv is back afterwards.
    for name in ("bench_one", "bench_two"):
        (tmp_path / f"{name}.py").write_text(f"import sys\n\ndef main():\n    print('{name}', sys.argv)\n")
    monkeypatch.setattr(sys, "argv", ["run_all.py", "two", "one"])
    names = run_all.select(sys.argv[1:], run_all.benchmarks(tmp_path))
    run_all.run(names, tmp_path)
    out = capsys.readouterr().out
    assert out.splitlines() == ["== bench_two", f"bench_two [{str(tmp_path / 'bench_two.py')!r}]", "",
                                "== bench_one", f"bench_one [{str(tmp_path / 'bench_one.py')!r}]", ""]
    assert sys.argv == ["run_all.py", "two", "one"] and str(tmp_path) not in sys.path
