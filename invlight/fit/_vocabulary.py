"""The fit's vocabulary: option values, coefficient names, thresholds (the bottom of the package).

Plain Python, no JAX or equinox: the command line builds its choices and help from these names
at start-up, and ``invlight.fit`` imports this module alone until a solver is asked for.
:class:`FitThresholds` holds the sizes at which the fit changes how it computes (not what):
they are read when the fit is traced, so they are static fields of ``FitConfig`` (``_config``), the jit
static argument, and a different value traces a different program (no cache to clear).
"""

from __future__ import annotations

import dataclasses

from invlight.errors import InvlightError

#: Names of the 9 coefficients in docs/conventions.md order.
COEFFICIENT_NAMES = ("L00", "L1-1", "L10", "L11", "L2-2", "L2-1", "L20", "L21", "L22")


def coefficient_names(order: int = 2) -> tuple[str, ...]:
    """Names "Llm" of the (order + 1)² coefficients in docs/conventions.md order (k = l(l+1) + m):
    :data:`COEFFICIENT_NAMES` for order 2, then "L3-3", ..., "L33", and so on."""
    return tuple(f"L{l}{m}" for l in range(order + 1) for m in range(-l, l + 1))

ROBUST_LOSSES = ("none", "huber", "cauchy")
METHODS = ("auto", "normal-equations", "levenberg-marquardt")
#: What a robust fit's ``fallback`` codes mean: 0 the requested loss converged; 1 a Cauchy fit
#: did not and the Huber fit (from the least-squares start) is returned; 2 no robust fit did and
#: the least-squares fit is returned.
FALLBACKS = ("none", "huber", "least-squares")
#: Lighting models of ``fit_lighting``: 9 SH coefficients per channel, or distant lights + ambient.
MODELS = ("sh", "directional")
#: Exposure of the images of a joint fit: one shared (its scale is the lighting's), or an
#: unknown gain per image fitted with the lighting (the first image's gain is 1).
EXPOSURES = ("shared", "per-image")
#: A fitted gain whose standard error exceeds this fraction of it is weakly determined.
WEAK_GAIN_ERROR = 0.1
#: Ambient terms of ``model="directional"``: none, a constant radiance, or l ≤ 1 radiance.
AMBIENT_MODELS = ("constant", "linear", "none")
#: A coefficient whose variance is this many times what full-sphere coverage gives is "weak"
#: (its standard error is > √10 ≈ 3.2× larger). A hemisphere seen head-on gives about 130 for L00
#: and the coefficient along the view axis, 20 for L22; several views around an object give ≈ 1.
WEAK_VARIANCE_INFLATION = 10.0
#: Iterative-refinement steps after the normal-equation solve of the design-matrix solver (see
#: docs/design/fit.md). The summed solver (constant albedo) needs none: its sums and solves
#: are float64.
REFINEMENT_STEPS = 2
#: Kept for compatibility (a public name): the condition number above which the float32 summed
#: solver took a second refinement step; the float64 summed solver refines nothing.
REFINE_CONDITION = 100.0
#: The summed solver takes the residual sum of squares from its sums (Σ v² − 2 L·b + Lᵀ G L,
#: float64) when the RMS residual is above this fraction of the values' RMS in every channel;
#: below it (noiseless or badly offset data) that difference would cancel too many of float64's
#: digits, and the residuals are summed again in a second pass over the pixels.
FROM_SUMS_FRACTION = 1e-3

# The defaults of FitThresholds (module constants, as before the package split).
#: Pixels per fit (per image with ``per_image=True``) above which the constant-albedo linear
#: fit is summed (the summed solver); smaller fits build the design matrix, whose program
#: compiles in about 1 s of CPU less (a command-line fit of a few small images is mostly
#: compilation) and runs as fast at that size (the measured crossover: docs/design/fit.md,
#: "Thresholds").
#: Also where the streamed fit's chunk sums go from numpy to a compiled program (``_chunk_sums``).
SUMMED_PIXELS = 4096
#: The score outer products of the sandwich covariance are summed over a subsample when a
#: problem has more than this many pixels, and rescaled: the covariance's relative sampling
#: error from that is about 1/√SANDWICH_PIXELS (0.4%), and a 10⁶-pixel fit saves three 9 × 9
#: weighted Gram matrices over all pixels.
SANDWICH_PIXELS = 65536
#: Contiguous pixels per run of the summed solver's sandwich subsample.
SANDWICH_RUN = 16
#: Pixels per compiled step of a streamed fit's chunk sums: larger chunks are padded to a
#: multiple of it, so that chunks of many sizes share a few compiled programs. (The in-memory
#: summed solver makes one pass over all its pixels: no loop, nothing per pixel written.)
SUM_CHUNK = 65536
#: Pixels per block of a pixel sum: each block is summed first, then the block sums.
SUM_BLOCK = 1024
#: Above this many pixels the summed solver counts the used pixels again as an integer, besides
#: its float64 count (exact to 2⁵³; the integer count dates from float32 sums, exact to 2²⁴).
FLOAT_COUNT_PIXELS = 2**24
#: Pixels of the regular subsample on which each start of the directional model is refined
#: before the best start sees all pixels (docs/design/fit.md, "The directional model").
START_PIXELS = 4096
#: Shape buckets of the directional model's program per doubling of the pixel count.
PIXEL_BUCKETS = 4


