"""The albedo map that :func:`invlight.photos.estimate_albedo` returns and ``--albedo-out``
writes: per pixel and channel the median over the usable images of value / shading given the
final lights, meant to be passed back as a KNOWN albedo.

Why not the alternation's own least-squares ratio Σ_i v_i m_i / Σ_i m_i²: grazing pixels,
highlights and interreflections make that one wild, and a fit that takes such a map as known
follows them. Image i is usable at a pixel when the pixel is used in it (valid normal, in the
mask, unsaturated), its shading is at least ``min_shading`` × the largest shading of that image
and channel over the used pixels (for one distant light that peak is I/π), and, when the ``view``
direction is given, the mirror direction r = 2(n·v)n − v of the pixel is more than
``mirror_degrees`` from every light of that image. A pixel with fewer than ``min_observations``
usable images (``min(min_observations, N)``) has no estimate: NaN here, 0 in the returned map.
The median is hand-written with numpy's ``nanmedian`` over a masked stack because no maintained
library offers a masked per-pixel median of image ratios beyond that. Measured against a
reference albedo: docs/design/photos.md ("The map returned").
"""

from __future__ import annotations

import warnings

import numpy as np

from invlight.photos._settings import AlbedoSettings

#: The map's tunables are AlbedoSettings' ``min_shading``, ``mirror_degrees``, ``min_observations``:
#: :func:`robust_albedo_map`'s defaults are theirs.
DEFAULTS = AlbedoSettings()

def light_directions(lighting, model):
    """(N, K, 3) the lights whose mirror direction is avoided: the directional model's
    directions (lights of zero intensity as NaN rows, ignored), or None for the SH model
    (:func:`robust_albedo_map` then takes the normal of each image's most brightly shaded pixel)."""
    if model == "sh":
        return None
    directions = np.asarray(lighting.params["directions"], np.float64)
    dark = np.all(np.asarray(lighting.params["intensities"], np.float64) <= 0, axis=-1)
    return np.where(dark[..., None], np.nan, directions)


def robust_albedo_map(values, shading, weights, normals, *, directions=None, view=None,
                      min_shading=DEFAULTS.min_shading, mirror_degrees=DEFAULTS.mirror_degrees,
                      min_observations=DEFAULTS.min_observations):
    """The robust per-pixel albedo given the lights (module docstring).

    Parameters
    ----------
    values : (N, M, C) float
        The used pixels' values in each image.
    shading : (N, M, C) float
        The model's value per unit albedo of each image at those pixels.
    weights : (N, M) bool
        Pixel used in that image (in the mask, unsaturated).
    normals : (M, 3) float
        Unit normals of the pixels.
    directions : (N, K, 3) float, optional
        Each image's light directions (NaN rows ignored); None: the normal of each image's most
        brightly shaded used pixel.
    view : (3,) float, optional
        Unit direction from the surface to the camera (orthographic) in the normals' frame;
        None: no observation is left out for a highlight.
    min_shading, mirror_degrees, min_observations
        See the module docstring (defaults: :class:`~invlight.photos.AlbedoSettings`'s, 0.3, 20 and 3).

    Returns
    -------
    albedo : (M, C) float64
        The median ratio, NaN where fewer than ``min(min_observations, N)`` images are usable.
    observations : (M, C) int
        The number of usable images of each pixel and channel.
    """
    values = np.asarray(values, np.float64)
    shading = np.asarray(shading, np.float64)
    count = values.shape[0]
    lit = np.where(weights[..., None], shading, -np.inf)
    peak = np.max(lit, axis=1, keepdims=True)  # (N, 1, C)
    usable = weights[..., None] & (shading > 0) & (shading >= min_shading * np.maximum(peak, 0.0))
    if view is not None and mirror_degrees > 0:
        if directions is None:
            brightest = np.argmax(np.where(weights, shading.sum(axis=-1), -np.inf), axis=1)  # (N,)
            directions = normals[brightest][:, None, :]
        cosine = normals @ view  # (M,)
        mirror = 2.0 * cosine[:, None] * normals - view  # (M, 3): r = 2(n·v)n − v
        angles = np.einsum("mj,nkj->nmk", mirror, np.nan_to_num(np.asarray(directions, np.float64), nan=0.0))
        active = np.all(np.isfinite(directions), axis=-1)[:, None, :]  # (N, 1, K)
        near = np.any(active & (angles > np.cos(np.radians(mirror_degrees))), axis=-1)  # (N, M)
        usable &= ~near[..., None]
    observations = usable.sum(axis=0)
    ratio = np.where(usable, values / np.where(usable, shading, 1.0), np.nan)
    enough = observations >= min(int(min_observations), count)
    with warnings.catch_warnings():
        # nanmedian warns on an all-NaN slice (a pixel with no usable image): NaN there is meant.
        warnings.simplefilter("ignore", RuntimeWarning)
        albedo = np.nanmedian(np.where(enough[None], ratio, np.nan), axis=0)
    albedo = np.where(enough & np.isfinite(albedo) & (albedo > 0), albedo, np.nan)
    return albedo, observations
