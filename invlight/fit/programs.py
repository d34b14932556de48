"""The directional fit's program, traced once and kept: a serialized ``jax.export`` per key on disk.

JAX's persistent compilation cache (which the command line turns on) keeps XLA's compiled
programs, but a process still traces and lowers the fit's program to find the cache's key: for
the directional fit that was seconds of every run. Within :func:`program_cache` (the command
line's commands, ``invlight.cli._common.run_command``) a concrete directional fit instead loads
its lowered program (StableHLO, ``jax.export.Exported.serialize``) from the folder when it is
there, and exports and writes it there when it is not; the call of the loaded program is then
compiled, or loaded from the persistent compilation cache. The same program is run either way,
so the results are the jitted path's.

Safety:

- the key (:func:`program_key`) is a SHA-256 of everything the program depends on: the format
  of the entry, the versions of JAX, jaxlib, optimistix, lineax, equinox and numpy, the bytes of
  every source file of the installed ``invlight`` package (an edited checkout is a new key), the
  configuration, the arguments' shapes and dtypes, JAX's options that change tracing (x64,
  matmul precision, dtype promotion) and the backend: a stale entry is never found;
- an entry that cannot be read or deserialized, or whose arguments do not match, is ignored (the
  program is traced as without the cache and the entry written again); entries are written
  through a temporary file and renamed, so a reader never sees half of one;
- outside :func:`program_cache`, for traced arguments (``jax.jit``, ``jax.grad``, ``jax.vmap``
  of ``fit_lighting``) and without the ``flatbuffers`` package (JAX's serialization needs it)
  the program is the jitted one, as before.

The folder is the compilation cache's (``invlight-programs`` inside it): off with it
(``INVLIGHT_COMPILATION_CACHE=0``), trusted as it is (what it holds is run).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import importlib.metadata
import os
import tempfile
from pathlib import Path

#: The entry format; a change of what an entry holds or how it is read changes it (and the keys).
FORMAT = 1
#: The sub-folder of the compilation cache folder that holds the programs.
PROGRAMS_FOLDER = "invlight-programs"
#: XLA's CPU options for the directional fit's compilation: the fusions emitted to LLVM IR
#: directly instead of through XLA's MLIR fusion emitters. Compiling is then ~40% shorter (the
#: program has ~350 small fusions and the MLIR pipeline cost ~25 ms of CPU each) and the
#: executable runs as fast, with the same results (benchmarks/README.md, bench_directional).
CPU_COMPILER_OPTIONS = {"xla_cpu_use_fusion_emitters": False}

_folder: Path | None = None
#: This process's loaded programs, by key: the callable and its output's decoding.
loaded_programs: dict = {}


@contextlib.contextmanager
def program_cache(folder):
    """Within the block, concrete directional fits keep their programs in ``folder`` (None: off).

    The command line runs each command in it with its compilation cache folder
    (``invlight.cli._common.compilation_cache_folder``); the programs go to
    ``folder / PROGRAMS_FOLDER``, created readable by its owner only."""
    global _folder
    saved = _folder
    _folder = None if folder is None else Path(folder) / PROGRAMS_FOLDER
    try:
        yield _folder
    finally:
        _folder = saved


def program_folder() -> Path | None:
    """The folder of :func:`program_cache`'s block, or None outside one."""
    return _folder


@functools.cache
def compiler_options() -> dict:
    """:data:`CPU_COMPILER_OPTIONS` on the CPU backend when this jaxlib takes them, else {} (a
    jaxlib without the option refuses it at compile time: tried once on a one-operation program)."""
    import jax
    import numpy as np

    if jax.default_backend() != "cpu":
        return {}
    try:
        jax.jit(lambda x: x + 1).lower(np.float32(0)).compile(CPU_COMPILER_OPTIONS)
    except Exception:  # an unknown option: this jaxlib compiles the default way
        return {}
    return dict(CPU_COMPILER_OPTIONS)


