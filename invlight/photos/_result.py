"""What :func:`invlight.photos.estimate_albedo` returns (both of its methods)."""

from __future__ import annotations

import dataclasses

import numpy as np

from invlight.photos.highlights import Highlights


@dataclasses.dataclass(frozen=True)
class AlbedoResult:
    """The outcome of ``fit_lighting(..., albedo="estimate")``.

    Attributes
    ----------
    lighting : FitResult
        Each image's lighting (a leading N axis, as ``per_image=True`` returns it), fitted with
        the estimated albedo; ``scale_ambiguous`` is True (lights × the albedo's unknown scale).
        Its statistics (``pixels_used``, standard errors) are those of the light step's
        subsample of at most ``sample_pixels`` pixels.
    albedo : (H, W, C) float64 numpy array
        The shared albedo: per pixel the median over the usable images of value / shading given
        the final lights (:mod:`invlight.photos.albedo_map`), mean 1 over the estimated pixels in
        each channel (the unobservable per-channel scale fixed so); 0 at every pixel without an
        estimate (outside the used pixels, or fewer than ``min_observations`` usable images).
    used : (H, W) bool
        The pixels that have an estimate (nonzero in ``albedo``).
    unestimated : int
        Pixels the fit used (a valid normal, in the mask, unsaturated in at least one image)
        that have no estimate: lit well enough, unsaturated and away from the highlight in
        fewer than ``min_observations`` images; 0 in ``albedo``.
    rounds : int
        Alternation rounds run.
    change : float
        RMS relative change of the albedo in the last round (NaN for the joint estimator, whose
        convergence is in ``reflectance``).
    converged : bool
        ``change`` fell below the tolerance.
    gauge_order : int
        Order of the smooth factor g(n) taken out of the albedo (0: none, the naive estimate).
    regions : (H, W) int or None
        With ``regions=K``: the region (a k-means cluster of the first round's log albedo, or of
        its segments' means with ``segmentation="segments"``) of each pixel the fit used
        (estimated or not), −1 elsewhere;
        the lights were fitted with an albedo constant over each (all 0 when one region's
        lights were chosen, ``region_count`` 1).
    highlights : Highlights or None
        ``model=Directional(1)`` and ``highlights="auto"``: the specular-highlight
        cue (:mod:`invlight.photos.highlights`): whether the lights were corrected by it, which
        photos showed a highlight, the common map, its shift and uncertainty; None when not tried.
    region_count : int
        The number of albedo regions whose lights were kept (0: per pixel): ``regions`` when
        given; otherwise ``candidate_regions``, or 1 when the highlight cue chose one region.
    reflectance : Reflectance or None
        The joint estimator (``AlbedoSettings(method="joint")``, the default for
        ``Directional(1)``): the fitted lobe, the objective per round and how the fit ended;
        None for the alternation.
    region_misfits : tuple of (int, float)
        With ``regions`` not given and the highlight cue run: (number of regions, median angle in
        degrees between the photos' highlights and those regions' uncorrected lights) of each
        candidate, the smaller kept (NaN: too few highlights, ``candidate_regions`` kept); () otherwise.
    """

    lighting: object
    albedo: np.ndarray
    used: np.ndarray
    rounds: int
    change: float
    converged: bool
    gauge_order: int
    regions: np.ndarray | None = None
    unestimated: int = 0
    highlights: Highlights | None = None
    region_count: int = 8
    region_misfits: tuple = ()
    scale: str = "mean albedo over the used pixels = 1 per channel"
    reflectance: object = None

    @property
    def success(self):
        return self.lighting.success

    @property
    def coeffs(self):
        return self.lighting.coeffs

    def __getitem__(self, index):
        return self.lighting[index]