@dataclasses.dataclass(frozen=True)
class FitThresholds:
    """Sizes at which :func:`invlight.fit.fit_lighting` changes how it computes, not what.

    Frozen and hashable: it is part of the fit's static configuration (a different value
    compiles a different program). The defaults are the module constants of the same names
    in upper case; tests pass other values to reach a code path on small data
    (``fit_lighting(..., thresholds=FitThresholds(summed_pixels=0))``).

    Attributes
    ----------
    summed_pixels : int
        Pixels per fit above which the plain linear fit with a constant albedo is solved from
        sums over the pixels instead of the (M, 9) design matrix.
    sandwich_pixels : int
        Pixels above which the sandwich covariance's scores are summed over a subsample of
        about this many pixels and rescaled.
    sandwich_run : int
        Contiguous pixels per run of that subsample (summed solver).
    sum_chunk : int
        Pixels per compiled step of a streamed fit's chunk sums (larger chunks are padded to a
        multiple of it). The in-memory summed solver makes one pass over all its pixels.
    sum_block : int
        Target block size of the blocked (pairwise-like) pixel sums: the pixels are cut into
        blocks of a divisor of their number near it (the rest, if none, is a block of its own).
    float_count_pixels : int
        Pixels above which the used-pixel count is taken again as an integer (besides the
        float64 count, exact to 2⁵³; a float32 sum counted exactly only up to 2²⁴).
    start_pixels : int
        Directional model: pixels of the regular subsample (every ⌊P / start_pixels⌋-th used
        row, all of them below it) on which each start is refined before the best start is
        refined on all pixels. 4096.
    image_group : int
        Directional model, ``per_image``: images fitted vectorised together (a vmapped
        Levenberg–Marquardt loop runs every lane until the slowest stops; the last group is padded
        with copies of its last image, dropped). 8.
    pixel_buckets : int
        Directional model: its compiled program is keyed by the pixel count rounded up to the
        next of ``pixel_buckets`` sizes per doubling (m 2^e, ``pixel_buckets`` ≤ m <
        2 ``pixel_buckets``), the rows past the photo's padding of weight 0, so photos of
        different sizes share one program (exact: padded rows add 0 to every sum; at most 25%
        more rows at 4). 0: the exact pixel count (one program per size). 4.
    refinement_steps : int
        Iterative-refinement steps after the normal-equation solve of the design-matrix solver
        (and of the robust fit's judged last stage). 2.
    from_sums_fraction : float
        The summed solver takes the residual sum of squares from its sums when the RMS residual
        is above this fraction of the values' RMS in every channel, and sums the residuals again
        otherwise (a number in [0, 1]; 0: always from the sums). 1e-3.
    """

    summed_pixels: int = SUMMED_PIXELS
    sandwich_pixels: int = SANDWICH_PIXELS
    sandwich_run: int = SANDWICH_RUN
    sum_chunk: int = SUM_CHUNK
    sum_block: int = SUM_BLOCK
    float_count_pixels: int = FLOAT_COUNT_PIXELS
    start_pixels: int = START_PIXELS
    image_group: int = 8
    pixel_buckets: int = PIXEL_BUCKETS
    refinement_steps: int = REFINEMENT_STEPS
    from_sums_fraction: float = FROM_SUMS_FRACTION

    def __post_init__(self):
        fraction = self.from_sums_fraction
        if isinstance(fraction, bool) or not isinstance(fraction, (int, float)) or not 0.0 <= fraction <= 1.0:
            raise InvlightError(f"FitThresholds.from_sums_fraction must be a number in [0, 1]; got {fraction!r}")
        object.__setattr__(self, "from_sums_fraction", float(fraction))
        for field in dataclasses.fields(self):
            if field.name == "from_sums_fraction":
                continue
            value = getattr(self, field.name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise InvlightError(f"FitThresholds.{field.name} must be an integer >= 0; got {value!r}")
        for name in ("sandwich_pixels", "sandwich_run", "sum_chunk", "sum_block", "start_pixels", "image_group"):
            if getattr(self, name) < 1:
                raise InvlightError(f"FitThresholds.{name} must be >= 1; got {getattr(self, name)}")
