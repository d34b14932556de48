"""The directional fit's kept programs (invlight/fit/programs.py): a serialized ``jax.export``
entry per key in the command line's cache folder.

Checks: within ``program_cache`` a fit writes one entry and a later fit (the process's memory of
loaded programs cleared, as in a new process) runs from it without tracing the fit, with the
same result as the fit without the cache; a corrupt or truncated entry is ignored and written
again; the key changes with the configuration, the shapes and the source digest; outside the
block, for traced inputs and with ``INVLIGHT_COMPILATION_CACHE=0`` no entry is written.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from invlight.fit import Solver, fit_lighting
from invlight.fit import programs
from invlight.fit._directional_config import DirectionalConfig
from invlight.lights import Directional

from helpers import sphere_normals

LIGHT = np.array([0.4, 0.3, 0.87]) / np.linalg.norm([0.4, 0.3, 0.87])
#: A step limit no other test uses: the fits here are this file's own programs.
SOLVER = Solver(max_steps=61)


def photo(size=20, seed=0):
    normals = sphere_normals(size)
    inside = np.any(normals != 0, axis=-1)
    shading = np.clip(normals @ LIGHT, 0, None)[..., None] * [0.8, 0.6, 0.5] / np.pi + [0.03, 0.02, 0.04]
    noise = np.random.default_rng(seed).normal(0, 0.002, shading.shape)
    return np.where(inside[..., None], shading + noise, 0.0).astype(np.float32), normals


def fit(image, normals):
    return fit_lighting(image, normals, model=Directional(), solver=SOLVER)


class Traces:
    """How many times the directional fit's program is traced while installed (calls of the
    Python function that ``jax.export`` and ``jax.jit`` trace)."""

    def __init__(self, monkeypatch):
        import invlight.fit._parametric as parametric

        self.count = 0
        # Both of the directional fit's programs: on the used rows alone, and on every row.
        for name in ("fit_used_rows_jit", "fit_directional_jit"):
            original = getattr(parametric, name)

            def counted(*arguments, original=original):
                self.count += 1
                return original(*arguments)

            monkeypatch.setattr(parametric, name, counted)


def assert_same_fit(a, b):
    assert jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b)
    assert a.model == b.model and a.robust == b.robust and bool(a.success) == bool(b.success)
    assert a.message == b.message
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-6, atol=1e-9)


def entries(folder: Path):
    return sorted((folder / programs.PROGRAMS_FOLDER).glob("*.exported"))


@pytest.fixture
def forget(monkeypatch):
    """The process's loaded programs emptied for the test (as in a new process), restored after."""
    monkeypatch.setattr(programs, "loaded_programs", {})
    return lambda: programs.loaded_programs.clear()


@pytest.mark.parametrize("steps", [SOLVER.max_steps, 1])
def test_a_kept_program_runs_without_tracing_and_gives_the_same_fit(tmp_path, forget, monkeypatch, steps):
    # One step: a fit that stops short (its status, not "successful", read back too).
    image, normals = photo()
    solver = Solver(max_steps=steps)
    plain = fit_lighting(image, normals, model=Directional(), solver=solver)
    traces = Traces(monkeypatch)
    with programs.program_cache(tmp_path):
        written = fit_lighting(image, normals, model=Directional(), solver=solver)
        assert len(entries(tmp_path)) == 1 and traces.count == 1
        forget()
        loaded = fit_lighting(image, normals, model=Directional(), solver=solver)
    assert traces.count == 1
    assert bool(plain.success) == (steps > 1)
    assert_same_fit(written, plain)
    assert_same_fit(loaded, plain)


