"""Every test that reads ../shared/data carries the ``shared_data`` marker.

Two rules keep it so: tests get the shared data only from tests/conftest.py's fixtures
(``shared_data``, or ``shared_data_if_present``), never by building the path themselves (an
``ast`` scan of tests/); and conftest's ``pytest_runtest_setup`` fails a test that takes those
fixtures, at any depth, without the marker, also where the data is absent. Each rule is shown
failing here on planted code. (A notebook builds its own path: tests/test_notebooks.py marks the
runs of those notebooks whose code does, found by the same scan.)
"""

from __future__ import annotations

import ast
from pathlib import Path

import helpers
from helpers import shared_data_references

TESTS = Path(__file__).resolve().parent


def _scanner_lines() -> set[int]:
    """The lines of helpers.py that define the scan itself (its patterns name what it looks for)."""
    tree = ast.parse(Path(helpers.__file__).read_text(encoding="utf-8"))
    lines: set[int] = set()
    for node in tree.body:
        names = [node.name] if isinstance(node, ast.FunctionDef) else [
            t.id for t in getattr(node, "targets", []) if isinstance(t, ast.Name)]
        if set(names) & {"shared_data_references", "_SHARED_LITERAL", "_SHARED_NAMES"}:
            lines |= set(range(node.lineno, node.end_lineno + 1))
    return lines


def test_no_test_reaches_the_shared_data_by_itself():
    found = {}
    for path in sorted(TESTS.rglob("*.py")):
        if "node_modules" in path.parts:  # tests/node's npm packages (node-gyp has Python files)
            continue
        # conftest.py is the one place that says where the shared data is; this file plants the
        # patterns and points planted runs at a folder of its own.
        if path.name == "conftest.py" or path == Path(__file__).resolve():
            continue
        places = shared_data_references(path.read_text(encoding="utf-8"))
        if path.name == "helpers.py":
            places = [(line, what) for line, what in places if line not in _scanner_lines()]
        if places:
            found[str(path.relative_to(TESTS))] = places
    assert found == {}, f"take the shared_data fixture (and its marker) instead: {found}"
    # The scan sees the real thing: conftest's own path to the data.
    conftest = shared_data_references((TESTS / "conftest.py").read_text(encoding="utf-8"))
    assert '/ "shared"' in [what for _, what in conftest], conftest


def test_the_scan_finds_each_way_of_building_the_path():
    planted = {
        'Path(__file__).resolve().parents[2] / "shared" / "data" / "diligent"': '/ "shared"',
        'os.path.join(root, "shared", "data")': 'join(…, "shared", …)',
        'Path(root, "shared")': 'Path(…, "shared", …)',
        'read_image("../shared/data/envmaps/grace.hdr")': "'../shared/data/envmaps/grace.hdr'",
        'Path("/work/shared/data")': "'/work/shared/data'",
        'request.getfixturevalue("shared_data")': "getfixturevalue('shared_data')",
        "from conftest import shared_data_path": "shared_data_path",
        'os.environ.get("INVLIGHT_SHARED_DATA")': "'INVLIGHT_SHARED_DATA'",
    }
    for source, what in planted.items():
        assert [w for _, w in shared_data_references(source)] == [what], source
    for fine in ['fit_lighting(images, normals, exposure="shared")', 'shared_data / "envmaps" / "grace.hdr"',
                 'assert "../shared/data (beside the repository) is absent" in text', "shared = tmp_path / 'n.npy'"]:
        assert shared_data_references(fine) == [], fine


PLANTED = '''
import pytest


@pytest.fixture(scope="module")
def probe(shared_data):
    return shared_data / "probe.hdr"


def test_unmarked(shared_data):
    assert shared_data.is_dir()


def test_unmarked_through_a_fixture(probe):
    assert probe.name == "probe.hdr"


def test_unmarked_if_present(shared_data_if_present):
    pass


@pytest.mark.shared_data
def test_marked(shared_data):
    assert shared_data.is_dir()


@pytest.mark.shared_data
class TestMarkedClass:
    def test_through_a_fixture(self, probe):
        assert probe.name == "probe.hdr"


def test_without_shared_data(tmp_path):
    assert tmp_path.is_dir()
'''


def _run_planted(pytester, monkeypatch, data: Path):
    pytester.makeconftest((TESTS / "conftest.py").read_text(encoding="utf-8"))
    pytester.makeini("[pytest]\nmarkers =\n    shared_data: reads ../shared/data\n")
    pytester.makepyfile(test_planted=PLANTED)
    monkeypatch.setenv("INVLIGHT_SHARED_DATA", str(data))
    return pytester.runpytest("-p", "no:randomly", "-p", "no:cacheprovider", "-rA")


def test_an_unmarked_test_of_the_shared_data_fails(pytester, monkeypatch, tmp_path):
    result = _run_planted(pytester, monkeypatch, tmp_path)  # the data is "present": an empty folder
    result.assert_outcomes(passed=3, errors=3)
    for name in ("test_unmarked", "test_unmarked_through_a_fixture", "test_unmarked_if_present"):
        result.stdout.fnmatch_lines([f"test_planted.py::{name} reads ../shared/data *"
                                     "has no @pytest.mark.shared_data marker"])


def test_an_unmarked_test_fails_also_where_the_shared_data_is_absent(pytester, monkeypatch, tmp_path):
    result = _run_planted(pytester, monkeypatch, tmp_path / "absent")
    result.assert_outcomes(passed=1, skipped=2, errors=3)
    result.stdout.fnmatch_lines(["*SKIPPED*../shared/data is not present*"])
