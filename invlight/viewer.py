"""The viewer page: one self-contained HTML file showing a lighting (and a fit) in WebGL.

The page holds everything inline (script, style, data; a Content-Security-Policy that allows
only its own inline script and style, so it never touches the network) and works offline from
``file://``. It shows a white Lambertian sphere (and a mesh, if given) lit by the coefficients,
with orbit controls and an exposure slider; the irradiance as a lat-long panel; the coefficient
table with standard errors and the fit's verdict (when the coefficient file has them); and, for
a fit, the photos beside their re-rendering and the residuals.

What the page shows (docs/conventions.md, "The viewer page"):

- Shading: the pixel value of a white Lambertian surface, E(n)/π with E(n) = [n, 1]ᵀ M [n, 1]
  (RH01 eq 12, the three 4 × 4 matrices of the coefficients in the world frame), then the
  display transform: × 2^exposure, clipped to [0, 1], sRGB-encoded (IEC 61966-2-1), 8 bits
  (:func:`invlight.color.tonemap` with ``method="clip"``).
- Camera: orthographic, looking at the origin from the direction (cos e cos a, cos e sin a,
  sin e) for azimuth a and elevation e, up +z, view height h (2.2 by default: the unit sphere
  fills 91% of the view), the :class:`invlight.geometry.Camera` conventions; the URL hash
  ``#azimuth=a&elevation=e&view=h&exposure=x`` (degrees, world units, stops) sets it.

The page is plain HTML, CSS and a small hand-written WebGL 2 program (``invlight/data/viewer``):
a full-screen ray cast of the analytic sphere (the normals at pixel centres, as
:func:`invlight.geometry.sphere_normals` computes them, which three.js's tessellated spheres
would not give) and a rasterised mesh; no library is inlined.
"""

from __future__ import annotations

import base64
import hashlib
import html
import json
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence

import numpy as np

from invlight.errors import InvlightError, describe_shape
from invlight.fit import COEFFICIENT_NAMES, used_pixels
from invlight.frames import change_frame, frame_matrix
from invlight.io import atomic_write, json_default
from invlight.irradiance import quadratic_form_entries, shade, stack_matrix
from invlight.prefiltering import irradiance_map
from invlight.transfer import shade_transfer

__all__ = [
    "PhotoComparison",
    "photo_comparisons",
    "viewer_page",
    "write_viewer",
    "DEFAULT_VIEW",
    "LATLONG_SHAPE",
]

#: The view the page opens with (URL hash entries; degrees, world units, stops).
DEFAULT_VIEW = {"azimuth": 30.0, "elevation": 20.0, "view": 2.2, "exposure": 0.0}
#: Size (H, W) of the lat-long irradiance panel.
LATLONG_SHAPE = (128, 256)
#: Longest side, in pixels, of the photos, re-renderings and residuals embedded in the page.
PANEL_SIZE = 256


@dataclass(frozen=True)
class PhotoComparison:
    """One photo of a fit beside its re-rendering, at the size embedded in the page.

    Attributes
    ----------
    name : str
        What the page calls the photo (its file name).
    photo : (H, W, 3) float32
        Linear pixel values; NaN where the fit used no pixel.
    rendering : (H, W, 3) float32
        albedo · E(n)/π (or albedo · T·L/π with shadows) under the fitted lighting; NaN where
        the fit used no pixel.
    residual : (H, W, 3) float32
        photo − rendering; NaN where the fit used no pixel.
    rms : (3,) float64
        RMS residual per channel over the used pixels, at full resolution.
    """

    name: str
    photo: np.ndarray
    rendering: np.ndarray
    residual: np.ndarray
    rms: np.ndarray


def _check_coefficients(coeffs) -> np.ndarray:
    array = np.asarray(coeffs, np.float64)
    if array.shape != (9, 3):
        raise InvlightError(
            f"coeffs must have shape (9, 3) (order-2 lighting: the page shows eq 12's quadratic "
            f"form); got {describe_shape(array.shape)}"
        )
    if not np.all(np.isfinite(array)):
        raise InvlightError("coeffs contain NaN or Inf")
    return array