@functools.cache
def environment_digest() -> str:
    """The versions of what the program is built from and the bytes of invlight's source files."""
    digest = hashlib.sha256(f"format {FORMAT}".encode())
    for name in ("jax", "jaxlib", "optimistix", "lineax", "equinox", "numpy"):
        try:
            version = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            version = "absent"
        digest.update(f"{name} {version}\n".encode())
    root = Path(__file__).resolve().parents[1]  # the invlight package
    for path in sorted(root.rglob("*.py")):
        digest.update(str(path.relative_to(root)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def program_key(name: str, config, arguments) -> str:
    """The entry's key: SHA-256 (hex) of :func:`environment_digest`, ``name``, the configuration
    (every field of the dataclass ``config``), the arguments' shapes and dtypes, JAX's options
    that change tracing, the backend and :func:`compiler_options`."""
    import jax

    fields = [(f.name, repr(getattr(config, f.name))) for f in dataclasses.fields(config)]
    shapes = [(tuple(a.shape), str(a.dtype), bool(getattr(a, "weak_type", False))) for a in arguments]
    options = [(option, repr(getattr(jax.config, option, None))) for option in (
        "jax_enable_x64", "jax_default_matmul_precision", "jax_numpy_dtype_promotion", "jax_numpy_rank_promotion",
        "jax_default_prng_impl", "jax_debug_nans", "jax_debug_infs")]
    text = repr((environment_digest(), name, type(config).__qualname__, fields, shapes, options,
                 jax.default_backend(), sorted(compiler_options().items())))
    return hashlib.sha256(text.encode()).hexdigest()


def _read(path: Path, arguments):
    """The ``Exported`` in ``path``, or None when it is absent, unreadable, corrupt or for other
    arguments."""
    import jax

    try:
        exported = jax.export.deserialize(bytearray(path.read_bytes()))
    except Exception:  # absent, unreadable or corrupt: traced again
        return None
    expected = [(tuple(a.shape), a.dtype) for a in arguments]
    if [(tuple(a.shape), a.dtype) for a in exported.in_avals] != expected:
        return None
    return exported


def _write(path: Path, exported) -> None:
    """Write ``exported`` to ``path`` through a temporary file (no reader sees half an entry); a
    folder that cannot be written means no entry, not an error."""
    try:
        blob = exported.serialize()
        path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=".tmp-")
        try:
            with os.fdopen(handle, "wb") as stream:
                stream.write(blob)
            os.replace(temporary, path)
        except BaseException:
            os.unlink(temporary)
            raise
    except (OSError, ImportError):  # read-only folder, full disk, no flatbuffers: no entry
        return


def cached_call(name: str, function, jitted, config, arguments, encode, decode):
    """``jitted(*arguments, config)``, the program kept in :func:`program_folder` under
    :func:`program_key`.

    ``function(*arguments, config)`` is the program (its output a pytree that ``encode`` maps to
    nested dicts and arrays, what ``jax.export`` serializes, and ``decode`` maps back), ``jitted``
    the same jitted with ``config`` static: what runs outside :func:`program_cache` or without
    ``flatbuffers``. The loaded program is compiled with :func:`compiler_options`, as ``jitted``
    should be."""
    import jax

    folder = program_folder()
    if folder is None or not _can_serialize():
        return jitted(*arguments, config)
    key = program_key(name, config, arguments)
    call = loaded_programs.get(key)
    if call is None:
        path = folder / f"{name}-{key}.exported"
        exported = _read(path, arguments)
        if exported is None:
            specs = [jax.ShapeDtypeStruct(a.shape, a.dtype) for a in arguments]
            exported = jax.export.export(jax.jit(lambda *a: encode(function(*a, config))))(*specs)
            _write(path, exported)
        call = jax.jit(exported.call, compiler_options=compiler_options() or None)
        loaded_programs[key] = call
    return decode(call(*arguments))


@functools.cache
def _can_serialize() -> bool:
    """Whether JAX's serialization of exported programs can run (it needs ``flatbuffers``)."""
    import importlib.util

    return importlib.util.find_spec("flatbuffers") is not None

