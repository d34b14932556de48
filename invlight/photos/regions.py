"""The albedo regions of :func:`invlight.photos.estimate_albedo`'s light steps: which pixels share
one paint, and the region-constant albedo given the lights.

Two labellings of the first round's per-pixel albedo â (each a K-region partition of the used
pixels):

- ``"kmeans"``: k-means of log â per pixel (SciPy, seeded).
- ``"segments"``: a graph segmentation of the image of log â first (Felzenszwalb & Huttenlocher
  2004, scikit-image's ``felzenszwalb``: a smooth ramp stays one segment while a painted edge cuts
  it), then k-means of the segments' mean log â, each pixel taking its segment's cluster: a
  segment's mean averages out the per-pixel noise of â that scatters one paint's pixels into
  several clusters.

The segments themselves are not the regions: a segment spans a small range of normals, so an
albedo constant over each hides the smooth factor g(n) almost as well as a per-pixel one.
Reasons and measurements: docs/design/photos.md ("Regions").
"""

from __future__ import annotations

import numpy as np

from invlight.errors import InvlightError
from invlight.photos._settings import SEGMENTATIONS, AlbedoSettings

#: The tunables (``region_floor``, ``kmeans_seed``, ``segment_*``) are fields of AlbedoSettings.
DEFAULTS = AlbedoSettings()


def albedo_regions(albedo, count, segmentation="kmeans", used=None, index=None, settings: AlbedoSettings = DEFAULTS):
    """(M,) region labels 0..count−1 of the used pixels.

    Parameters
    ----------
    albedo : (M, C) float
        The per-pixel albedo of the used pixels (positive; clipped at ``settings.region_floor``
        before the logarithm).
    count : int
        K, the number of regions.
    segmentation : {"kmeans", "segments"}
        See the module docstring.
    used : (H, W) bool, index : (M,) int
        The used pixels' mask and their row-major positions (``"segments"`` only: the image grid).
    settings : AlbedoSettings
        Its ``region_floor``, ``kmeans_seed`` and (``"segments"``) ``segment_scale``,
        ``segment_sigma``, ``segment_min_size``.

    Returns
    -------
    (M,) int
    """
    from scipy.cluster.vq import kmeans2

    if segmentation not in SEGMENTATIONS:
        raise InvlightError(f"segmentation must be one of {', '.join(SEGMENTATIONS)}; got {segmentation!r}")
    logs = np.log(np.clip(albedo, settings.region_floor, None))
    if segmentation == "kmeans":
        _, labels = kmeans2(logs, count, seed=settings.kmeans_seed, minit="++")
        return labels
    from skimage.segmentation import felzenszwalb  # graph segmentation: scikit-image's

    height, width = used.shape
    image = np.zeros((height * width, logs.shape[1]))
    image[index] = logs
    # The background is log 1 = 0, the mean: one flat segment with no internal variation, which
    # the criterion keeps apart from the object (its threshold scale/size is tiny).
    segments = felzenszwalb(image.reshape(height, width, -1), scale=settings.segment_scale,
                            sigma=settings.segment_sigma, min_size=settings.segment_min_size,
                            channel_axis=-1).reshape(-1)[index]
    _, segments = np.unique(segments, return_inverse=True)
    sizes = np.bincount(segments)
    means = np.stack([np.bincount(segments, weights=logs[:, c]) / sizes for c in range(logs.shape[1])], -1)
    if len(means) <= count:
        return segments
    _, labels = kmeans2(means[segments], count, seed=settings.kmeans_seed, minit="++")
    return labels


def region_albedo(values, shading, omega, labels, fallback):
    """The albedo constant over each region, in closed form given the lights: Σ ω v m / Σ ω m²
    over the region's pixels and all images; normalised to mean 1 per channel.
    values, shading, omega (N, M, C); labels (M,); fallback (M, C) for an empty region."""
    count = int(labels.max()) + 1
    numerator = np.stack([np.bincount(labels, weights=np.sum(omega * values * shading, axis=0)[:, c], minlength=count)
                          for c in range(values.shape[-1])], -1)
    denominator = np.stack([np.bincount(labels, weights=np.sum(omega * shading * shading, axis=0)[:, c],
                                        minlength=count) for c in range(values.shape[-1])], -1)
    albedo = (numerator / np.where(denominator > 0, denominator, np.nan))[labels]
    albedo = np.where(np.isfinite(albedo), albedo, fallback)
    return normalised(albedo, np.ones_like(albedo, bool))


def normalised(albedo, seen):
    """``albedo`` divided per channel by its mean over the pixels with data (the scale fixed);
    pixels without data (NaN) get 1."""
    mean = np.array([np.mean(albedo[seen[:, c], c]) if np.any(seen[:, c]) else 1.0 for c in range(albedo.shape[1])])
    albedo = albedo / np.where(mean > 0, mean, 1.0)
    return np.where(np.isfinite(albedo), albedo, 1.0)
