"""Fixtures and oracles shared by several test modules (no test module imports another).

Every oracle here is written from the paper (PAPER.md) and docs/conventions.md, independently
of the invlight code it checks: eq 3 with the paper's printed constants, Â_l of eq 8, sphere
normals from their closed form, central differences.
"""

from __future__ import annotations

import ast
import importlib
import math
import re
from pathlib import Path

import numpy as np

import invlight as il

__all__ = ["A_HAT", "VIEWS", "eq3_basis", "eq3_exact", "design_numpy", "rotation_to", "sphere_view", "sphere_normals",
           "multiview",
           "random_lighting", "render", "directional_derivatives", "capture_views", "write_capture_cameras",
           "render_capture", "unit_vectors", "shared_data_references", "stub_exports", "a_hat",
           "delta_response_minimum"]


def eq3_basis(d):
    """(P, 9) numpy: the nine functions of eq 3 with the paper's printed constants, at unit d."""
    x, y, z = np.asarray(d, np.float64).T
    return np.stack(
        [
            np.full_like(x, 0.282095),
            0.488603 * y,
            0.488603 * z,
            0.488603 * x,
            1.092548 * x * y,
            1.092548 * y * z,
            0.315392 * (3 * z * z - 1),
            1.092548 * x * z,
            0.546274 * (x * x - y * y),
        ],
        axis=-1,
    )


def eq3_exact(d):
    """(P, 9) numpy: eq 3 with its constants in closed form (√(1/4π), √(3/4π), √(15/4π),
    √(5/16π), √(15/16π)), for float32-exact renders at unit d."""
    x, y, z = np.asarray(d, np.float64).T
    c0, c1, c2 = 0.5 / math.sqrt(math.pi), math.sqrt(3 / (4 * math.pi)), 0.5 * math.sqrt(15 / math.pi)
    c20, c22 = 0.25 * math.sqrt(5 / math.pi), 0.25 * math.sqrt(15 / math.pi)
    return np.stack([np.full_like(x, c0), c1 * y, c1 * z, c1 * x, c2 * x * y, c2 * y * z,
                     c20 * (3 * z * z - 1), c2 * x * z, c22 * (x * x - y * y)], axis=-1)


# Â_l (PAPER.md), written out independently of invlight.sh.
A_HAT = np.array([math.pi] + [2 * math.pi / 3] * 3 + [math.pi / 4] * 5)


def design_numpy(normals):
    """(P, 9) float64: pixel value per unit L_k for a white surface, Â_k Y_k(n) / π."""
    n = np.asarray(normals, np.float64)
    return eq3_basis(n / np.linalg.norm(n, axis=-1, keepdims=True)) * A_HAT / math.pi


def rotation_to(direction):
    """An orthogonal matrix taking +z to ``direction``."""
    d = np.asarray(direction, np.float64)
    d = d / np.linalg.norm(d)
    helper = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(helper, d)
    u /= np.linalg.norm(u)
    v = np.cross(d, u)
    return np.stack([u, v, d], axis=1)


def sphere_view(size, direction=(0.0, 0.0, 1.0), dtype=np.float32):
    """Normals (size, size, 3) of a unit sphere seen orthographically from ``direction``.

    Background (outside the disc) is zero. The visible normals cover the hemisphere facing
    ``direction``, denser toward its centre (foreshortening), as in a photograph.
    """
    rows, columns = np.mgrid[0:size, 0:size]
    u = 2 * (columns + 0.5) / size - 1
    v = 1 - 2 * (rows + 0.5) / size
    r2 = u * u + v * v
    local = np.stack([u, v, np.sqrt(np.clip(1 - r2, 0, None))], axis=-1)
    world = local @ rotation_to(direction).T
    world[r2 >= 1] = 0
    return world.astype(dtype)


def sphere_normals(size, inside=1.0, dtype=np.float32):
    """Normals (size, size, 3) of a unit sphere seen orthographically along -z: x along the
    columns, y up the rows, +z towards the camera; zero where x² + y² >= ``inside`` (1: the
    whole disc; below 1, a rim left out).

    The one sphere of the fit tests (the directional, robust, albedo and photo tests): a
    compiled fit is keyed by its shapes, so tests that fit the same model at the same size share
    one program (in a worker, and across workers and runs through the suite's compilation cache,
    tests/conftest.py). :func:`sphere_view` is this sphere from any direction (its +z view is
    this one turned by 90° about z).
    """
    c = (np.arange(size) + 0.5) / size * 2 - 1
    x, y = np.meshgrid(c, -c)
    r2 = x * x + y * y
    normals = np.stack([x, y, np.sqrt(np.clip(1 - r2, 0, None))], -1)
    normals[r2 >= inside] = 0
    return normals.astype(dtype)


