"""The settings of shading-based depth refinement, as one frozen object validated when built.

Plain Python (no numpy, no JAX): the command line reads the vocabulary and the defaults from
here when it starts (``invlight refine --help`` imports no JAX, ``tests/test_cli_startup.py``).
"""

from __future__ import annotations

import dataclasses
import math
import numbers

from invlight.errors import InvlightError

#: The choices of :attr:`RefineSettings.method`: the lighting re-fitted inside the objective
#: (the bilevel form), or fitted once from the initial normals and held fixed (the baseline).
METHODS = ("bilevel", "alternating")
#: The choices of :attr:`RefineSettings.loss`, the data term's loss.
LOSSES = ("least-squares", "huber", "cauchy")
#: The choices of :attr:`RefineSettings.solver`.
SOLVERS = ("lbfgs", "levenberg-marquardt")


def _number(name, value, low, *, low_open=False):
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value) \
            or (value <= low if low_open else value < low):
        raise InvlightError(f"RefineSettings({name}=...) must be a number {'>' if low_open else '>='} {low}; "
                            f"got {value!r}")
    return float(value)


def _integer(name, value, low):
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low:
        raise InvlightError(f"RefineSettings({name}=...) must be an integer >= {low}; got {value!r}")
    return int(value)


@dataclasses.dataclass(frozen=True)
class RefineSettings:
    """Every tunable of :func:`invlight.refine.refine_depth`, with its default.

    The objective, over the depth d of the valid pixels (docs/guide/refine.md)::

        F(d) = mean_{photos, pixels, channels} ρ((v − a E_L(n(d)) / π) / s)
               + depth_weight · mean_p (((G_σ ∗ d)_p − d0_p) / f_p)²
               + smooth_weight · mean_p (Δd_p / f_p)²

    with n(d) the normals of :func:`invlight.capture.surface_normals`, L the lighting of each
    photo (bilevel: ``fit_lighting(images, n(d), per_image=True)`` inside F; alternating: fitted
    from n(d0) and fixed), s the mean used pixel value (the data term has no units), f_p the
    pixel footprint (the pixel size of an orthographic view, d0_p / √(fx fy) of a perspective one:
    the depth terms are in pixel footprints), G_σ the depth camera's blur (``depth_blur``; the
    identity for σ = 0) and Δ the 5-point Laplacian where all four neighbours are valid.

    Attributes
    ----------
    method : {"bilevel", "alternating"}
        The lighting inside the objective, differentiated through the fit's implicit adjoint
        ("bilevel", default), or fitted once from the initial normals ("alternating": ``rounds``
        times depth-then-lighting).
    depth_weight : float
        λ_d, the pull to the measured depth (its blur, ``depth_blur``), per squared pixel
        footprint (≥ 0). 1e-1: with the blur modelled this term holds only the coarse scales, and
        holds them firmly (chosen on real photos with the smoothness below: benchmarks/README.md,
        "Depth refinement").
    smooth_weight : float
        λ_s, the penalty on the depth's Laplacian, per squared pixel footprint (≥ 0): the detail
        finer than the camera's blur comes from the photos alone, and this keeps the shading's
        misfits (paint, highlights, shadows, the 9-term truncation) from turning into shape. 1e-1
        (chosen on real photos with the converging solver, from 1 and from 12 photos: 1e-2 is
        better on two of the four objects with 12 photos but far worse on another and from one
        photo; benchmarks/README.md, "Depth refinement").
    depth_blur : float
        The depth camera's blur, a Gaussian σ in pixels (≥ 0). With σ > 0 the depth term
        compares the refined depth *so blurred* (a normalised convolution over the valid pixels,
        as the camera averages) with the measured one, G_σ ∗ d − d0, instead of d − d0: the
        measured depth then holds the shape's coarse scales, and the photos alone give the detail
        finer than σ. 0: the depth pointwise. 3 (the benchmark's camera: benchmarks/README.md, "Depth
        refinement"; set it to your camera's, 0 for a depth map that is already sharp).
    loss : {"least-squares", "huber", "cauchy"}
        ρ of the data term (default "cauchy": specular highlights and shadows count little).
    loss_scale : float
        The robust loss's scale, relative to the mean used pixel value (> 0). 0.1.
    ridge : float
        A ridge prior λ ‖L‖² of each photo's fit (``invlight.fit.Ridge``; 0: none). With one
        photo, whose normals see one hemisphere, it steadies the fit's near-null direction. 0.
    solver : {"lbfgs", "levenberg-marquardt"}
        How F is minimised over the hierarchical basis (``levels``). "lbfgs": optimistix's L-BFGS
        on F, one value and gradient a step. "levenberg-marquardt": a damped Gauss–Newton method on
        F's residuals (F = ½ Σ r², the data term's r in ρ's square-root form r·√(2ρ(r)/r²)), each
        step ‖r + J δ‖² + μ‖δ‖² solved matrix-free by LSMR (lineax; one JVP and one VJP of the
        residuals, the lighting fit inside them, an iteration), μ adapted by the step's gain
        (Nielsen's rule). "levenberg-marquardt" (default: in 4–15 steps a lower F than L-BFGS in
        120, and on real photos better normals: benchmarks/README.md, "Depth refinement").
    max_steps : int
        Steps of the solve, each one evaluation of F and its gradient (L-BFGS) or one damped
        Gauss–Newton step of up to ``cg_steps`` LSMR iterations (Levenberg–Marquardt). 15 (as
        measured; L-BFGS needs ~10× more, 200 or so).
    rtol, atol : float
        The solve's tolerances: L-BFGS, optimistix's Cauchy termination on F and on the depth (in
        pixel footprints); Levenberg–Marquardt, an accepted step that lowers F by at most rtol · F
        and moves the basis' coefficients by at most atol + rtol · their size. 1e-6 and 1e-8.
    history : int
        L-BFGS memory (pairs of steps kept). 10.
    cg_steps : int
        Levenberg–Marquardt: LSMR iterations at most per step (≥ 1; a truncated, inexact
        Gauss–Newton step: more steps of fewer iterations move the shape's coarse scales first).
        50.
    cg_rtol : float
        Levenberg–Marquardt: LSMR's relative tolerance (> 0; lineax's ``LSMR(rtol=...)``). 1e-6
        (with 1e-2 LSMR stops after 3–12 iterations and the steps gain little).
    damping : float
        Levenberg–Marquardt: the first step's damping μ (> 0), in F's units per squared basis
        coefficient (then adapted every step). 1.
    levels : int
        Grids of the hierarchical basis the solver moves (the image's, then halved down to 4
        pixels): a preconditioner, smooth shape as easy to move as detail (1: the pixels only). 12.
    rounds : int
        Alternating method: depth solves, each after a fit of the lighting from the current
        normals (1: the lighting of the initial normals only). 1.
    """

    method: str = "bilevel"
    depth_weight: float = 1e-1
    smooth_weight: float = 1e-1
    depth_blur: float = 3.0
    loss: str = "cauchy"
    loss_scale: float = 0.1
    ridge: float = 0.0
    max_steps: int = 15
    rtol: float = 1e-6
    atol: float = 1e-8
    history: int = 10
    levels: int = 12
    rounds: int = 1
    solver: str = "levenberg-marquardt"
    cg_steps: int = 50
    cg_rtol: float = 1e-6
    damping: float = 1.0

    def __post_init__(self):
        if self.method not in METHODS:
            raise InvlightError(f"RefineSettings(method=...) must be one of {', '.join(METHODS)}; got {self.method!r}")
        if self.solver not in SOLVERS:
            raise InvlightError(f"RefineSettings(solver=...) must be one of {', '.join(SOLVERS)}; got {self.solver!r}")
        if self.loss not in LOSSES:
            raise InvlightError(f"RefineSettings(loss=...) must be one of {', '.join(LOSSES)}; got {self.loss!r}")
        for name in ("depth_weight", "smooth_weight", "depth_blur", "ridge"):
            object.__setattr__(self, name, _number(name, getattr(self, name), 0.0))
        for name in ("loss_scale", "rtol", "cg_rtol", "damping"):
            object.__setattr__(self, name, _number(name, getattr(self, name), 0.0, low_open=True))
        object.__setattr__(self, "atol", _number("atol", self.atol, 0.0))
        for name, low in (("max_steps", 1), ("history", 1), ("levels", 1), ("rounds", 1), ("cg_steps", 1)):
            object.__setattr__(self, name, _integer(name, getattr(self, name), low))
