"""The settings of the real-photo estimate, as one frozen object validated when built.

Every tunable of :func:`invlight.photos.estimate_albedo` is a field here with its default and
what it does; how the defaults were chosen is in docs/design/photos.md.
"""

from __future__ import annotations

import dataclasses
import numbers

import numpy as np

from invlight.errors import InvlightError

#: The choices of :attr:`AlbedoSettings.segmentation` and :attr:`AlbedoSettings.highlights`.
SEGMENTATIONS = ("kmeans", "segments")
HIGHLIGHTS = ("auto", "off")
#: The choices of :attr:`AlbedoSettings.method` and :attr:`SpecularSettings.lobe`.
METHODS = ("joint", "alternation")
LOBES = ("ggx", "none")


def _integer(name, value, low, high=None, owner="AlbedoSettings"):
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low \
            or (high is not None and value > high):
        bound = f"from {low} to {high}" if high is not None else f">= {low}"
        raise InvlightError(f"{owner}({name}=...) must be an integer {bound}; got {value!r}")
    return int(value)


def _number(name, value, low, high, *, high_open=True, low_open=False, owner="AlbedoSettings"):
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not np.isfinite(value) \
            or (value <= low if low_open else value < low) or (value >= high if high_open else value > high):
        raise InvlightError(f"{owner}({name}=...) must be a number in {'(' if low_open else '['}{low}, {high}"
                            f"{')' if high_open else ']'}; got {value!r}")
    return float(value)


@dataclasses.dataclass(frozen=True)
class HighlightSettings:
    """The tunables of the specular-highlight cue (:mod:`invlight.photos.highlights`), the field
    ``highlight`` of :class:`AlbedoSettings`; each step and why its default:
    docs/design/photos.md ("The specular-highlight cue").

    Attributes
    ----------
    filter_size : int
        Side in pixels of the window whose median is taken off the residual (step 1). 11.
    gate : float
        Largest angle in degrees between a highlight's mirror direction and the Lambertian light. 25.
    refine_gate : float
        The same in the refinement passes, around the corrected light (degrees). 12.
    detection : float
        A highlight's peak must exceed this many times the filtered residual's robust noise. 8.
    relative : float
        ... and this fraction of the photo's mean diffuse shading per unit intensity. 0.1.
    candidate_fraction : float
        Pixels whose filtered residual exceeds this fraction of the peak are highlight candidates. 0.5.
    radius : float
        Radius in degrees of the mode's window in mirror-direction space. 5.
    mode_iterations : int
        Mean-shift steps of the mode within that window. 3.
    cauchy_degrees : float
        Scale in degrees of the Cauchy loss of the common map. 2.
    inlier : float
        Photos whose highlight is more than ``inlier`` × the common rotation's median misfit ...
        3.
    inlier_floor : float
        ... and more than this many degrees away do not enter the linear map (nor its
        uncertainty). 3.
    min_photos : int
        Fewest photos with a highlight for the common map to be fitted (and for the highlight
        misfit that chooses the number of regions); at least 4, the map's 8 direction-moving
        numbers against 2 angles per photo. 8.
    refinements : int
        Passes of re-detection around the corrected lights (0: none). 1.
    border : int
        Pixels within this many pixels of the used region's border are not highlight candidates
        (0: all are). 3.
    significance : float
        The common map is applied only when it moves the lights by more than this many times its
        own uncertainty (docs/design/photos.md, "Significance"). 2.
    """

    filter_size: int = 11
    gate: float = 25.0
    refine_gate: float = 12.0
    detection: float = 8.0
    relative: float = 0.1
    candidate_fraction: float = 0.5
    radius: float = 5.0
    mode_iterations: int = 3
    cauchy_degrees: float = 2.0
    inlier: float = 3.0
    inlier_floor: float = 3.0
    min_photos: int = 8
    refinements: int = 1
    border: int = 3
    significance: float = 2.0

    def __post_init__(self):
        put = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731 (frozen)
        owner = "HighlightSettings"
        put("filter_size", _integer("filter_size", self.filter_size, 1, owner=owner))
        for name in ("gate", "refine_gate", "radius"):
            put(name, _number(name, getattr(self, name), 0.0, 180.0, high_open=False, low_open=True, owner=owner))
        for name in ("detection", "cauchy_degrees", "inlier"):
            put(name, _number(name, getattr(self, name), 0.0, np.inf, low_open=True, owner=owner))
        for name in ("relative", "inlier_floor", "significance"):
            put(name, _number(name, getattr(self, name), 0.0, np.inf, owner=owner))
        put("candidate_fraction", _number("candidate_fraction", self.candidate_fraction, 0.0, 1.0, owner=owner))
        put("mode_iterations", _integer("mode_iterations", self.mode_iterations, 0, owner=owner))
        put("min_photos", _integer("min_photos", self.min_photos, 4, owner=owner))
        put("refinements", _integer("refinements", self.refinements, 0, owner=owner))
        put("border", _integer("border", self.border, 0, owner=owner))