#: Six views: the normals cover the whole sphere.
VIEWS = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]


def multiview(size=32, dtype=np.float32):
    return np.stack([sphere_view(size, d, dtype) for d in VIEWS])


def unit_vectors(count, seed=0, dtype=np.float64):
    """(count, 3) unit vectors, uniform on the sphere (normalised Gaussians of ``seed``)."""
    v = np.random.default_rng(seed).normal(size=(count, 3))
    return (v / np.linalg.norm(v, axis=-1, keepdims=True)).astype(dtype)


def random_lighting(seed, dtype=np.float32):
    rng = np.random.default_rng(seed)
    coeffs = rng.normal(scale=0.3, size=(9, 3))
    coeffs[0] += 3.0  # keep the irradiance mostly positive, as real lighting is
    return coeffs.astype(dtype)


def render(coeffs, normals, albedo=1.0):
    return np.array(il.shade(coeffs, normals, albedo=albedo))  # a writable copy


def directional_derivatives(loss, arguments, index, gradient, direction, step=1e-6):
    """(analytic, numeric): ``gradient`` (of ``loss`` w.r.t. ``arguments[index]``) along
    ``direction``, and the central difference of ``loss`` along it."""
    def along(t):
        moved = list(arguments)
        moved[index] = arguments[index] + t * direction
        return float(loss(*moved))

    numeric = (along(step) - along(-step)) / (2 * step)
    return float(np.sum(gradient * direction)), numeric


def one_line_error(result, code=1):
    """The one stderr line of a failed command-line run (typer's ``CliRunner`` result): exit
    ``code``, a single "invlight: error: ..." line (no blank line before it), no traceback."""
    assert result.exit_code == code, result.output
    lines = result.stderr.splitlines()  # not stripped: no blank line before the error
    assert len(lines) == 1 and lines[0].startswith("invlight: error: "), result.stderr
    assert "Traceback" not in result.output
    return lines[0]


def capture_views(width, height):
    """Four (image name, PinholeCamera) of a capture around the origin, one with lens distortion
    (k1) and one with another up vector; not in name order (c, a, d, b), as a folder is read."""
    from invlight.cameras import PinholeCamera

    eyes = {"c.exr": (0.5, -3.0, 1.2), "a.exr": (3.0, 1.0, 1.0), "d.exr": (-0.4, 0.3, -3.2),
            "b.exr": (-3.0, 1.0, -0.5)}
    focal = 44.0 * width / 48  # the blob fills about the same part of any image size
    return [(name, PinholeCamera.look_at(eye, width=width, height=height, fx=focal,
                                         k1=-0.03 if name == "a.exr" else 0.0,
                                         up=(0.0, 1.0, 0.0) if name == "d.exr" else (0.0, 0.0, 1.0)))
            for name, eye in eyes.items()]


def write_capture_cameras(root, views):
    """``views`` as a COLMAP text model in ``root/sparse/0`` (image names as given) and as
    ``root/transforms.json`` (NeRF file paths ``images/<name without extension>``)."""
    from invlight.io import write_cameras

    (root / "sparse").mkdir(exist_ok=True)
    write_cameras(root / "sparse" / "0", views, format="colmap-text")
    write_cameras(root / "transforms.json", [(f"images/{name.rsplit('.', 1)[0]}", camera) for name, camera in views])


def render_capture(folder, mesh, views, truth, *, shadow_samples=None):
    """EXR images of ``mesh`` through ``views`` under the 9-term lighting ``truth``, named as the
    views say, in ``folder``: pixel = E(n)/π with the interpolated vertex normals, or with
    ``shadow_samples`` T·L/π with the transfer vectors ray cast at that many samples."""
    from invlight.capture import mesh_normals
    from invlight.geometry import render_normals
    from invlight.io import write_image
    from invlight.transfer import pixel_transfer

    # In numpy (eq 3 with exact constants, Â_l of eq 8): no JAX compilation in the test process.
    folder.mkdir(exist_ok=True)
    normals = mesh_normals(mesh, views).normals
    for (name, camera), normal_map in zip(views, normals):
        valid = np.any(normal_map != 0, axis=-1)
        if shadow_samples is None:
            transfer = np.zeros(normal_map.shape[:-1] + (9,))
            transfer[valid] = eq3_exact(normal_map[valid]) * A_HAT  # Â_l Y_lm(n)
        else:
            transfer = pixel_transfer(mesh, render_normals(mesh, camera), samples=shadow_samples)
        image = np.einsum("...k,kc->...c", transfer, np.asarray(truth, np.float64)) / math.pi
        write_image(folder / name, np.where(valid[..., None], image, 0.0).astype(np.float32))


