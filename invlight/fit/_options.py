"""The option groups of :func:`invlight.fit.fit_lighting`: small frozen objects, validated when
built (the optimistix style: a solver or a loss is a value, not a set of loose keywords).

- losses: :class:`LeastSquares`, :class:`Huber`, :class:`Cauchy` (each with its residual scale);
- priors: :class:`Ridge`, :class:`NonNegative`;
- :class:`Albedo`: a known albedo, or one known only up to a scale per channel;
- :class:`Selection`: rules that leave pixels out (silhouette erosion, cast shadows, the clip);
- :class:`Solver`: method, steps, tolerances, starts, ``throw`` and the :class:`FitThresholds`.

Plain Python (no JAX): the command line builds them before any solver is imported.
"""

from __future__ import annotations

import dataclasses
import math
import numbers

from invlight.errors import InvlightError
from invlight.fit._vocabulary import METHODS, FitThresholds


def _positive_or_none(owner: str, name: str, value, *, strict: bool = True):
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value) \
            or (value <= 0 if strict else value < 0):
        raise InvlightError(f"{owner}({name}=...) must be a finite number {'> 0' if strict else '>= 0'}"
                            f"{' or None' if strict else ''}; got {value!r}")
    return float(value)


@dataclasses.dataclass(frozen=True)
class LeastSquares:
    """The squared loss ρ(r) = r²/2 (the default): the fit is linear for the SH model."""

    #: The name of the loss in files, reports and ``FitResult.robust``.
    name = "none"
    scale = None


@dataclasses.dataclass(frozen=True)
class RobustLoss:
    """A robust loss with its residual scale σ (pixel units; None: estimated from the residuals).
    The weights ψ(r)/r of every loss are written once, in :func:`invlight.fit._robust.robust_weights`."""

    scale: float | None = None
    name = ""

    def __post_init__(self):
        object.__setattr__(self, "scale", _positive_or_none(type(self).__name__, "scale", self.scale))


@dataclasses.dataclass(frozen=True)
class Huber(RobustLoss):
    """Huber's loss: quadratic up to c σ, linear beyond (c = 1.345 for 95% Gaussian efficiency,
    raised to the residuals' Gaussian-tail cutoff; docs/guide/fit.md).

    Attributes
    ----------
    scale : float, optional
        The residual scale σ in pixel units; None (default): 1.4826 × the least-squares
        residuals' median absolute value, re-estimated once after a first robust fit.
    """

    name = "huber"


@dataclasses.dataclass(frozen=True)
class Cauchy(RobustLoss):
    """Cauchy's loss ρ(r) = (c σ)²/2 log(1 + (r / c σ)²), c = 2.385: large residuals (highlights,
    cast shadows) lose their pull entirely. ``scale`` as :class:`Huber`'s."""

    name = "cauchy"


LOSS_TYPES = (LeastSquares, Huber, Cauchy)
#: The losses by name (the command line's ``--robust`` values).
LOSSES = {"none": LeastSquares, "huber": Huber, "cauchy": Cauchy}


def loss_named(name: str, scale: float | None = None):
    """The loss object of a ``--robust`` name and scale: ``loss_named("huber", 0.01)``."""
    if name not in LOSSES:
        raise InvlightError(f"unknown loss {name!r}; expected one of {', '.join(LOSSES)}")
    if name == "none":
        if scale is not None:
            raise InvlightError("a residual scale applies to a robust loss (Huber, Cauchy), not to least squares")
        return LeastSquares()
    return LOSSES[name](scale)


@dataclasses.dataclass(frozen=True)
class Ridge:
    """λ ‖L‖² added to the mean (over the n used pixels) of the squared residuals, i.e.
    (AᵀA + n λ I) L = Aᵀ v: scale-free (images k times brighter give k times the coefficients).
    It pulls what the data do not decide (a higher light order, one view) towards 0."""

    weight: float

    def __post_init__(self):
        object.__setattr__(self, "weight", _positive_or_none("Ridge", "weight", self.weight, strict=False))
        if self.weight is None:
            raise InvlightError("Ridge(weight) takes a number >= 0; got None")