@dataclasses.dataclass(frozen=True)
class SpecularSettings:
    """The tunables of the joint estimator (:mod:`invlight.photos.joint`: the lights, the albedo
    and a white GGX lobe fitted together), the field ``specular`` of :class:`AlbedoSettings`;
    how the defaults were chosen: docs/design/photos.md ("The joint estimator").

    Attributes
    ----------
    lobe : {"ggx", "none"}
        "ggx": a white GGX specular lobe (:class:`invlight.lights.GGX`) with fitted k_s and α,
        when a ``view`` is given; "none": Lambertian only. "ggx".
    solve_pixels : int
        The lights and lobe are solved on at most this many used pixels (a regular subsample of
        the map); the albedo map is then computed on every pixel. 6000.
    min_roughness, max_roughness : float
        The roughness α is kept within these bounds. Above ~0.15 a GGX lobe is broad enough to
        pass for diffuse shading with the light moved (the two are then nearly degenerate and
        the lobe takes the lights with it), so the lobe is a *highlight* model. 0.01, 0.15.
    initial_roughness : float
        The roughness the start's grid is spread below (the grid runs from ``min_roughness``). 0.1.
    first_steps : int
        Gauss–Newton steps of the first, least-squares round. 20.
    rounds : int
        At most this many reweighted (robust) rounds after it. 30.
    round_steps : int
        Gauss–Newton steps per reweighted round (the weights are recomputed between rounds). 3.
    scale_rounds : int
        The robust loss's residual scale σ (1.4826 × median |r|) is re-estimated at the start of
        the first this many rounds (from the least-squares residuals, then the first robust
        round's), then held. 2.
    tolerance : float
        Converged when a round moves no light direction by more than this many of its own
        standard errors (those of the last round that re-estimated the scale) ... 0.1.
    tolerance_floor : float
        ... or by more than this many degrees, whichever is larger (real photographs' standard
        errors are far below their model errors, which are ≥ 1°). 0.01 (on real photos: fewer
        rounds and the same errors to 0.01° as 0.002°; docs/design/photos.md).
    step_tolerance : float
        A round's steps stop when one lowers the objective by less than this fraction. 1e-8.
    segments : int
        0: the light solve's albedo is one value per pixel; K > 0: one per region of about K
        superpixels of a first albedo estimate (1: one albedo for the object). 0.
    loss : {"cauchy", "huber", "none"}
        The robust loss when :func:`~invlight.photos.estimate_albedo` is given none (``loss=None``;
        the command line's ``--robust`` default): Cauchy's, Huber's (invlight.fit's tuning
        constants, σ from the least-squares residuals) or least squares. "huber" (chosen on real
        photos: docs/design/photos.md, "Options measured and not the default").
    residual_scale : {"constant", "relative"}
        The robust loss's residual scale: "constant", one σ per channel; "relative", σ times
        the spread s of each pixel's model value (s = model + ``relative_floor`` × the photo's
        mean, normalised), so that the loss judges each residual against the brightness the model
        predicts there (model errors of shading and highlights are multiplicative). "constant".
    relative_floor : float
        The floor of that spread, as a fraction of each photo's mean value. 0.1.
    ambient : {"none", "constant"}
        "constant": each photo also has a constant ambient light per channel (pixel += albedo ×
        T), fitted with the rest. "none".
    diffuse : {"lambert", "fitted"}
        The diffuse term's shape: Lambert's cosine, or c (1 + k (1 − c)⁵) with the grazing
        coefficient k fitted with the rest (:func:`invlight.lights.diffuse_of_cosines`: Burley's
        diffuse factor; k < 0 a glazed or smooth dielectric surface whose shading falls off
        faster than the cosine, k > 0 a rough one whose falls off slower). "lambert".
    min_grazing, max_grazing : float
        The bounds of k: −1 (Schlick's Fresnel transmission; below it the term would turn
        negative at grazing light) and 1.5 (Burley's roughest, F_D90 = 2.5).
    """

    lobe: str = "ggx"
    solve_pixels: int = 6000
    min_roughness: float = 0.01
    max_roughness: float = 0.15
    initial_roughness: float = 0.1
    first_steps: int = 20
    rounds: int = 30
    round_steps: int = 3
    scale_rounds: int = 2
    tolerance: float = 0.1
    tolerance_floor: float = 0.01
    step_tolerance: float = 1e-8
    segments: int = 0
    ambient: str = "none"
    loss: str = "huber"
    residual_scale: str = "constant"
    relative_floor: float = 0.1
    diffuse: str = "lambert"
    min_grazing: float = -1.0
    max_grazing: float = 1.5

    def __post_init__(self):
        put = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731 (frozen)
        owner = "SpecularSettings"
        put("segments", _integer("segments", self.segments, 0, owner=owner))
        if self.ambient not in ("none", "constant"):
            raise InvlightError(f"SpecularSettings(ambient=...) must be none or constant; got {self.ambient!r}")
        if self.loss not in ("cauchy", "huber", "none"):
            raise InvlightError(f"SpecularSettings(loss=...) must be cauchy, huber or none; got {self.loss!r}")
        if self.residual_scale not in ("constant", "relative"):
            raise InvlightError("SpecularSettings(residual_scale=...) must be constant or relative; got "
                                f"{self.residual_scale!r}")
        put("relative_floor", _number("relative_floor", self.relative_floor, 0.0, np.inf, low_open=True, owner=owner))
        if self.diffuse not in ("lambert", "fitted"):
            raise InvlightError(f"SpecularSettings(diffuse=...) must be lambert or fitted; got {self.diffuse!r}")
        put("min_grazing", _number("min_grazing", self.min_grazing, -1.0, 0.0, high_open=False, owner=owner))
        put("max_grazing", _number("max_grazing", self.max_grazing, 0.0, np.inf, owner=owner))
        if self.lobe not in LOBES:
            raise InvlightError(f"SpecularSettings(lobe=...) must be one of {', '.join(LOBES)}; got {self.lobe!r}")
        put("solve_pixels", _integer("solve_pixels", self.solve_pixels, 16, owner=owner))
        for name in ("min_roughness", "max_roughness", "initial_roughness"):
            put(name, _number(name, getattr(self, name), 0.0, 1.0, high_open=False, low_open=True, owner=owner))
        if not self.min_roughness < self.max_roughness:
            raise InvlightError(f"SpecularSettings needs min_roughness < max_roughness; got {self.min_roughness} and "
                                f"{self.max_roughness}")
        put("first_steps", _integer("first_steps", self.first_steps, 1, owner=owner))
        put("rounds", _integer("rounds", self.rounds, 0, owner=owner))
        put("round_steps", _integer("round_steps", self.round_steps, 1, owner=owner))
        put("scale_rounds", _integer("scale_rounds", self.scale_rounds, 1, owner=owner))
        put("tolerance", _number("tolerance", self.tolerance, 0.0, np.inf, owner=owner))
        put("tolerance_floor", _number("tolerance_floor", self.tolerance_floor, 0.0, 180.0, owner=owner))
        put("step_tolerance", _number("step_tolerance", self.step_tolerance, 0.0, 1.0, owner=owner))