@pytest.mark.parametrize("damage", ["garbage", "truncated", "empty"])
def test_a_corrupt_entry_is_ignored_and_written_again(tmp_path, forget, damage):
    image, normals = photo()
    with programs.program_cache(tmp_path):
        first = fit(image, normals)
        (entry,) = entries(tmp_path)
        blob = entry.read_bytes()
        entry.write_bytes({"garbage": os.urandom(len(blob)), "truncated": blob[: len(blob) // 2], "empty": b""}[damage])
        forget()
        again = fit(image, normals)
    assert_same_fit(again, first)
    exported = jax.export.deserialize(bytearray(entry.read_bytes()))  # the program exported again
    assert [a.shape for a in exported.in_avals] == [a.shape for a in jax.export.deserialize(bytearray(blob)).in_avals]


def test_the_key_follows_the_configuration_the_shapes_and_the_sources(monkeypatch):
    config = DirectionalConfig(lights=1, ambient="constant", robust="none", robust_scale=None, per_image=False,
                               per_image_normals=False, albedo_layout=(), max_steps=61, rtol=1e-4, atol=1e-6)
    arguments = [jax.ShapeDtypeStruct((1, 448, 3), np.float32), jax.ShapeDtypeStruct((), np.int32)]
    key = programs.program_key("fit", config, arguments)
    assert key == programs.program_key("fit", config, list(arguments))
    assert key != programs.program_key("fit", dataclasses.replace(config, max_steps=62), arguments)
    assert key != programs.program_key("fit", dataclasses.replace(config, robust="huber"), arguments)
    assert key != programs.program_key("fit", config, [jax.ShapeDtypeStruct((1, 512, 3), np.float32),
                                                        arguments[1]])
    assert key != programs.program_key("fit", config, [jax.ShapeDtypeStruct((1, 448, 3), np.float64),
                                                        arguments[1]])
    assert key != programs.program_key("other", config, arguments)
    monkeypatch.setattr(programs, "environment_digest", lambda: "an edited checkout")
    assert key != programs.program_key("fit", config, arguments)


def test_the_source_digest_reads_every_source_file(tmp_path, monkeypatch):
    # An edit anywhere in the package's sources is a new key: the digest of a copy with one byte
    # changed in one module differs.
    root = Path(programs.__file__).resolve().parents[1]
    assert programs.environment_digest() == programs.environment_digest.__wrapped__()
    copy = tmp_path / "invlight"
    for path in root.rglob("*.py"):
        target = copy / path.relative_to(root)
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(path.read_bytes())
    monkeypatch.setattr(programs, "__file__", str(copy / "fit" / "programs.py"))
    same = programs.environment_digest.__wrapped__()
    (copy / "lights" / "_directional.py").write_text((copy / "lights" / "_directional.py").read_text() + "\n#")
    assert programs.environment_digest.__wrapped__() != same
    assert same == programs.environment_digest()


def test_outside_the_block_and_for_traced_inputs_nothing_is_kept(tmp_path, forget):
    image, normals = photo()
    fit(image, normals)
    assert not (tmp_path / programs.PROGRAMS_FOLDER).exists()
    with programs.program_cache(tmp_path):
        traced = jax.jit(lambda im: fit(im, normals).model_parameters["directions"])(image)
    assert entries(tmp_path) == []
    np.testing.assert_allclose(np.asarray(traced), np.asarray(fit(image, normals).params["directions"]), atol=1e-6)
    with programs.program_cache(None):
        assert programs.program_folder() is None
    assert programs.program_folder() is None


def test_the_command_line_keeps_programs_in_its_cache_and_not_with_it_off(tmp_path):
    from invlight.io import write_exr

    image, normals = photo(size=18)
    np.save(tmp_path / "normals.npy", normals)
    write_exr(tmp_path / "image.exr", image)
    command = [sys.executable, "-m", "invlight", "fit", str(tmp_path / "image.exr"), str(tmp_path / "normals.npy"),
               "--model", "directional", "-o"]
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_COMPILATION_CACHE", "JAX_PERSISTENT"))}
    on, off = tmp_path / "on", tmp_path / "off"
    for folder, setting, output in ((on, str(on), "a.json"), (off, "0", "b.json")):
        done = subprocess.run(command + [str(tmp_path / output)], env=dict(env, INVLIGHT_COMPILATION_CACHE=setting,
                                                                           XDG_CACHE_HOME=str(off)),
                              capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
    assert len(entries(on)) == 1
    assert not off.exists()
    written = [json.loads((tmp_path / name).read_text()) for name in ("a.json", "b.json")]
    for lights in written:
        lights.pop("command")
    assert written[0] == written[1]
