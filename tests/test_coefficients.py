"""Coefficient files: the JSON format of docs/conventions.md and (9, 3) .npy."""

from __future__ import annotations

import json

import numpy as np
import pytest

import invlight as il
from invlight.io import coefficients_document, json_default


def coeffs(seed=0):
    return np.random.default_rng(seed).normal(size=(9, 3))


def test_json_round_trip_is_exact(tmp_path):
    c = coeffs()
    path = il.write_coefficients(tmp_path / "c.json", c, frame="rh01", metadata={"source": "x.hdr"})
    back, document = il.read_coefficients(path, with_document=True)
    np.testing.assert_array_equal(back, c)  # repr of float64 round-trips exactly
    assert document["frame"] == "rh01"
    assert document["source"] == "x.hdr"


def test_json_document_layout_is_conventions(tmp_path):
    c = coeffs(1)
    path = il.write_coefficients(tmp_path / "c.json", c)
    document = json.loads(path.read_text(encoding="utf-8"))
    assert document["format"] == "invlight-sh"
    assert document["version"] == 1
    assert document["frame"] == "world"
    assert document["order"] == [[0, 0], [1, -1], [1, 0], [1, 1], [2, -2], [2, -1], [2, 0], [2, 1], [2, 2]]
    assert np.asarray(document["coefficients"]).shape == (9, 3)
    matrices = np.asarray(document["irradiance_matrix"])
    assert matrices.shape == (3, 4, 4)
    np.testing.assert_allclose(matrices, il.irradiance_matrix(c.astype(np.float32)), rtol=1e-5, atol=1e-6)


def test_json_default_writes_numpy_values_paths_and_arrays():
    """The one JSON default of the coefficient files and the viewer page."""
    from pathlib import Path

    import jax.numpy as jnp

    values = {"f": np.float32(1.5), "i": np.int64(3), "b": np.bool_(True), "a": np.arange(3),
              "p": Path("a/b.json"), "j": jnp.asarray([0.25, 2.0])}
    assert json.loads(json.dumps(values, default=json_default)) == {
        "f": 1.5, "i": 3, "b": True, "a": [0, 1, 2], "p": "a/b.json", "j": [0.25, 2.0]}
    with pytest.raises(TypeError, match="not JSON serialisable: object"):
        json.dumps({"x": object()}, default=json_default)


def test_npy_round_trip_and_reading_plain_arrays(tmp_path):
    c = coeffs(2)
    il.write_coefficients(tmp_path / "c.npy", c)
    np.testing.assert_array_equal(il.read_coefficients(tmp_path / "c.npy"), c)
    np.save(tmp_path / "plain.npy", c.astype(np.float32))
    np.testing.assert_array_equal(il.read_coefficients(tmp_path / "plain.npy"), c.astype(np.float32))


def test_higher_order_files(tmp_path):
    c = np.random.default_rng(3).normal(size=(25, 3))
    path = il.write_coefficients(tmp_path / "c.json", c)
    back, document = il.read_coefficients(path, with_document=True)
    np.testing.assert_array_equal(back, c)
    assert document["order"][-1] == [4, 4]
    assert "irradiance_matrix" not in document  # the quadratic form exists for l ≤ 2 only


def test_write_is_atomic_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "c.json"
    il.write_coefficients(path, coeffs())
    with pytest.raises(il.InvlightError):
        il.write_coefficients(path, np.full((9, 3), np.nan))  # refused before anything is written
    assert il.read_coefficients(path).shape == (9, 3)  # the old file is intact
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.json"]


def test_metadata_cannot_override_format_fields():
    with pytest.raises(il.InvlightError, match="reserved"):
        coefficients_document(coeffs(), metadata={"coefficients": []})