def _block_mean(image: np.ndarray, factor: int) -> np.ndarray:
    """Mean over factor × factor blocks, ignoring NaN (all-NaN blocks stay NaN).

    Hand-written because skimage.transform.downscale_local_mean averages NaN (the pixels a fit
    did not use) into their neighbours.
    """
    if factor == 1:
        return image.astype(np.float32)
    height, width = image.shape[:2]
    padded_height, padded_width = -(-height // factor) * factor, -(-width // factor) * factor
    padded = np.full((padded_height, padded_width) + image.shape[2:], np.nan, np.float64)
    padded[:height, :width] = image
    blocks = padded.reshape(padded_height // factor, factor, padded_width // factor, factor, -1)
    finite = np.isfinite(blocks)
    count = finite.sum(axis=(1, 3))
    total = np.where(finite, blocks, 0.0).sum(axis=(1, 3))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / count, np.nan).astype(np.float32)


def photo_comparisons(coeffs, images, normals, *, albedo=1.0, used=None, transfer=None,
                      names: Optional[Sequence[str]] = None,
                      panel_size: int = PANEL_SIZE) -> list[PhotoComparison]:
    """The photos of a fit beside their re-rendering under ``coeffs`` and the residuals.

    Parameters
    ----------
    coeffs : (9, 3) float
        Radiance coefficients in the normals' frame.
    images : (N, H, W, 3) or (H, W, 3) float
        Linear photos.
    normals : (H, W, 3) or (N, H, W, 3) float, or None
        The normal maps (None with ``transfer``).
    albedo : float, (3,), (H, W) or (H, W, 3) float, keyword-only
        As for :func:`invlight.shade`.
    used : (N, H, W) or (H, W) bool, keyword-only, optional
        The pixels the fit used; default every valid normal (:func:`invlight.fit.used_pixels`).
    transfer : (N, H, W, K) float, keyword-only, optional
        Cast-shadow transfer vectors: the re-rendering is albedo · T·L/π.
    names : sequence of str, keyword-only, optional
        One per image (default ``image 0``, ``image 1``, ...).
    panel_size : int, keyword-only
        Longest side of the embedded panels; larger images are averaged over square blocks.

    Returns
    -------
    list of PhotoComparison
    """
    coeffs = _check_coefficients(coeffs)
    images = np.asarray(images, np.float32)
    if images.ndim == 3:
        images = images[None]
    if images.ndim != 4 or images.shape[-1] != 3:
        raise InvlightError(f"images must have shape (N, H, W, 3); got {describe_shape(images.shape)}")
    count = images.shape[0]
    if normals is None and transfer is None:
        raise InvlightError("photo_comparisons needs normals or transfer vectors")
    if normals is not None:
        normals = np.asarray(normals, np.float32)
        if normals.shape[-3:] != images.shape[1:] or normals.ndim not in (3, 4) or (
                normals.ndim == 4 and normals.shape[0] != count):
            raise InvlightError(
                f"normals must have shape {describe_shape(images.shape[1:])} or "
                f"{describe_shape(images.shape)} (the images'); got {describe_shape(normals.shape)}")
        normals = np.broadcast_to(normals, images.shape)
    if used is None:
        used = used_pixels(normals, count=count, transfer=transfer)
    used = np.broadcast_to(np.asarray(used, bool), images.shape[:3])
    if names is None:
        names = [f"image {i}" for i in range(count)]
    if len(names) != count:
        raise InvlightError(f"names must have one entry per image ({count}); got {len(names)}")
    if isinstance(panel_size, bool) or int(panel_size) != panel_size or panel_size < 1:
        raise InvlightError(f"panel_size must be a positive integer; got {panel_size!r}")
    factor = max(1, math.ceil(max(images.shape[1:3]) / int(panel_size)))
    out = []
    for i in range(count):
        if transfer is None:
            model = np.asarray(shade(coeffs.astype(np.float32), normals[i], albedo=albedo), np.float64)
        else:
            model = np.asarray(shade_transfer(coeffs.astype(np.float32), transfer[i], albedo=albedo), np.float64)
        photo = images[i].astype(np.float64)
        bad = used[i] & ~np.all(np.isfinite(photo), axis=-1)
        if np.any(bad):
            raise InvlightError(f"images[{i}] ({names[i]}) has {int(bad.sum())} NaN or Inf pixels "
                                "where the fit used pixels")
        inside = np.broadcast_to(used[i][..., None], photo.shape)
        residual = np.where(inside, photo - model, np.nan)
        pixels = max(int(inside[..., 0].sum()), 1)
        rms = np.sqrt(np.nansum(residual**2, axis=(0, 1)) / pixels)
        out.append(PhotoComparison(
            name=str(names[i]),
            photo=_block_mean(np.where(inside, photo, np.nan), factor),
            rendering=_block_mean(np.where(inside, model, np.nan), factor),
            residual=_block_mean(residual, factor),
            rms=rms,
        ))
    return out


def _half_base64(array) -> dict:
    """An array as little-endian float16 in base64 (NaN kept: the page's "no data")."""
    array = np.asarray(array, np.float64)
    finite = array[np.isfinite(array)]
    if finite.size and float(np.max(np.abs(finite))) > 65504:
        # float16 overflows at 65504: rescale, and tell the page the factor.
        scale = float(np.max(np.abs(finite))) / 65504
    else:
        scale = 1.0
    half = (array / scale).astype("<f2")
    return {"shape": list(array.shape), "scale": scale,
            "float16": base64.b64encode(half.tobytes()).decode("ascii")}


def _base64(array, dtype) -> str:
    return base64.b64encode(np.ascontiguousarray(array, dtype=dtype).tobytes()).decode("ascii")


def _mesh_data(mesh, frame: str) -> dict:
    """Vertices (centred, scaled into the unit ball), vertex normals and faces, world frame."""
    vertices = np.asarray(mesh.vertices, np.float64)
    faces = np.asarray(mesh.faces, np.int64)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0 or faces.ndim != 2 \
            or faces.shape[1] != 3 or len(faces) == 0:
        raise InvlightError("mesh must be a triangle mesh with vertices and faces")
    if not np.all(np.isfinite(vertices)):
        raise InvlightError("mesh vertices contain NaN or Inf")
    normals = np.asarray(mesh.vertex_normals, np.float64)
    # The mesh is in the frame of the coefficients (normals and lighting share a frame); the
    # page works in the world frame: d_world = F d_frame.
    rotation = frame_matrix(frame)
    vertices = vertices @ rotation.T
    normals = np.nan_to_num(normals @ rotation.T)
    centre = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
    radius = float(np.max(np.linalg.norm(vertices - centre, axis=1)))
    vertices = (vertices - centre) / (radius if radius > 0 else 1.0)
    return {"vertices": _base64(vertices, "<f4"), "normals": _base64(normals, "<f4"),
            "faces": _base64(faces, "<u4"), "vertex_count": len(vertices), "face_count": len(faces)}


def _script_json(document) -> str:
    """JSON that can sit inside a <script> element: no "<", so never "</script>"."""
    text = json.dumps(document, default=json_default, allow_nan=False, separators=(",", ":"))
    return text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


def _csp_hash(text: str) -> str:
    return "'sha256-" + base64.b64encode(hashlib.sha256(text.encode("utf-8")).digest()).decode("ascii") + "'"


def _asset(name: str) -> str:
    return resources.files("invlight").joinpath("data", "viewer", name).read_text(encoding="utf-8")


def _coefficient_rows(coeffs, fit: Optional[Mapping[str, Any]]) -> list[dict]:
    errors = None
    weak: set = set()
    if fit:
        errors = np.asarray(fit.get("standard_errors"), np.float64) if fit.get("standard_errors") is not None else None
        # A fit of light of order > 2 (light_order) has (L+1)² rows: its first 9 are the file's
        # order-2 "coefficients".
        if errors is not None and (errors.ndim != 2 or errors.shape[0] < 9 or errors.shape[1] != 3):
            errors = None
        elif errors is not None:
            errors = errors[:9]
        weak = set(fit.get("weakly_determined") or [])
    return [{"name": name, "values": coeffs[k].tolist(),
             "errors": None if errors is None else errors[k].tolist(), "weak": name in weak}
            for k, name in enumerate(COEFFICIENT_NAMES)]


def _fit_summary(fit: Optional[Mapping[str, Any]]) -> Optional[dict]:
    if not fit:
        return None
    keys = ("verdict", "message", "iterations", "pixels_used", "rms", "condition_number", "robust")
    return {key: fit[key] for key in keys if key in fit}


def viewer_page(coeffs, *, frame: str = "world", fit: Optional[Mapping[str, Any]] = None,
                mesh=None, comparisons: Sequence[PhotoComparison] = (),
                title: str = "invlight lighting", source: Optional[str] = None) -> str:
    """The viewer page of ``coeffs``: one self-contained HTML document (see the module docstring).

    Parameters
    ----------
    coeffs : (9, 3) float
        Radiance coefficients L_lm in ``frame`` (docs/conventions.md).
    frame : str, keyword-only
        Their frame (:data:`invlight.frames.FRAMES`); the page shows the world frame, z up.
    fit : mapping, keyword-only, optional
        The ``"fit"`` entry of a coefficient file (:meth:`invlight.fit.FitResult.statistics`):
        its standard errors, weakly determined coefficients and verdict are shown.
    mesh : trimesh.Trimesh, keyword-only, optional
        A mesh in ``frame`` to show beside the sphere (centred and scaled to the unit ball).
    comparisons : sequence of PhotoComparison, keyword-only
        Photos beside their re-rendering (:func:`photo_comparisons`).
    title : str, keyword-only
    source : str, keyword-only, optional
        What the lighting came from (a file, a command), shown under the title.

    Returns
    -------
    str
        The HTML text.
    """
    coeffs = _check_coefficients(coeffs)
    world = np.asarray(change_frame(coeffs, source=frame, target="world"), np.float64)
    matrices = stack_matrix(np, quadratic_form_entries(world))  # (3, 4, 4), eq 12
    latlong = np.asarray(irradiance_map(world, format="latlong", shape=LATLONG_SHAPE), np.float64) / math.pi
    document = {
        "title": title,
        "source": source,
        "frame": frame,
        "view": DEFAULT_VIEW,
        # Column-major for WebGL's mat4 (M is symmetric, but say what is meant).
        "matrices": [np.asarray(m, np.float64).T.reshape(-1).tolist() for m in matrices],
        "latlong": _half_base64(latlong),
        "coefficients": _coefficient_rows(coeffs, fit),
        "fit": _fit_summary(fit),
        "mesh": None if mesh is None else _mesh_data(mesh, frame),
        "photos": [{"name": c.name, "photo": _half_base64(c.photo), "rendering": _half_base64(c.rendering),
                    "residual": _half_base64(c.residual), "rms": np.asarray(c.rms).tolist()}
                   for c in comparisons],
    }
    script = _asset("viewer.js")
    style = _asset("viewer.css")
    policy = (f"default-src 'none'; script-src {_csp_hash(script)}; style-src {_csp_hash(style)}; "
              "img-src data:; connect-src 'none'; form-action 'none'; base-uri 'none'")
    page = _asset("viewer.html")
    replacements = {
        "{{policy}}": html.escape(policy, quote=False),  # single quotes are fine inside "..."
        "{{title}}": html.escape(title),
        "{{source}}": html.escape(source or ""),
        "{{frame}}": html.escape(frame),
        "{{style}}": style,
        "{{data}}": _script_json(document),
        "{{script}}": script,
    }
    for key, value in replacements.items():
        page = page.replace(key, value)
    return page


def write_viewer(path, coeffs, *, frame: str = "world", fit: Optional[Mapping[str, Any]] = None,
                 mesh=None, comparisons: Sequence[PhotoComparison] = (),
                 title: str = "invlight lighting", source: Optional[str] = None) -> Path:
    """Write the viewer page of ``coeffs`` to ``path`` (``.html``), atomically.

    Parameters
    ----------
    path : str or Path
        Ends in ``.html``; its folder must exist.
    coeffs : (9, 3) float
        Radiance coefficients L_lm in ``frame``.
    frame, fit, mesh, comparisons, title, source : keyword-only
        As for :func:`viewer_page`.

    Returns
    -------
    Path
    """
    path = Path(path)
    if path.suffix.lower() not in (".html", ".htm"):
        raise InvlightError(f"{path}: the viewer page is an .html file; got {path.suffix!r}")
    page = viewer_page(coeffs, frame=frame, fit=fit, mesh=mesh, comparisons=comparisons,
                       title=title, source=source)
    return atomic_write(path, page)
