"""Synthetic datasets for the inverse problem, in exactly the layout ``invlight fit`` reads.

A dataset is a folder::

    images/        view_000.exr, view_001.exr, ... (or .png): sorted names = image order
    normals.npy    (H, W, 3) shared by all images, or (N, H, W, 3), map i for image i;
                   background pixels have zero normals
    mask.png       optional, 8-bit, nonzero = use (written for a single shared normal map)
    truth.json     a coefficient file (invlight.io): the prefiltered coefficients of the
                   lighting in the normals' frame (world), plus every parameter used

The images are rendered from the full environment map by the brute-force integral of eq 1
(:func:`invlight.render.render_image`), never from the 9-term model the fit uses, so the ground
truth does not come from the model being tested (``renderer="nine-term"`` renders the truth
coefficients with the 9-term model instead, for checks where only sensor errors may remain).
``truth.json`` also holds
``"observed_coefficients"``: the truth times albedo × 2^exposure, what a fit that assumes a white
albedo and no exposure recovers.

Recipes (:data:`RECIPES`):

- ``sphere``: one orthographic view of an analytic sphere, linear float32 EXR.
- ``multiview``: views from the Fibonacci sphere of directions (randomly turned by the seed) of a
  non-convex ``blob`` mesh (ray-cast, smooth normals): full normal coverage, (N, H, W, 3) normals,
  float32 EXR.
- ``hard``: one view of a torus under the map plus a bright sun, with cast shadows, exposure set
  so that the lit side nearly saturates, shot and read noise, specular highlights and dark spots,
  clipping, 8-bit sRGB PNG.
- ``noisy``: the ``sphere`` view through a sensor: exposure putting the 99.9th percentile at 1
  (with noise about 3% saturates), Poisson shot noise, read noise, 8-bit sRGB PNG; no outliers, no
  shadows: the single-view case with only the errors a fit's standard errors describe.
- ``sample``: four tetrahedral views of an analytic sphere (normals cover the sphere), 96 px,
  half-float EXR: the dataset committed in ``data_synth/sample``.

Without an explicit map the recipes use the bundled 128 × 64 lat-long map
``invlight/data/venice_sunset_128x64.exr`` (HDRI Haven's CC0 "Venice Sunset", area-averaged
from ../shared/data/envmaps/venice_sunset_1k.hdr by ``data_synth/generate.py envmap``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

import invlight
from invlight import geometry, sensor
from invlight.errors import InvlightError
from invlight.envmap import pixel_directions, solid_angles
from invlight.io import read_envmap, write_coefficients, write_exr, write_npy, write_png
from invlight.prefiltering import prefilter
from invlight.render import render_image
from invlight.vocabulary import RECIPES, RENDERERS

__all__ = [
    "RECIPES",
    "Dataset",
    "make_dataset",
    "write_dataset",
    "check_destination",
    "generate",
    "bundled_envmap_path",
    "load_envmap",
    "bundled_envmap",
    "add_sun",
    "downsample_latlong",
    "fibonacci_directions",
]

# RECIPES (invlight.vocabulary): append new recipes at the end, a recipe's index seeds its random stream.
DEFAULT_SIZES = {"sphere": 128, "multiview": 96, "hard": 128, "sample": 96, "noisy": 128}
IMAGE_FORMATS = ("exr", "exr-half", "png8", "png16")
TETRAHEDRON = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], np.float64) / math.sqrt(3)


def bundled_envmap_path() -> Path:
    """The small CC0 lat-long map shipped with invlight (128 × 64, half-float EXR)."""
    return Path(__file__).resolve().parent / "data" / "venice_sunset_128x64.exr"


def _md5(path: Path) -> str:
    return hashlib.md5(Path(path).read_bytes()).hexdigest()


def load_envmap(path, *, format: str = "auto"):
    """Read an environment map for a recipe, with a description for the metadata.

    Parameters
    ----------
    path : str or Path or None
        An environment map file; None for the bundled map (:func:`bundled_envmap`).
    format : str, keyword-only

    Returns
    -------
    image : (H, W, 3) float32
    format : str
    source : dict
        ``{"name", "md5", "format", "shape", "bundled"}``.
    """
    path = bundled_envmap_path() if path is None else Path(path)
    bundled = path.resolve() == bundled_envmap_path()
    image, format = read_envmap(path, format=format)
    source = {"name": path.name, "md5": _md5(path), "format": format,
              "shape": list(image.shape), "bundled": bundled}
    return np.asarray(image, np.float32), format, source


def bundled_envmap():
    """The bundled CC0 map as ``(image (64, 128, 3) float32, "latlong", source dict)``."""
    return load_envmap(None)


def downsample_latlong(image, factor: int):
    """Average a lat-long map over factor × factor blocks, weighting by solid angle.

    Each block's value is Σ L dω / Σ dω, so the map's integral (and L00) is kept exactly.

    Parameters
    ----------
    image : (H, W, C) float
        Lat-long map, H and W divisible by ``factor``.

    Returns
    -------
    (H / factor, W / factor, C) float32
    """
    image = np.asarray(image, np.float64)
    height, width = image.shape[:2]
    if factor < 1 or height % factor or width % factor:
        raise InvlightError(f"map size {height}x{width} must be divisible by factor {factor}")
    weights = np.asarray(solid_angles((height, width), "latlong"), np.float64)[..., None]
    shape = (height // factor, factor, width // factor, factor)
    total = (image * weights).reshape(shape + (image.shape[2],)).sum(axis=(1, 3))
    area = weights.reshape(shape + (1,)).sum(axis=(1, 3))
    return (total / area).astype(np.float32)


def add_sun(image, format: str, *, direction, irradiance, angular_radius: float = 2.5):
    """Paint a sun into a map: a disc of directions whose radiance integrates to ``irradiance``.

    The pixels whose centre lies within ``angular_radius`` degrees of ``direction`` (at least
    the nearest pixel) get radiance irradiance / Σ dω added, so the sun delivers ``irradiance``
    (per channel) to a surface facing it.

    Parameters
    ----------
    image : (H, W, 3) float
    format : str
    direction : (3,) float
    irradiance : (3,) float
    angular_radius : float, keyword-only
        Degrees.

    Returns
    -------
    image : (H, W, 3) float32
    pixels : int
        How many pixels the sun covers.
    """
    image = np.array(image, np.float32)
    direction = np.asarray(direction, np.float64)
    direction = direction / np.linalg.norm(direction)
    directions = np.asarray(pixel_directions(image.shape[:2], format), np.float64)
    weights = np.asarray(solid_angles(image.shape[:2], format), np.float64)
    cosine = np.where(weights > 0, np.nan_to_num(directions @ direction, nan=-2.0), -2.0)
    disc = cosine >= math.cos(math.radians(angular_radius))
    if not disc.any():
        disc = cosine == cosine.max()
    radiance = np.asarray(irradiance, np.float64) / weights[disc].sum()
    image[disc] += radiance.astype(np.float32)
    return image, int(disc.sum())


def fibonacci_directions(count: int) -> np.ndarray:
    """``count`` near-uniform unit directions (the Fibonacci sphere), (count, 3) float64."""
    index = np.arange(count) + 0.5
    z = 1.0 - 2.0 * index / count
    phi = math.pi * (3.0 - math.sqrt(5.0)) * index
    radius = np.sqrt(1.0 - z * z)
    return np.stack([radius * np.cos(phi), radius * np.sin(phi), z], axis=-1)


def _random_rotation(generator: np.random.Generator) -> np.ndarray:
    quaternion = generator.standard_normal(4)
    w, x, y, z = quaternion / np.linalg.norm(quaternion)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


@dataclasses.dataclass
class Dataset:
    """A synthetic dataset in memory (:func:`make_dataset`), written by :func:`write_dataset`.

    Attributes
    ----------
    images : list of (H, W, 3) float32
        Linear values, as they will be written (for PNG output: already quantised).
    normals : (H, W, 3) or (N, H, W, 3) float32
    mask : (H, W) bool or None
    coefficients : (9, 3) float64
        The prefiltered lighting (world frame).
    image_format : {"exr", "exr-half", "png8", "png16"}
    metadata : dict
        Every parameter used (JSON-serialisable).
    """

    images: list
    normals: np.ndarray
    mask: np.ndarray | None
    coefficients: np.ndarray
    image_format: str
    metadata: dict


def _check_size(size, recipe: str) -> int:
    size = DEFAULT_SIZES[recipe] if size is None else size
    if isinstance(size, bool) or int(size) != size or not 8 <= size <= 4096:
        raise InvlightError(f"size must be an integer from 8 to 4096 pixels; got {size!r}")
    return int(size)


def make_dataset(recipe: str, *, envmap=None, envmap_format: str = "latlong", envmap_source=None,
                 seed: int = 0, size: int | None = None, renderer: str = "brute-force",
                 progress=None) -> Dataset:
    """Render a dataset of ``recipe`` in memory.

    Parameters
    ----------
    recipe : {"sphere", "multiview", "hard", "sample", "noisy"}
    envmap : (H, W, 3) float, optional, keyword-only
        The lighting; default the bundled map.
    envmap_format : str, keyword-only
        Format of ``envmap``.
    envmap_source : dict, optional, keyword-only
        Description of the map for the metadata (name, md5, ...).
    seed : int, keyword-only
        Drives every random choice (the multiview rotation, the sensor's noise and outliers).
    size : int, optional, keyword-only
        Image width and height in pixels (default per recipe: :data:`DEFAULT_SIZES`).
    renderer : {"brute-force", "nine-term"}, keyword-only
        The integral of eq 1 over the full map (default: ground truth the fit's model only
        approximates), or the 9-term model of the truth coefficients (eq 7): data the fit's
        model explains exactly, so that only noise, quantisation and clipping remain (for
        checking reported standard errors against actual errors).
    progress : callable, optional, keyword-only
        Passed to the brute-force integral.

    Returns
    -------
    Dataset
    """
    if recipe not in RECIPES:
        raise InvlightError(f"recipe must be one of {', '.join(RECIPES)}; got {recipe!r}")
    if renderer not in RENDERERS:
        raise InvlightError(f"renderer must be one of {', '.join(RENDERERS)}; got {renderer!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InvlightError(f"seed must be a non-negative integer; got {seed!r}")
    size = _check_size(size, recipe)
    if envmap is None:
        envmap, envmap_format, envmap_source = load_envmap(None)
    envmap = np.asarray(envmap, np.float32)
    source = dict(envmap_source or {"name": "array", "shape": list(envmap.shape)})
    source["format"] = envmap_format
    metadata: dict = {"recipe": recipe, "seed": int(seed), "size": size, "envmap": source,
                      "generator": f"invlight {invlight.__version__} invlight.synth.make_dataset",
                      "renderer": renderer,
                      "renderer_note": RENDERERS.get(renderer, "")}
    generator = np.random.default_rng(np.random.SeedSequence([int(seed), RECIPES.index(recipe)]))
    albedo = 1.0
    exposure = 0.0
    mask = None
    shadows = False

    if recipe in ("sphere", "sample", "noisy"):
        if recipe in ("sphere", "noisy"):
            elevation = math.radians(20.0)
            directions = np.array([[math.cos(elevation), 0.0, math.sin(elevation)]])
        else:
            directions = TETRAHEDRON
        cameras = geometry.orbit_cameras(directions, distance=4.0, width=size, view_height=2.2)
        buffers = [geometry.sphere_normals(camera) for camera in cameras]
        metadata["object"] = {"kind": "analytic sphere", "center": [0.0, 0.0, 0.0], "radius": 1.0}
        image_format = {"sphere": "exr", "sample": "exr-half", "noisy": "png8"}[recipe]
        meshes = [None] * len(cameras)
    elif recipe == "multiview":
        rotation = _random_rotation(generator)
        directions = fibonacci_directions(6) @ rotation.T
        cameras = geometry.orbit_cameras(directions, distance=4.0, width=size, view_height=2.8)
        mesh = geometry.primitive("blob", subdivisions=5)
        buffers = [geometry.render_normals(mesh, camera) for camera in cameras]
        metadata["object"] = {"kind": "mesh", "primitive": "blob", "parameters": {"subdivisions": 5},
                              "normals": "smooth (interpolated vertex normals), ray cast"}
        image_format = "exr"
        meshes = [None] * len(cameras)
    else:  # hard
        elevation = math.radians(40.0)
        cameras = [geometry.orthographic_camera(
            (4.0 * math.cos(elevation), -0.8, 4.0 * math.sin(elevation)), width=size, view_height=2.2)]
        mesh = geometry.primitive("torus", major_radius=0.7, minor_radius=0.3)
        buffers = [geometry.render_normals(mesh, cameras[0])]
        metadata["object"] = {"kind": "mesh", "primitive": "torus",
                              "parameters": {"major_radius": 0.7, "minor_radius": 0.3},
                              "normals": "smooth (interpolated vertex normals), ray cast"}
        # A low sun (30° elevation) so that the ring shadows the inside of the hole.
        sun_elevation = math.radians(30.0)
        sun_direction = np.array([0.63 * math.cos(sun_elevation), 0.77 * math.cos(sun_elevation),
                                  math.sin(sun_elevation)])
        sun_direction /= np.linalg.norm(sun_direction)
        mean_radiance = envmap.reshape(-1, 3).mean(axis=0).astype(np.float64)
        sun_irradiance = 6.0 * math.pi * mean_radiance.mean() * np.array([1.0, 0.9, 0.75])
        envmap, pixels = add_sun(envmap, envmap_format, direction=sun_direction, irradiance=sun_irradiance)
        metadata["sun"] = {"direction": sun_direction.tolist(), "irradiance": sun_irradiance.tolist(),
                           "angular_radius_degrees": 2.5, "pixels": pixels,
                           "added_to": "the environment map (so the truth includes it)"}
        albedo = 0.8
        image_format = "png8"
        shadows = True
        meshes = [mesh]

    coefficients = np.asarray(prefilter(envmap, format=envmap_format, frame="world", order=2), np.float64)
    images = []
    for gbuffer, mesh in zip(buffers, meshes):
        lighting, format = (envmap, envmap_format) if renderer == "brute-force" else (coefficients, None)
        images.append(render_image(lighting, gbuffer if shadows else gbuffer.normals, albedo=albedo,
                                   format=format, shadows=shadows, mesh=mesh, progress=progress))
    if recipe in ("hard", "noisy"):
        lit = images[0][buffers[0].mask]
        if recipe == "hard":
            # Exposure in 1/8 stops putting the 99th percentile of the object at 0.9: the lit
            # side nearly saturates and the highlights clip.
            exposure = round(8 * math.log2(0.9 / float(np.percentile(lit, 99)))) / 8
            settings = sensor.SensorSettings(exposure=exposure, photons=2000.0, read_noise=0.002,
                                             clip=1.0, bit_depth=8, encoding="srgb", highlights=0.03,
                                             highlight_intensity=3.0, dark_spots=0.02, seed=int(seed))
        else:
            # Noise, quantisation and clipping only (no outliers): the 99.9th percentile of the
            # sphere sits at 1; with shot noise and the top code's rounding about 3% of the
            # sphere saturates (the bright side is broad and flat). Not rounded to a nice number:
            # the clipped fraction is steep in it.
            exposure = math.log2(1.0 / float(np.percentile(lit, 99.9)))
            settings = sensor.SensorSettings(exposure=exposure, photons=2000.0, read_noise=0.002,
                                             clip=1.0, bit_depth=8, encoding="srgb", seed=int(seed))
        output = sensor.apply_sensor(images[0], settings, mask=buffers[0].mask)
        images = [output.image]
        metadata["sensor"] = settings.to_dict()
        metadata["saturated_pixels"] = int(output.saturated[buffers[0].mask].sum())
        metadata["outlier_pixels"] = int(output.outliers.sum())
        metadata["shadows"] = {"method": "ray-traced visibility on a 16 x 32 lat-long grid "
                                         "(invlight.render.blocked_irradiance)"} if shadows else None
        mask = buffers[0].mask
    else:
        metadata["sensor"] = None
        metadata["shadows"] = None
    normals = np.stack([b.normals for b in buffers]) if len(buffers) > 1 else buffers[0].normals
    metadata.update({
        "albedo": albedo,
        "exposure": exposure,
        "cameras": [camera.to_dict() for camera in cameras],
        "image_format": image_format,
        "normals_shape": list(normals.shape),
        "observed_coefficients": (coefficients * albedo * 2.0 ** exposure).tolist(),
        "observed_coefficients_note": "truth x albedo x 2^exposure: what a fit assuming albedo 1 recovers",
    })
    return Dataset(images, normals.astype(np.float32), mask, coefficients, image_format, metadata)


def check_destination(directory, *, overwrite: bool = False) -> Path:
    """``directory`` as a Path if a dataset may be written there, else :class:`InvlightError`.

    It must not exist, or be an empty folder, or (with ``overwrite``) hold an earlier dataset
    (a ``truth.json``), and its parent folder must exist. :func:`generate` checks this before
    rendering, so that a refused destination costs no work; :func:`write_dataset` again when it
    writes.
    """
    directory = Path(directory)
    if directory.exists():
        if not directory.is_dir():
            raise InvlightError(f"{directory}: exists and is not a folder")
        if any(directory.iterdir()):
            if not overwrite:
                raise InvlightError(f"{directory}: folder is not empty (use overwrite / --force)")
            if not (directory / "truth.json").exists():
                raise InvlightError(f"{directory}: not empty and not an invlight dataset (no truth.json); not overwriting")
    parent = directory.resolve().parent
    if not parent.is_dir():
        raise InvlightError(f"{directory}: folder {parent} does not exist")
    return directory


def write_dataset(dataset: Dataset, directory, *, overwrite: bool = False) -> Path:
    """Write ``dataset`` as a folder (layout in the module docstring).

    Everything is written to a temporary folder beside ``directory`` first and renamed into
    place, so a failure leaves nothing half-written.

    Parameters
    ----------
    dataset : Dataset
    directory : str or Path
        Must not exist, or be empty, or (with ``overwrite``) hold an earlier dataset
        (a ``truth.json``).
    overwrite : bool, keyword-only
    """
    directory = check_destination(directory, overwrite=overwrite)
    parent = directory.resolve().parent
    staging = Path(tempfile.mkdtemp(prefix=f".{directory.name}.", dir=parent))
    try:
        (staging / "images").mkdir()
        suffix = ".png" if dataset.image_format.startswith("png") else ".exr"
        names = []
        for index, image in enumerate(dataset.images):
            name = f"view_{index:03d}{suffix}"
            path = staging / "images" / name
            if dataset.image_format == "exr":
                write_exr(path, image)
            elif dataset.image_format == "exr-half":
                write_exr(path, image, half=True)
            else:
                write_png(path, image, bit_depth=8 if dataset.image_format == "png8" else 16)
            names.append(f"images/{name}")
        write_npy(staging / "normals.npy", np.ascontiguousarray(dataset.normals, np.float32))
        files = {"images": names, "normals": "normals.npy"}
        if dataset.mask is not None:
            write_png(staging / "mask.png", dataset.mask.astype(np.float32), encoding="linear")
            files["mask"] = "mask.png"
        write_coefficients(staging / "truth.json", dataset.coefficients, frame="world",
                           metadata=dataset.metadata | {"files": files})
        for path in staging.rglob("*"):
            os.chmod(path, 0o755 if path.is_dir() else 0o644)
        os.chmod(staging, 0o755)
        if directory.exists():
            shutil.rmtree(directory)
        os.replace(staging, directory)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return directory


def generate(recipe: str, directory, *, seed: int = 0, size: int | None = None, envmap=None,
             envmap_format: str = "auto", renderer: str = "brute-force", overwrite: bool = False,
             progress=None) -> Path:
    """Make a dataset of ``recipe`` and write it to ``directory``.

    Parameters
    ----------
    recipe : {"sphere", "multiview", "hard", "sample", "noisy"}
    directory : str or Path
    seed : int, keyword-only
    size : int, optional, keyword-only
    envmap : str or Path, optional, keyword-only
        An environment map file; default the bundled map.
    envmap_format : str, keyword-only
    renderer : {"brute-force", "nine-term"}, keyword-only
        See :func:`make_dataset`.
    overwrite : bool, keyword-only
    progress : callable, optional, keyword-only
    """
    if recipe not in RECIPES:
        raise InvlightError(f"recipe must be one of {', '.join(RECIPES)}; got {recipe!r}")
    check_destination(directory, overwrite=overwrite)  # before the minutes of rendering
    image, format, source = load_envmap(envmap, format=envmap_format)
    dataset = make_dataset(recipe, envmap=image, envmap_format=format, envmap_source=source,
                           seed=seed, size=size, renderer=renderer, progress=progress)
    return write_dataset(dataset, directory, overwrite=overwrite)
