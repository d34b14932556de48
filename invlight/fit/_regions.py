"""The albedo regions of ``albedo="estimate"``'s light steps (:mod:`invlight.fit._albedo`): which
pixels share one paint, and the region-constant albedo given the lights.

Two labellings of the first round's per-pixel albedo â (each a K-region partition of the used
pixels):

- ``"kmeans"``: k-means of log â per pixel (SciPy, seeded).
- ``"segments"``: a graph segmentation of the image of log â first (Felzenszwalb & Huttenlocher
  2004, scikit-image's ``felzenszwalb``: it merges neighbouring pixels whose difference is small
  next to the variation already inside their segments, so a smooth ramp stays one segment while a
  painted edge cuts it), then k-means of the segments' mean log â, each pixel taking its segment's
  cluster. A segment is a connected patch of one paint: its mean averages out the per-pixel noise
  of â (highlight residue, the silhouette's registration) that scatters single pixels of one paint
  into several k-means clusters. Measured on DiLiGenT (``ALBEDO.md`` beside this module).

Why not the segments themselves as the regions: a segment spans a small range of normals, so an
albedo constant over each hides a smooth factor g(n) almost as well as a per-pixel one; and a few
large segments (a coarser segmentation, or merging by the boundaries' contrast) make one region
of a body whose true albedo varies (cat: 15° light errors against 5°).
"""

from __future__ import annotations

import numpy as np

from invlight.errors import InvlightError

#: The labellings of :func:`albedo_regions`.
SEGMENTATIONS = ("kmeans", "segments")
#: Felzenszwalb's scale (log-albedo units × pixels: larger, larger segments), Gaussian pre-smoothing
#: σ (pixels) and smallest segment (pixels) of ``"segments"``.
SEGMENT_SCALE = 30.0
SEGMENT_SIGMA = 0.8
SEGMENT_MIN_SIZE = 20
#: Two k-means clusters of the log albedo are one paint when the density between them is at least
#: this fraction of the density at the emptier one's mean (:func:`merged_paints`).
DIP = 0.5


def albedo_regions(albedo, count, segmentation="kmeans", used=None, index=None):
    """(M,) region labels 0..count−1 of the used pixels.

    Parameters
    ----------
    albedo : (M, C) float
        The per-pixel albedo of the used pixels (positive; clipped at 1e-3 before the logarithm).
    count : int
        K, the number of regions.
    segmentation : {"kmeans", "segments"}
        See the module docstring.
    used : (H, W) bool, index : (M,) int
        The used pixels' mask and their row-major positions (``"segments"`` only: the image grid).

    Returns
    -------
    (M,) int
    """
    from scipy.cluster.vq import kmeans2

    if segmentation not in SEGMENTATIONS:
        raise InvlightError(f"segmentation must be one of {', '.join(SEGMENTATIONS)}; got {segmentation!r}")
    logs = np.log(np.clip(albedo, 1e-3, None))
    if segmentation == "kmeans":
        _, labels = kmeans2(logs, count, seed=0, minit="++")
        return merged_paints(logs, labels)
    from skimage.segmentation import felzenszwalb  # graph segmentation: scikit-image's

    height, width = used.shape
    image = np.zeros((height * width, logs.shape[1]))
    image[index] = logs
    # The background is log 1 = 0, the mean: one flat segment with no internal variation, which
    # the criterion keeps apart from the object (its threshold scale/size is tiny).
    segments = felzenszwalb(image.reshape(height, width, -1), scale=SEGMENT_SCALE, sigma=SEGMENT_SIGMA,
                            min_size=SEGMENT_MIN_SIZE, channel_axis=-1).reshape(-1)[index]
    _, segments = np.unique(segments, return_inverse=True)
    sizes = np.bincount(segments)
    means = np.stack([np.bincount(segments, weights=logs[:, c]) / sizes for c in range(logs.shape[1])], -1)
    if len(means) <= count:
        return segments
    _, labels = kmeans2(means[segments], count, seed=0, minit="++")
    return labels


def merged_paints(logs, labels, dip: float = DIP):
    """k-means ``labels`` (M,) of the log albedo ``logs`` (M, C) with the clusters that are not
    distinct paints merged: k-means cuts any distribution into K clusters, also a single paint's
    spread (shading the model misses, cast shadows, noise), and a region boundary drawn through one
    paint correlates with the normal, which moves the lights (DiLiGenT's bear, nearly one paint,
    every 4th photo: 4.78° with 8 regions, 1.36° with 1, against 1.34° per photo). Two clusters are
    one paint when the union's density along the line joining their means does not dip between
    them: the pixels within a quarter of the distance of the midpoint are at least ``dip`` × those
    within it of the emptier mean. The pair with the least dip is merged first, until none is left.
    Relabelled 0..K'−1."""
    labels = np.asarray(labels).copy()
    while True:
        names = np.unique(labels)
        best, pair = dip, None
        for i, a in enumerate(names):
            for b in names[i + 1:]:
                ratio = density_ratio(logs[labels == a], logs[labels == b])
                if ratio >= best:
                    best, pair = ratio, (a, b)
        if pair is None:
            break
        labels[labels == pair[1]] = pair[0]
    return np.unique(labels, return_inverse=True)[1]


def density_ratio(first, second):
    """Pixels of ``first`` ∪ ``second`` (log albedos, (M, C)) near the midpoint of their means
    over those near the emptier mean, along the line joining the means (window: a quarter of the
    distance each side): ≥ 1 inside one unimodal spread, near 0 across a gap between two paints."""
    if len(first) == 0 or len(second) == 0:
        return np.inf
    centre_a, centre_b = first.mean(axis=0), second.mean(axis=0)
    distance = float(np.linalg.norm(centre_b - centre_a))
    if distance == 0:
        return np.inf
    along = np.concatenate([first, second]) @ ((centre_b - centre_a) / distance)
    start = float(centre_a @ ((centre_b - centre_a) / distance))
    window = distance / 4

    def near(t):
        return int(np.sum(np.abs(along - t) <= window))

    return near(start + distance / 2) / max(min(near(start), near(start + distance)), 1)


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