@dataclasses.dataclass(frozen=True)
class NonNegative:
    """A penalty keeping the recovered irradiance E ≥ 0 on a grid of 512 directions over the
    sphere (weight ``invlight.fit.NONNEGATIVE_WEIGHT``): real light is never negative. It acts
    where the data do not constrain E, e.g. the hemisphere a single view does not see."""


PRIORS = (Ridge, NonNegative)


@dataclasses.dataclass(frozen=True)
class Albedo:
    """A known albedo: a constant, one value per channel, or a map ((H, W[, C]) or (N, H, W[, C]));
    with ``known=False`` it is known only up to one unknown scale per channel, and the result is
    the lighting times that scale (``scale_ambiguous``). A plain number or array passed as
    ``albedo=`` is ``Albedo(value)``."""

    value: object = 1.0
    known: bool = True

    def __post_init__(self):
        if isinstance(self.value, str):
            raise InvlightError(f"Albedo(value) is a number or an array; got {self.value!r} (an unknown albedo shared "
                                "by several photos is estimated by invlight.photos.estimate_albedo)")
        if not isinstance(self.known, bool):
            raise InvlightError(f"Albedo(known=...) is True or False; got {self.known!r}")


@dataclasses.dataclass(frozen=True)
class Selection:
    """Rules that leave pixels out of a fit, beyond the ``mask`` and ``saturated`` arrays.

    Attributes
    ----------
    erode : int
        Leave out the pixels within ``erode`` pixels of the silhouette (the border of the valid
        normals within the mask; a binary erosion by a disk, scikit-image): where a normal map
        registered to a photo is least accurate and the normals graze the view. 0 (default):
        none. Needs concrete (not traced) normals; in-memory fits.
    shadow_ratio : float, optional
        Directional model without a visibility: after the least-squares fit, the pixels a fitted
        light reaches at n·ω ≥ ``shadow_lit_cosine`` whose value is below ``shadow_ratio`` times
        the model's in every channel are taken as cast shadows, left out, and the fit repeated
        once (before a robust loss). None (default): none.
    shadow_lit_cosine : float
        The cosine n·ω from which a pixel counts as lit for ``shadow_ratio`` (0.3, 72.5° from the
        light: below it the model's value is small and a dark pixel is as likely a grazing
        fall-off; docs/design/fit.md, "Selection"). In (0, 1].
    clip_level : float, optional
        SH model: the linear value at which the camera saturates (1.0 for an integer image's
        top code). A second solve also drops every pixel whose fitted value in any channel is
        within 3 RMS residuals of the clip (a selection by the model, not by the noise, which
        removes the bias of dropping only the pixels observed at the clip).
    """

    erode: int = 0
    shadow_ratio: float | None = None
    clip_level: float | None = None
    shadow_lit_cosine: float = 0.3

    def __post_init__(self):
        if isinstance(self.erode, bool) or not isinstance(self.erode, numbers.Integral) or self.erode < 0:
            raise InvlightError(f"Selection(erode=...) is an integer number of pixels >= 0; got {self.erode!r}")
        object.__setattr__(self, "erode", int(self.erode))
        object.__setattr__(self, "shadow_ratio", _positive_or_none("Selection", "shadow_ratio", self.shadow_ratio))
        object.__setattr__(self, "clip_level", _positive_or_none("Selection", "clip_level", self.clip_level))
        cosine = self.shadow_lit_cosine
        if isinstance(cosine, bool) or not isinstance(cosine, numbers.Real) or not 0.0 < cosine <= 1.0:
            raise InvlightError(f"Selection(shadow_lit_cosine=...) must be a cosine in (0, 1]; got {cosine!r}")
        object.__setattr__(self, "shadow_lit_cosine", float(cosine))