@pytest.mark.parametrize(
    "name, content, message",
    [
        ("a.json", "{not json", "not a JSON coefficient file"),
        ("b.json", json.dumps({"format": "other"}), "not an invlight coefficient file"),
        ("c.json", json.dumps({"format": "invlight-sh", "version": 7, "coefficients": []}), "version 7"),
        ("d.json", json.dumps({"format": "invlight-sh", "version": 1, "coefficients": [[1, 2, 3]] * 8}), r"shape \(9, 3\).*got \(8, 3\)"),
        ("e.json", json.dumps({"format": "invlight-sh", "version": 1, "frame": "y-up", "coefficients": [[1, 2, 3]] * 9}), "unknown frame 'y-up'"),
        ("f.json", '{"format": "invlight-sh", "version": 1, "coefficients": [[NaN, 0, 0]' + ", [0, 0, 0]" * 8 + "]}", "NaN or Inf"),
    ],
)
def test_bad_files_give_clear_errors(tmp_path, name, content, message):
    path = tmp_path / name
    path.write_text(content, encoding="utf-8")
    with pytest.raises(il.InvlightError, match=message) as info:
        il.read_coefficients(path)
    assert name in str(info.value)


def test_missing_and_wrong_shape_npy(tmp_path):
    with pytest.raises(il.InvlightError, match="no such file"):
        il.read_coefficients(tmp_path / "missing.json")
    np.save(tmp_path / "bad.npy", np.zeros((9, 4)))
    with pytest.raises(il.InvlightError, match=r"bad.npy: coefficients must have shape \(9, 3\).*got \(9, 4\)"):
        il.read_coefficients(tmp_path / "bad.npy")
    with pytest.raises(il.InvlightError, match="end in .json or .npy"):
        il.write_coefficients(tmp_path / "c.txt", coeffs())


def test_written_files_follow_the_umask(tmp_path):
    import os
    import stat

    old = os.umask(0o022)
    try:
        path = il.write_coefficients(tmp_path / "c.json", coeffs())
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644


# ---- properties (hypothesis): the reader against arbitrary documents

from hypothesis import HealthCheck, example, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from invlight.errors import InvlightError  # noqa: E402
from invlight.frames import FRAMES  # noqa: E402

_FILES = settings(max_examples=40, deadline=None,
                  suppress_health_check=[HealthCheck.function_scoped_fixture])
_FLOATS = st.floats(allow_nan=False, allow_infinity=False, width=64)


def _json_values(floats):
    return st.recursive(
        st.none() | st.booleans() | st.integers() | floats | st.text(max_size=8),
        lambda children: st.lists(children, max_size=6) | st.dictionaries(
            st.text(max_size=8), children, max_size=6),
        max_leaves=20)


_JSON = _json_values(st.floats())  # NaN and Inf too (json.dumps writes them as NaN, Infinity)
_FINITE_JSON = _json_values(_FLOATS)


@st.composite
def _documents(draw):
    """JSON documents, most of them close to a coefficient file (so checks past the first run)."""
    document = draw(st.dictionaries(st.text(max_size=8), _JSON, max_size=4))
    if draw(st.booleans()):
        document["format"] = draw(st.sampled_from(["invlight-sh", "invlight-sh", "other"]))
        document["version"] = draw(st.sampled_from([1, 1, 1, 2, "1", None, 1.0, True]))
    if draw(st.booleans()):
        document["frame"] = draw(st.sampled_from(sorted(FRAMES)) | _JSON)
    if draw(st.booleans()):
        rows = draw(st.sampled_from([0, 1, 4, 8, 9, 16]))
        document["coefficients"] = draw(st.lists(
            st.lists(_FLOATS | st.integers() | _JSON, min_size=3, max_size=3) | _JSON,
            min_size=rows, max_size=rows))
    if draw(st.booleans()):
        document["order"] = draw(_JSON | st.just([[0, 0], [1, -1], [1, 0], [1, 1], [2, -2],
                                                   [2, -1], [2, 0], [2, 1], [2, 2]]))
    return document if draw(st.integers(0, 9)) else draw(_JSON)


@_FILES
@given(order=st.integers(0, 3), data=st.data(), frame=st.sampled_from(sorted(FRAMES)),
       metadata=st.dictionaries(st.text(max_size=8).filter(lambda k: k not in {
           "format", "version", "frame", "order", "coefficients", "irradiance_matrix"}),
           _FINITE_JSON, max_size=3))
def test_property_valid_files_round_trip(tmp_path, order, data, frame, metadata):
    rows = (order + 1) ** 2
    values = np.array(data.draw(st.lists(st.lists(_FLOATS, min_size=3, max_size=3),
                                         min_size=rows, max_size=rows)), np.float64)
    path = il.write_coefficients(tmp_path / "c.json", values, frame=frame, metadata=metadata)
    back, document = il.read_coefficients(path, with_document=True)
    np.testing.assert_array_equal(back, values)
    assert back.dtype == np.float64 and document["frame"] == frame
    for key, value in metadata.items():
        assert document[key] == json.loads(json.dumps(value)), key  # tuples come back as lists


