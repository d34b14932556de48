"""A camera/sensor stage that turns a clean linear rendering into something like a photograph.

In the order a camera applies them (:func:`apply_sensor`): exposure (a factor 2^stops), outliers
that are in the scene but not in a Lambertian model (specular highlights: bright blobs; dark
spots: dirt, contact shadows), shot noise (Poisson photon counts, or their Gaussian
approximation), additive Gaussian read noise, clipping at the saturation level, and quantisation
to 8- or 16-bit codes in sRGB (or linear) encoding. Every random stage takes a ``seed`` (an int or
a ``numpy.random.Generator``) and is deterministic; :func:`apply_sensor` gives each stage its own
stream (``SeedSequence([seed, stage])``), so switching one stage on or off never changes the
noise of another.

Values stay linear floats throughout: :func:`quantize` returns the linear value each code
decodes to, which is what :func:`invlight.io.read_image` returns for the written file.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import numpy as np

from invlight.color import linear_to_srgb, srgb_to_linear
from invlight.errors import InvlightError, describe_shape

__all__ = [
    "SensorSettings",
    "SensorOutput",
    "apply_sensor",
    "expose",
    "add_gaussian_noise",
    "add_shot_noise",
    "clip_saturation",
    "quantize",
    "quantize_codes",
    "add_highlights",
    "add_dark_spots",
]

ENCODINGS = ("srgb", "linear")
SHOT_MODELS = ("poisson", "gaussian")
# Stage numbers for the per-stage random streams of apply_sensor (never renumber: it changes data).
_STAGE_HIGHLIGHTS, _STAGE_DARK, _STAGE_SHOT, _STAGE_READ = 1, 2, 3, 4


def _generator(seed) -> np.random.Generator:
    if isinstance(seed, np.random.Generator):
        return seed
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InvlightError(f"seed must be a non-negative integer or a numpy Generator; got {seed!r}")
    return np.random.default_rng(int(seed))


def _image(image, name: str = "image") -> np.ndarray:
    array = np.asarray(image)
    if array.ndim != 3:
        raise InvlightError(f"{name} must have shape (H, W, C); got {describe_shape(array.shape)}")
    if not np.issubdtype(array.dtype, np.floating):
        array = array.astype(np.float32)
    if not np.all(np.isfinite(array)):
        raise InvlightError(f"{name} contains NaN or Inf")
    return array


def _nonnegative(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) \
            or not math.isfinite(value) or value < 0:
        raise InvlightError(f"{name} must be a finite number >= 0; got {value!r}")
    return float(value)


def expose(image, stops: float) -> np.ndarray:
    """image · 2^stops.

    Parameters
    ----------
    image : (H, W, C) float
    stops : float

    Returns
    -------
    (H, W, C) float, dtype of ``image``
    """
    image = _image(image)
    if not math.isfinite(stops):
        raise InvlightError(f"exposure must be a finite number of stops; got {stops!r}")
    return (image * image.dtype.type(2.0 ** stops)).astype(image.dtype)


def add_gaussian_noise(image, std: float, *, seed=0) -> np.ndarray:
    """image + N(0, std²), independently per pixel and channel (read noise).

    Parameters
    ----------
    image : (H, W, C) float
    std : float
        Standard deviation in linear pixel units.
    seed : int or numpy.random.Generator, keyword-only
    """
    image = _image(image)
    std = _nonnegative("read noise std", std)
    if std == 0:
        return image.copy()
    noise = _generator(seed).normal(0.0, std, size=image.shape)
    return (image + noise).astype(image.dtype)


def add_shot_noise(image, photons: float, *, seed=0, model: str = "poisson") -> np.ndarray:
    """Photon shot noise: a value v becomes Poisson(v · photons) / photons.

    Mean v, variance v / photons. Negative values (there are none in a rendering) count as 0
    photons.

    Parameters
    ----------
    image : (H, W, C) float
    photons : float
        Photo-electrons collected at a linear value of 1 (the sensor's gain); larger is less noisy.
    seed : int or numpy.random.Generator, keyword-only
    model : {"poisson", "gaussian"}, keyword-only
        Exact Poisson counts, or their Gaussian approximation N(v, v / photons).
    """
    image = _image(image)
    if model not in SHOT_MODELS:
        raise InvlightError(f"shot noise model must be one of {', '.join(SHOT_MODELS)}; got {model!r}")
    photons = _nonnegative("photons", photons)
    if photons == 0:
        raise InvlightError("photons must be > 0 (it divides the counts)")
    generator = _generator(seed)
    expected = np.maximum(image.astype(np.float64), 0.0) * photons
    if model == "poisson":
        counts = generator.poisson(expected)
    else:
        counts = expected + np.sqrt(expected) * generator.standard_normal(image.shape)
    return (counts / photons).astype(image.dtype)


def clip_saturation(image, *, level: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Clip at the saturation ``level`` (and at 0 below), and say which pixels saturated.

    Parameters
    ----------
    image : (H, W, C) float
    level : float
        The saturation level (> 0), in linear units.

    Returns
    -------
    clipped : (H, W, C) float
    saturated : (H, W) bool
        True where any channel reached ``level``: such pixels carry no information
        (docs/conventions.md).
    """
    image = _image(image)
    level = _nonnegative("clip level", level)
    if level == 0:
        raise InvlightError("clip level must be > 0")
    saturated = np.any(image >= level, axis=-1)
    return np.clip(image, 0.0, level).astype(image.dtype), saturated


def quantize_codes(image, *, bit_depth: int = 8, encoding: str = "srgb") -> np.ndarray:
    """Integer codes of ``image`` (values in [0, 1], clipped): round(encode(v) · (2^bits − 1)).

    Parameters
    ----------
    image : (H, W, C) float
        Linear values.
    bit_depth : {8, 16}
    encoding : {"srgb", "linear"}, keyword-only
        The sRGB transfer function (what PNG/JPEG files hold) or none.

    Returns
    -------
    (H, W, C) uint8 or uint16
    """
    image = _image(image)
    if bit_depth not in (8, 16):
        raise InvlightError(f"bit_depth must be 8 or 16; got {bit_depth!r}")
    if encoding not in ENCODINGS:
        raise InvlightError(f"encoding must be one of {', '.join(ENCODINGS)}; got {encoding!r}")
    values = np.clip(image.astype(np.float64), 0.0, 1.0)
    if encoding == "srgb":
        values = np.asarray(linear_to_srgb(values), np.float64)
    top = 2 ** bit_depth - 1
    return np.round(np.clip(values, 0.0, 1.0) * top).astype(np.uint8 if bit_depth == 8 else np.uint16)


def quantize(image, *, bit_depth: int = 8, encoding: str = "srgb") -> np.ndarray:
    """The linear value each pixel's integer code decodes to (see :func:`quantize_codes`).

    With ``encoding="srgb"`` an 8-bit result takes at most 256 values, srgb_to_linear(k / 255).

    Returns
    -------
    (H, W, C) float32
    """
    codes = quantize_codes(image, bit_depth=bit_depth, encoding=encoding)
    values = codes.astype(np.float64) / (2 ** bit_depth - 1)
    if encoding == "srgb":
        values = np.asarray(srgb_to_linear(values), np.float64)
    return values.astype(np.float32)


def _check_mask(mask, image: np.ndarray) -> np.ndarray:
    if mask is None:
        return np.ones(image.shape[:2], bool)
    mask = np.asarray(mask, bool)
    if mask.shape != image.shape[:2]:
        raise InvlightError(
            f"mask must have shape {describe_shape(image.shape[:2])} (the image's H, W); "
            f"got {describe_shape(mask.shape)}"
        )
    return mask


def _blobs(mask: np.ndarray, fraction: float, radius, generator: np.random.Generator):
    """Pixels of round blobs inside ``mask`` covering exactly round(fraction · mask.sum()) pixels.

    Returns the selected mask and, per pixel, the distance to its blob's centre relative to
    the blob's radius (in [0, 1]). The last blob is trimmed to its pixels nearest the centre,
    so the covered fraction is exact.
    """
    if not (0.0 <= fraction <= 1.0):
        raise InvlightError(f"outlier fraction must be in [0, 1]; got {fraction!r}")
    low, high = (float(radius), float(radius)) if np.isscalar(radius) else map(float, radius)
    if not (0 < low <= high and math.isfinite(high)):
        raise InvlightError(f"blob radius must be > 0 (or a (min, max) range); got {radius!r}")
    target = int(round(fraction * int(mask.sum())))
    selected = np.zeros(mask.shape, bool)
    relative = np.ones(mask.shape, np.float64)
    rows, columns = np.mgrid[0:mask.shape[0], 0:mask.shape[1]]
    count = 0
    while count < target:
        free = np.flatnonzero(mask & ~selected)
        centre = free[generator.integers(free.size)]
        row, column = divmod(int(centre), mask.shape[1])
        size = generator.uniform(low, high)
        distance = np.hypot(rows - row, columns - column) / size
        inside = np.flatnonzero(((distance <= 1.0) & mask & ~selected).ravel())
        inside = inside[np.argsort(distance.ravel()[inside], kind="stable")][: target - count]
        selected.flat[inside] = True
        relative.flat[inside] = distance.ravel()[inside]
        count += inside.size
    return selected, relative


def add_highlights(image, *, mask=None, fraction: float, seed=0, radius=(2.0, 6.0),
                   intensity: float = 4.0) -> tuple[np.ndarray, np.ndarray]:
    """Specular highlights: bright, white, soft round blobs over ``fraction`` of the mask.

    Each blob adds intensity · exp(−2 (d / r)²) (d the distance to its centre, r its radius) to
    every channel: at least intensity · e⁻² > 0, so each covered pixel really changes.

    Parameters
    ----------
    image : (H, W, C) float
    mask : (H, W) bool, optional
        Where blobs may go (the object); default everywhere.
    fraction : float, keyword-only
        Fraction of the mask's pixels covered, exact to one pixel.
    seed : int or numpy.random.Generator, keyword-only
    radius : float or (float, float), keyword-only
        Blob radius in pixels, or a range drawn uniformly.
    intensity : float, keyword-only
        Peak added value, linear units.

    Returns
    -------
    image : (H, W, C) float
    outliers : (H, W) bool
    """
    image = _image(image)
    mask = _check_mask(mask, image)
    intensity = _nonnegative("highlight intensity", intensity)
    if intensity == 0:
        raise InvlightError("highlight intensity must be > 0")
    selected, relative = _blobs(mask, float(fraction), radius, _generator(seed))
    added = np.where(selected, intensity * np.exp(-2.0 * relative ** 2), 0.0)
    return (image + added[..., None]).astype(image.dtype), selected


def add_dark_spots(image, *, mask=None, fraction: float, seed=0, radius=(2.0, 6.0),
                   factor: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Dark spots (dirt, contact shadows): soft round blobs over ``fraction`` of the mask.

    Each covered pixel is multiplied by factor + (1 − factor) · ½ (d / r)² ≤ (1 + factor)/2.

    Parameters
    ----------
    image : (H, W, C) float
    mask : (H, W) bool, optional
    fraction : float, keyword-only
    seed : int or numpy.random.Generator, keyword-only
    radius : float or (float, float), keyword-only
    factor : float in [0, 1), keyword-only
        The darkening at a spot's centre.

    Returns
    -------
    image : (H, W, C) float
    outliers : (H, W) bool
    """
    image = _image(image)
    mask = _check_mask(mask, image)
    if not (0.0 <= factor < 1.0):
        raise InvlightError(f"dark spot factor must be in [0, 1); got {factor!r}")
    selected, relative = _blobs(mask, float(fraction), radius, _generator(seed))
    scale = np.where(selected, factor + (1.0 - factor) * 0.5 * relative ** 2, 1.0)
    return (image * scale[..., None]).astype(image.dtype), selected


@dataclasses.dataclass(frozen=True)
class SensorSettings:
    """Parameters of :func:`apply_sensor`; the defaults change nothing.

    Attributes
    ----------
    exposure : float
        Stops: the rendering is multiplied by 2^exposure first.
    photons : float or None
        Shot noise: photo-electrons at a linear value of 1 (None: no shot noise).
    shot_model : {"poisson", "gaussian"}
    read_noise : float
        Standard deviation of additive Gaussian noise, linear units.
    clip : float or None
        Saturation level (None: no clipping). Quantisation always clips to [0, 1].
    bit_depth : {8, 16} or None
        Quantise to integer codes (None: keep floats).
    encoding : {"srgb", "linear"}
        Transfer function of the integer codes.
    highlights, dark_spots : float
        Fractions of the object's pixels covered by specular highlights / dark spots.
    highlight_intensity : float
    dark_factor : float
    outlier_radius : (float, float)
        Blob radii in pixels.
    seed : int
    """

    exposure: float = 0.0
    photons: float | None = None
    shot_model: str = "poisson"
    read_noise: float = 0.0
    clip: float | None = None
    bit_depth: int | None = None
    encoding: str = "srgb"
    highlights: float = 0.0
    highlight_intensity: float = 4.0
    dark_spots: float = 0.0
    dark_factor: float = 0.1
    outlier_radius: tuple = (2.0, 6.0)
    seed: int = 0

    def to_dict(self) -> dict:
        """JSON-serialisable parameters (for dataset metadata)."""
        return dataclasses.asdict(self) | {"outlier_radius": list(self.outlier_radius)}


class SensorOutput(NamedTuple):
    """Result of :func:`apply_sensor`.

    Attributes
    ----------
    image : (H, W, C) float32
        Linear values (for integer output, the values the codes decode to).
    saturated : (H, W) bool
        Pixels at the saturation level (clip, or the top code) in any channel.
    outliers : (H, W) bool
        Pixels changed by highlights or dark spots.
    """

    image: np.ndarray
    saturated: np.ndarray
    outliers: np.ndarray


def apply_sensor(image, settings: SensorSettings, *, mask=None) -> SensorOutput:
    """Run a clean linear rendering through the sensor stages of ``settings``.

    Parameters
    ----------
    image : (H, W, C) float
        Linear rendering.
    settings : SensorSettings
    mask : (H, W) bool, optional, keyword-only
        The object's pixels (where outliers may go); default everywhere.

    Returns
    -------
    SensorOutput
    """
    image = _image(image).astype(np.float32)
    if not isinstance(settings, SensorSettings):
        raise InvlightError(f"settings must be a SensorSettings; got {type(settings).__name__}")
    mask = _check_mask(mask, image)
    seed = settings.seed
    _generator(seed)  # validate once, with the message naming the seed

    def stream(stage: int) -> np.random.Generator:
        return np.random.default_rng(np.random.SeedSequence([int(seed), stage]))

    image = expose(image, settings.exposure)
    outliers = np.zeros(mask.shape, bool)
    if settings.highlights > 0:
        image, spots = add_highlights(image, mask=mask, fraction=settings.highlights,
                                      seed=stream(_STAGE_HIGHLIGHTS), radius=settings.outlier_radius,
                                      intensity=settings.highlight_intensity)
        outliers |= spots
    if settings.dark_spots > 0:
        # Dark spots go where there is no highlight, so the two fractions add up.
        image, spots = add_dark_spots(image, mask=mask & ~outliers,
                                      fraction=min(1.0, settings.dark_spots * mask.sum()
                                                   / max((mask & ~outliers).sum(), 1)),
                                      seed=stream(_STAGE_DARK), radius=settings.outlier_radius,
                                      factor=settings.dark_factor)
        outliers |= spots
    if settings.photons is not None:
        image = add_shot_noise(image, settings.photons, seed=stream(_STAGE_SHOT),
                               model=settings.shot_model)
    if settings.read_noise > 0:
        image = add_gaussian_noise(image, settings.read_noise, seed=stream(_STAGE_READ))
    saturated = np.zeros(mask.shape, bool)
    if settings.clip is not None:
        image, saturated = clip_saturation(image, level=settings.clip)
    if settings.bit_depth is not None:
        codes = quantize_codes(image, bit_depth=settings.bit_depth, encoding=settings.encoding)
        # What a reader of the file sees as saturated: the top code in any channel.
        saturated |= np.any(codes == 2 ** settings.bit_depth - 1, axis=-1)
        image = quantize(image, bit_depth=settings.bit_depth, encoding=settings.encoding)
    return SensorOutput(image.astype(np.float32), saturated, outliers)