@dataclasses.dataclass(frozen=True)
class Solver:
    """How a fit is solved: the same answer to its tolerances whatever is chosen here (the step
    and re-solve limits only bound how far a solve may go before it reports not converged).

    Attributes
    ----------
    method : {"auto", "normal-equations", "levenberg-marquardt"}
        SH model: "auto" solves the linear problem (least squares, no non-negativity) by the
        normal equations and the others by Levenberg–Marquardt; "levenberg-marquardt" forces it.
    max_steps : int
        Levenberg–Marquardt step limit (256).
    rtol, atol : float, optional
        Tolerances on the coefficients normalised by the data scale (default 1e-5 and 1e-7 in
        float32, 1e-10 and 1e-12 in float64 for the SH model; 1e-4 and 1e-6 in float32 for the
        directional model, whose direction angles jitter at ~1e-7 from rounding).
    starts : int
        Starts of a nonlinear model's solve (the best is kept): a guard against local minima (5).
    throw : bool
        Raise when the solver fails instead of returning a result with ``success`` False.
    shadow_iterations : int
        Directional model with a callable ``visibility``: at most this many re-solves with the
        visibility re-cast at the fitted directions; then the loop stops, reported as not
        converged (``FitResult.shadow_changes`` > 0). 12.
    shadow_band : (float, float)
        ... the band of pixels left out of each re-solve: those whose visibility of a light
        changes within twice the last step of its direction, that radius clipped to these
        (smallest, largest) degrees (the largest is the first re-solve's). (0.05, 5.0).
    shadow_band_directions : int
        ... directions on the cone of that radius around each light where the visibility is
        cast to find the band. 6.
    thresholds : FitThresholds
        The sizes at which the fit changes how it computes (summed solver, sandwich subsample,
        loop chunks): the same answer to rounding, another program.
    """

    method: str = "auto"
    max_steps: int = 256
    rtol: float | None = None
    atol: float | None = None
    starts: int = 5
    throw: bool = False
    thresholds: FitThresholds = dataclasses.field(default_factory=FitThresholds)
    shadow_iterations: int = 12
    shadow_band: tuple = (0.05, 5.0)
    shadow_band_directions: int = 6

    def __post_init__(self):
        if self.method not in METHODS:
            raise InvlightError(f"Solver(method=...) must be one of {', '.join(METHODS)}; got {self.method!r}")
        for name, low in (("max_steps", 1), ("starts", 1), ("shadow_iterations", 0), ("shadow_band_directions", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low:
                raise InvlightError(f"Solver({name}=...) must be an integer >= {low}; got {value!r}")
            object.__setattr__(self, name, int(value))
        band = self.shadow_band
        try:
            smallest, largest = (float(v) for v in band)
            valid = not any(isinstance(v, (bool, str)) for v in band) and 0.0 < smallest <= largest < 90.0
        except (TypeError, ValueError):
            valid = False
        if not valid:
            raise InvlightError("Solver(shadow_band=...) must be (smallest, largest) angles in degrees with "
                                f"0 < smallest <= largest < 90; got {band!r}")
        object.__setattr__(self, "shadow_band", (smallest, largest))
        for name in ("rtol", "atol"):  # 0 is allowed: a tolerance that is never met (every solve runs its steps)
            object.__setattr__(self, name, _positive_or_none("Solver", name, getattr(self, name), strict=False))
        if not isinstance(self.throw, bool):
            raise InvlightError(f"Solver(throw=...) is True or False; got {self.throw!r}")
        if not isinstance(self.thresholds, FitThresholds):
            raise InvlightError(f"Solver(thresholds=...) must be a FitThresholds; got {type(self.thresholds).__name__}")


def check_group(name: str, value, types: tuple, example: str, function: str = "fit_lighting"):
    """``value`` when it is an instance of one of ``types``, else an error naming the argument of
    ``function``."""
    if not isinstance(value, types):
        raise InvlightError(f"{function}({name}=...) takes {' or '.join(t.__name__ for t in types)} "
                            f"(e.g. {name}={example}); got {value!r}")
    return value


def priors_tuple(priors) -> tuple:
    """``priors`` (one prior, a sequence of them, or None) as a tuple of prior objects, each kind
    at most once."""
    if priors is None:
        return ()
    items = tuple(priors) if isinstance(priors, (list, tuple)) else (priors,)
    for item in items:
        check_group("priors", item, PRIORS, "(Ridge(1e-3), NonNegative())")
    kinds = [type(item) for item in items]
    if len(set(kinds)) != len(kinds):
        raise InvlightError(f"fit_lighting(priors=...) takes each prior at most once; got {priors!r}")
    return items