def test_metadata_that_json_cannot_hold_is_an_invlight_error(tmp_path):
    for metadata in ({"fit": {"rms": [float("inf")]}}, {"source": object()}):
        with pytest.raises(InvlightError, match="c.json: metadata cannot be written as JSON"):
            il.write_coefficients(tmp_path / "c.json", coeffs(), metadata=metadata)
        assert list(tmp_path.iterdir()) == []


@_FILES
@given(document=_documents())
@example(document={"format": "invlight-sh", "version": 1, "frame": "gltf", "coefficients": [[1, 2.5, -3]]})
@example(document={"format": "invlight-sh", "version": 1, "coefficients": [[1, 2, 3]] * 4,
                   "order": [[0, 0], [1, -1], [1, 0], [1, 2]]})
def test_property_arbitrary_json_reads_or_raises_invlight_error(tmp_path, document):
    path = tmp_path / "c.json"
    path.write_text(json.dumps(document), encoding="utf-8")
    try:
        coefficients, read = il.read_coefficients(path, with_document=True)
    except InvlightError as error:
        assert str(path) in str(error) and "\n" not in str(error)
        return
    # A result is a valid coefficient file: the reader accepted exactly what the format allows.
    assert read["format"] == "invlight-sh" and read["version"] == 1
    assert read.get("frame", "world") in FRAMES
    rows = coefficients.shape[0]
    assert coefficients.dtype == np.float64 and coefficients.shape == (rows, 3)
    assert int(np.sqrt(rows)) ** 2 == rows >= 1 and np.isfinite(coefficients).all()
    np.testing.assert_array_equal(coefficients, np.asarray(document["coefficients"], np.float64))


def test_higher_order_light_entry_round_trips_and_is_checked(tmp_path):
    """A fit of order-4 light: "coefficients" stay its 9 × 3 order-2 part (what every reader
    takes), "higher_order_coefficients" hold all 25 rows, read back exactly; broken entries
    (shape, NaN, first rows that differ) are refused on reading, naming the file and the key."""
    light = np.random.default_rng(3).normal(size=(25, 3))
    path = il.write_coefficients(tmp_path / "c.json", light[:9], frame="rh01", higher_order=light)
    back, document = il.read_coefficients(path, with_document=True)
    np.testing.assert_array_equal(back, light[:9])
    np.testing.assert_array_equal(il.io.read_higher_order(path, document), light)
    assert il.io.read_higher_order(path, {"coefficients": light[:9].tolist()}) is None
    with pytest.raises(il.InvlightError, match=r"first 9 rows must equal \"coefficients\""):
        il.write_coefficients(tmp_path / "d.json", light[:9] + 1.0, higher_order=light)
    with pytest.raises(il.InvlightError, match=r"with L >= 3"):
        il.write_coefficients(tmp_path / "d.json", light[:9], higher_order=light[:12])
    with pytest.raises(il.InvlightError, match=r"\.npy coefficient file holds one array"):
        il.write_coefficients(tmp_path / "d.npy", light[:9], higher_order=light)
    assert not (tmp_path / "d.json").exists() and not (tmp_path / "d.npy").exists()
    original = json.loads(path.read_text())
    for broken, message in [
        (light[:16, :2].tolist(), r"shape \(\(L\+1\)\^2, 3\)"),
        (light[:10].tolist(), r"got \(10, 3\)"),
        ([[1.0, 2.0, "x"]] * 16, r"must be a list of \[r, g, b\] rows"),
        (np.where(np.arange(25)[:, None] == 20, np.nan, light).tolist(), r"NaN or Inf"),
        ((light + np.eye(25, 3)).tolist(), r"first 9 rows must equal"),
    ]:
        text = json.dumps(dict(original, higher_order_coefficients=broken))  # NaN as JSON5 NaN
        (tmp_path / "bad.json").write_text(text)
        with pytest.raises(il.InvlightError, match=r"bad\.json: \"higher_order_coefficients\".*" + message):
            il.read_coefficients(tmp_path / "bad.json")