@dataclasses.dataclass(frozen=True)
class AlbedoSettings:
    """How :func:`invlight.photos.estimate_albedo` estimates a shared albedo (every field has a default).

    Attributes
    ----------
    method : {"joint", "alternation"}
        "joint" (default, ``model=Directional(1)``): the lights, the albedo and a specular lobe
        fitted together by one robust objective (``specular`` holds its settings); the fields
        from ``gauge_order`` to ``gauge_floor`` below then do not apply, except ``view`` and
        ``min_observations``. "alternation": the Lambertian alternation of
        :mod:`invlight.photos._alternation` (always for ``model=SH()``).
    specular : SpecularSettings
        The joint estimator's tunables. ``SpecularSettings()``.
    gauge_order : int
        SH orders 1..``gauge_order`` of the smooth factor g(n) of the normal taken out of the
        albedo by the sparse-gradient prior (0 to 4; 0: the naive per-pixel estimate). 2.
    regions : int, optional
        0: a per-pixel albedo in the light steps. K > 0: after the first round the albedo is
        clustered into K regions and the light steps use an albedo constant over each region.
        None (default): ``candidate_regions``, and when the highlight cue runs the lights of one
        region (a uniform albedo) are kept instead if the photos' highlights agree with them better.
    candidate_regions : int
        The region count tried against one region when ``regions`` is None. 8.
    segmentation : {"kmeans", "segments"}
        How the regions are found: k-means of the per-pixel log albedo (default), or
        Felzenszwalb segments of the log-albedo image merged by k-means of their means.
    iterations : int
        At most this many alternation rounds. 8.
    tolerance : float
        Stop when the RMS relative change of the albedo falls below it. 1e-3.
    sample_pixels : int
        At most this many used pixels (a regular subsample) in each image's light step. 8192.
    highlights : {"auto", "off"}
        "auto": with one directional light per photo and a ``view``, the lights are corrected
        by a common linear map fitted to the photos' specular highlights (dielectrics,
        orthographic view); "off": the Lambertian estimate alone.
    view : (3,) float, optional
        Unit direction from the surface to the (orthographic) camera in the normals' frame
        ((0, 0, 1) for camera-frame normals with +z towards the camera): the map then leaves out
        each photo's highlight, and the highlight cue can run. None: neither (no frame is guessed).
    min_shading : float
        A usable observation of the returned map has shading ≥ this fraction of its image's
        peak shading. 0.3.
    mirror_degrees : float
        ... and its mirror direction more than this many degrees from the image's lights. 20.
    min_observations : int
        Fewer usable images than this (or than N) at a pixel: no estimate there (0 in the map). 3.
    chunk : int
        Images per light-step program (the last chunk padded): one compiled shape for any N;
        a vmapped Levenberg–Marquardt loop runs every lane until the slowest stops. 4.
    later_starts : int
        Starts of the directional light steps after the first round (the first uses the
        solver's own ``starts``; later rounds start next to the previous round's lights). 1.
    highlight : HighlightSettings
        The tunables of the specular-highlight cue (run or not by ``highlights``).
        ``HighlightSettings()``.
    region_floor : float
        The per-pixel albedo is clipped below at this (a fraction of its mean 1) before the
        logarithm that the regions cluster. 1e-3.
    kmeans_seed : int
        Seed of the k-means (SciPy's ``kmeans2``, "++" initialisation) that finds the regions. 0.
    segment_scale : float
        ``segmentation="segments"``: Felzenszwalb's scale (log-albedo units × pixels; larger,
        larger segments). 30.
    segment_sigma : float
        ... its Gaussian pre-smoothing σ in pixels. 0.8.
    segment_min_size : int
        ... its smallest segment in pixels. 20.
    gauge_rounds : int
        IRLS rounds of the L1 regression that finds the smooth factor g(n). 30.
    gauge_floor : float
        The IRLS weights 1/|residual| of that regression are capped by taking the residuals at
        least this fraction of the median absolute edge difference of log albedo. 1e-3.
    """

    method: str = "joint"
    specular: SpecularSettings = SpecularSettings()
    gauge_order: int = 2
    regions: int | None = None
    candidate_regions: int = 8
    segmentation: str = "kmeans"
    iterations: int = 8
    tolerance: float = 1e-3
    sample_pixels: int = 8192
    highlights: str = "auto"
    view: tuple | None = None
    min_shading: float = 0.3
    mirror_degrees: float = 20.0
    min_observations: int = 3
    chunk: int = 4
    later_starts: int = 1
    highlight: HighlightSettings = HighlightSettings()
    region_floor: float = 1e-3
    kmeans_seed: int = 0
    segment_scale: float = 30.0
    segment_sigma: float = 0.8
    segment_min_size: int = 20
    gauge_rounds: int = 30
    gauge_floor: float = 1e-3

    def __post_init__(self):
        put = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731 (frozen)
        if self.method not in METHODS:
            raise InvlightError(f"AlbedoSettings(method=...) must be one of {', '.join(METHODS)}; got {self.method!r}")
        if not isinstance(self.specular, SpecularSettings):
            raise InvlightError("AlbedoSettings(specular=...) must be a SpecularSettings (e.g. "
                                f"SpecularSettings(lobe='none')); got {self.specular!r}")
        put("gauge_order", _integer("gauge_order", self.gauge_order, 0, 4))
        if self.regions is not None:
            put("regions", _integer("regions", self.regions, 0))
        put("candidate_regions", _integer("candidate_regions", self.candidate_regions, 1))
        if self.segmentation not in SEGMENTATIONS:
            raise InvlightError(f"AlbedoSettings(segmentation=...) must be one of {', '.join(SEGMENTATIONS)}; "
                                f"got {self.segmentation!r}")
        if self.highlights not in HIGHLIGHTS:
            raise InvlightError(f"AlbedoSettings(highlights=...) must be one of {', '.join(HIGHLIGHTS)}; "
                                f"got {self.highlights!r}")
        put("iterations", _integer("iterations", self.iterations, 1))
        put("tolerance", _number("tolerance", self.tolerance, 0.0, 1.0))
        put("sample_pixels", _integer("sample_pixels", self.sample_pixels, 16))
        put("min_shading", _number("min_shading", self.min_shading, 0.0, 1.0))
        put("mirror_degrees", _number("mirror_degrees", self.mirror_degrees, 0.0, 90.0))
        put("min_observations", _integer("min_observations", self.min_observations, 1))
        put("chunk", _integer("chunk", self.chunk, 1))
        put("later_starts", _integer("later_starts", self.later_starts, 1))
        if not isinstance(self.highlight, HighlightSettings):
            raise InvlightError("AlbedoSettings(highlight=...) must be a HighlightSettings (e.g. "
                                f"HighlightSettings(min_photos=6)); got {self.highlight!r}")
        put("region_floor", _number("region_floor", self.region_floor, 0.0, 1.0, low_open=True))
        put("kmeans_seed", _integer("kmeans_seed", self.kmeans_seed, 0, 2**32 - 1))
        put("segment_scale", _number("segment_scale", self.segment_scale, 0.0, np.inf, low_open=True))
        put("segment_sigma", _number("segment_sigma", self.segment_sigma, 0.0, np.inf))
        put("segment_min_size", _integer("segment_min_size", self.segment_min_size, 1))
        put("gauge_rounds", _integer("gauge_rounds", self.gauge_rounds, 1))
        put("gauge_floor", _number("gauge_floor", self.gauge_floor, 0.0, 1.0, low_open=True))
        if self.view is not None:
            try:
                vector = np.asarray(self.view, np.float64)
            except (TypeError, ValueError):
                vector = np.zeros(0)
            if vector.shape != (3,) or not np.all(np.isfinite(vector)) or abs(np.linalg.norm(vector) - 1.0) > 1e-3:
                length = f" (length {np.linalg.norm(vector):.4g})" if vector.shape == (3,) else ""
                raise InvlightError("AlbedoSettings(view=...) must be a unit direction (x, y, z) in the normals' "
                                    f"frame, from the surface towards the camera; got {self.view!r}{length}")
            put("view", tuple(float(v) for v in vector / np.linalg.norm(vector)))

    @property
    def view_vector(self):
        """The view as a (3,) float64 array, or None."""
        return None if self.view is None else np.asarray(self.view, np.float64)