#: A path literal into the shared data: ``../shared``, ``…/shared/data…`` (no spaces: not a message).
_SHARED_LITERAL = re.compile(r"\S*(\.\./shared|/shared/data)\S*")
#: What tests/conftest.py calls the shared data; only it and its fixtures may name these.
_SHARED_NAMES = {"shared_data_path", "SHARED_DATA", "INVLIGHT_SHARED_DATA"}


def shared_data_references(source: str) -> list[tuple[int, str]]:
    """(line, what) of each place where Python ``source`` reaches ../shared/data by itself
    rather than through the ``shared_data`` fixtures: ``… / "shared"``, ``"shared"`` given to
    ``Path``/``os.path.join``/``joinpath``, a path literal into it, conftest's names for it, or
    ``request.getfixturevalue("shared_data…")`` (a dependency the marker check cannot see)."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Div):
            if any(isinstance(side, ast.Constant) and side.value == "shared" for side in (node.left, node.right)):
                found.append((node.lineno, '/ "shared"'))
        elif isinstance(node, ast.Call):
            function = node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", "")
            constants = [a.value for a in node.args if isinstance(a, ast.Constant) and isinstance(a.value, str)]
            if function in {"Path", "PurePath", "join", "joinpath"} and "shared" in constants:
                found.append((node.lineno, f'{function}(…, "shared", …)'))
            if function == "getfixturevalue" and any(c.startswith("shared_data") for c in constants):
                found.append((node.lineno, f"getfixturevalue({constants[0]!r})"))
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            if _SHARED_LITERAL.fullmatch(node.value) or node.value in _SHARED_NAMES:
                found.append((node.lineno, repr(node.value)))
        elif isinstance(node, (ast.Name, ast.Attribute, ast.alias)):
            name = {ast.Name: "id", ast.Attribute: "attr", ast.alias: "name"}[type(node)]
            name = getattr(node, name)
            if name in _SHARED_NAMES:
                found.append((node.lineno, name))
    return sorted(set(found))


def stub_exports(package: str) -> dict:
    """Name → submodule of every ``from .submodule import name`` in ``package``'s
    ``__init__.pyi``, read with ``ast`` as ``lazy_loader.attach_stub`` reads it: the package's
    export list. A submodule exported as itself (``from . import fit``) maps to None."""
    stub = Path(importlib.import_module(package).__file__).with_suffix(".pyi")
    names = {}
    for node in ast.parse(stub.read_text(encoding="utf-8")).body:
        if isinstance(node, ast.ImportFrom):
            assert node.level == 1, f"{stub}:{node.lineno}: a stub imports from its own package only"
            # lazy_loader loads `name` and ignores an alias; type checkers export the alias
            assert all(alias.asname in (None, alias.name) for alias in node.names), f"{stub}:{node.lineno}: X as Y"
            names.update({alias.name: node.module for alias in node.names})
    return names


def a_hat(l: int) -> float:
    """Â_l of RH01 eq 8 in closed form: π, 2π/3, 0 for odd l > 1, and for even l
    2π (−1)^(l/2 − 1) / ((l + 2)(l − 1)) · l! / (2^l ((l/2)!)²)."""
    if l == 0:
        return math.pi
    if l == 1:
        return 2 * math.pi / 3
    if l % 2:
        return 0.0
    return (2 * math.pi * (-1) ** (l // 2 - 1) / ((l + 2) * (l - 1))
            * math.factorial(l) / (2**l * math.factorial(l // 2) ** 2))


def delta_response_minimum(factors) -> float:
    """min over γ of Σ_l w_l Â_l (2l+1)/(4π) P_l(cos γ): the irradiance of a unit delta light
    under per-band window factors w_l (on 4097 angles γ in [0, π])."""
    factors = np.asarray(factors, np.float64)
    series = [w * a_hat(l) * (2 * l + 1) / (4 * math.pi) for l, w in enumerate(factors)]
    return float(np.min(np.polynomial.legendre.legval(np.cos(np.linspace(0.0, math.pi, 4097)), series)))
