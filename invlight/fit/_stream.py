"""The streamed joint fit: the plain linear fit from chunks of images, its normal equations
accumulated chunk by chunk in float64, so that memory does not grow with the number of images.

Each chunk (some images and their normals) adds its sums to AᵀA and Aᵀv and is dropped; the
residual sum of squares comes from the same sums, the sandwich covariance from a bounded, regular
subsample of rows kept while streaming (every used pixel up to 2 × ``sandwich_pixels``: then the
standard errors are exactly the in-memory ones), and a clip level takes a second pass over a
source that can be iterated twice. Robust losses, the non-negativity prior, per-image fits,
transfer vectors and the directional model are refused. Hand-written: no maintained library
accumulates normal equations over a stream with bounded memory. The passes in detail and why:
docs/design/fit.md ("The streamed fit").
"""

from __future__ import annotations

import collections.abc
import dataclasses
import threading
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from invlight.errors import InvlightError, check_clip_level, check_ridge, describe_shape
from invlight.irradiance import check_normal_encoding
from invlight.fit._vocabulary import FitThresholds
from invlight.fit._options import Albedo, NonNegative, Ridge, Selection, Solver, check_group, priors_tuple
from invlight.fit._design import moment_map, monomial_scales, monomials
from invlight.fit._inputs import check_image_values, valid_normals_numpy
from invlight.fit._result import FitResult, FitStatus
from invlight.fit._statistics import assemble_result
from invlight.fit._chunk_sums import chunk_sums


def is_chunk_source(images) -> bool:
    """Whether ``images`` is a source of chunks for :func:`fit_stream` rather than an array:
    an iterator or generator, a reader object (iterable, not an array or a list), or a list or
    tuple whose first element is a tuple ``(images, normals, ...)``."""
    if hasattr(images, "shape") or hasattr(images, "__array__") or isinstance(images, (str, bytes)):
        return False
    if isinstance(images, (list, tuple)):
        return bool(images) and isinstance(images[0], tuple)
    return isinstance(images, collections.abc.Iterable)


def fit_stream(chunks, *, albedo=1.0, priors=(), select: Selection = Selection(),
               solver: Solver = Solver()) -> FitResult:
    """L̂ = argmin_L Σ_p (v_p − a_p E_L(n_p)/π)² (+ n λ ‖L‖²) over a stream of image chunks.

    The joint fit of :func:`invlight.fit.fit_lighting` (same model, same answer to float
    tolerance, same statistics) without holding the images: each chunk's normal equations are
    accumulated in float64 and the chunk dropped (see this module's notes), so memory does not
    grow with the number of images. ``fit_lighting(chunks, None, ...)`` calls this.

    Parameters
    ----------
    chunks : iterable of tuples
        Each ``(images, normals)``, ``(images, normals, mask)`` or ``(images, normals, mask,
        albedo)`` (``mask`` or ``albedo`` may be None): images (H, W), (H, W, C) or
        (n, H, W, C) float; normals (H, W, 3) shared by the chunk's images or (n, H, W, 3);
        mask (H, W) or (n, H, W) bool (saturated pixels are simply left out of it); albedo a
        float, (C,), or a map (H, W[, C]) / (n, H, W[, C]) overriding the ``albedo`` keyword
        for that chunk. Chunks may differ in size; C must not. With ``clip_level`` the source
        is iterated twice (a list, or a reader such as :class:`invlight.io.ImageStream`). A
        reader with a method ``chunk_name(index)`` has its chunks named so in errors (a file),
        others as "chunk <index>".
    albedo : float, (C,) float or Albedo, keyword-only
        The albedo of chunks that do not give their own. Default 1. ``Albedo(value,
        known=False)`` as in :func:`~invlight.fit.fit_lighting` (lighting × the albedo scale).
    priors : Ridge, keyword-only, optional
        ``Ridge(λ)`` as in :func:`~invlight.fit.fit_lighting` (the non-negativity prior would
        need a pass over the data per iteration).
    select : Selection, keyword-only
        ``clip_level`` as in :func:`~invlight.fit.fit_lighting`: a second pass drops the pixels
        whose fitted value is within 3 RMS residuals of the clip.
    solver : Solver, keyword-only
        ``throw``: raise when the fit fails (degenerate normals, too few pixels) instead of
        returning a result with ``success`` False; ``thresholds.sandwich_pixels`` bounds the
        subsample kept for the sandwich covariance.

    Returns
    -------
    FitResult
        ``coeffs`` (9, C) in the dtype of the first chunk's data (float16 as float32),
        ``robust_scale`` and ``outlier_fraction`` NaN (no robust loss), as the in-memory fit.

    Raises
    ------
    InvlightError
        A chunk that is not a tuple of 2 to 4 arrays, shapes that do not fit together (naming
        the chunk), integer images, normals that are colours, a NaN or Inf pixel value or
        albedo where the fit would use it, a one-shot iterator with ``clip_level``, no usable
        pixel.
    """
    known = albedo if isinstance(albedo, Albedo) else Albedo(albedo)
    priors = priors_tuple(priors)
    if any(isinstance(p, NonNegative) for p in priors):
        raise InvlightError("a streamed fit does not take NonNegative(): the prior would need a pass over the data "
                            "per iteration (fit in memory)")
    select = check_group("select", select, (Selection,), "Selection(clip_level=1.0)", "fit_stream")
    solver = check_group("solver", solver, (Solver,), "Solver(throw=True)", "fit_stream")
    return streamed_fit(chunks, albedo=known.value, albedo_known=known.known, clip_level=select.clip_level,
                        ridge=next((p.weight for p in priors if isinstance(p, Ridge)), 0.0), throw=solver.throw,
                        thresholds=solver.thresholds)


def streamed_fit(chunks, *, albedo, albedo_known: bool, clip_level, ridge: float, throw: bool,
                 thresholds: FitThresholds) -> FitResult:
    """:func:`fit_stream` with its options as the solver takes them (one keyword each)."""
    ridge = check_ridge(ridge)
    clip_level = check_clip_level(clip_level)
    if clip_level is not None and iter(chunks) is chunks:
        raise InvlightError(
            "clip_level needs a second pass over the chunks, but they come from a one-shot iterator "
            "(a generator?); pass a list of chunks or a reader that can be iterated again "
            "(invlight.io.ImageStream)")
    default_albedo = np.asarray(albedo, np.float64)
    if default_albedo.ndim > 1:
        raise InvlightError("albedo (the keyword) of a streamed fit must be a number or one value per "
                            f"channel; got {describe_shape(default_albedo.shape)} (give albedo maps in the "
                            "chunks: (images, normals, mask, albedo))")
    if not np.all(np.isfinite(default_albedo)):
        raise InvlightError(f"albedo must be finite; got {default_albedo.tolist()}")

    first = accumulate(chunks, default_albedo, thresholds, None, warm=ridge)
    coeffs, rms = first.solve(ridge)
    if clip_level is not None:
        rule = (clip_level, coeffs, rms)
        final = accumulate(chunks, default_albedo, thresholds, rule)
        coeffs, rms = final.solve(ridge)
    else:
        final = first
    result = final.result(coeffs, rms, ridge)
    if throw and not bool(result.success):
        raise InvlightError(f"streamed fit failed: {result.message}")
    if not albedo_known:
        result = dataclasses.replace(result, scale_ambiguous=True)
    return result


def design_rows(normals):
    """The design rows d (U, 9) float64 of valid normals (U, 3): Â_k Y_k(n̂)/π."""
    normals = normals.astype(np.float64)
    unit = normals / np.sqrt(np.einsum("pi,pi->p", normals, normals))[:, None]
    x, y, z = unit.T
    rows = np.empty((unit.shape[0], 9))
    for k, (column, factor) in enumerate(zip(monomials(x, y, z, 1.0), monomial_scales())):
        rows[:, k] = column * factor
    return rows


def chunk_layout(where: str, chunk, channels, default_albedo):
    """One chunk checked and flattened: (values (P, C), normals (P, 3), selected (P,) bool (the
    mask; the normals' validity is taken where the sums are), albedo (P, C) or (C,) float64,
    dtype), P the chunk's pixels; ``where`` names it in errors."""
    if not isinstance(chunk, (tuple, list)) or not 2 <= len(chunk) <= 4:
        got = f"a {type(chunk).__name__} of {len(chunk)}" if isinstance(chunk, (tuple, list)) else type(chunk).__name__
        raise InvlightError(f"{where}: a chunk must be a tuple (images, normals[, mask[, albedo]]); got {got}")
    images, normals, mask, albedo = (tuple(chunk) + (None, None))[:4]
    if images is None or normals is None:
        raise InvlightError(f"{where}: a chunk needs images and normals; got None")
    try:
        images = check_image_values(np.asarray(images))
    except InvlightError as error:
        raise InvlightError(f"{where}: {error}") from None
    if not np.issubdtype(images.dtype, np.floating):
        raise InvlightError(f"{where}: images must be floats; got {images.dtype}")
    if images.ndim == 3:
        images = images[None]
    if images.ndim != 4:
        raise InvlightError(f"{where}: images must be (H, W), (H, W, C) or (n, H, W, C); got "
                            f"{describe_shape(images.shape)}")
    count, height, width, chunk_channels = images.shape
    if channels is not None and chunk_channels != channels:
        raise InvlightError(f"{where}: images have {chunk_channels} channels, the chunks before {channels}")
    normals = np.asarray(normals)
    if not np.issubdtype(normals.dtype, np.floating):
        raise InvlightError(f"{where}: normals must be floats; got {normals.dtype}")
    if normals.shape not in ((height, width, 3), (count, height, width, 3)):
        raise InvlightError(f"{where}: normals must be (H, W, 3) or (n, H, W, 3) = {(count, height, width, 3)} "
                            f"for images {describe_shape(images.shape)}; got {describe_shape(normals.shape)}")
    try:
        check_normal_encoding(normals, name="normals")
    except InvlightError as error:
        raise InvlightError(f"{where}: {error}") from None
    pixels = count * height * width
    flat_normals = np.broadcast_to(normals, (count, height, width, 3)).reshape(pixels, 3)
    selected = np.ones(pixels, bool)
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape not in ((height, width), (count, height, width)):
            raise InvlightError(f"{where}: mask must be (H, W) or (n, H, W) = {(count, height, width)}; got "
                                f"{describe_shape(mask.shape)}")
        selected = np.broadcast_to(mask.astype(bool), (count, height, width)).reshape(pixels)
    values = images.reshape(pixels, chunk_channels)
    if albedo is None:
        albedo = default_albedo
    albedo = np.asarray(albedo, np.float64)
    if albedo.ndim <= 1:
        if albedo.shape not in ((), (1,), (chunk_channels,)):
            raise InvlightError(f"{where}: albedo must be a number, (C,) = ({chunk_channels},) or a map; got "
                                f"{describe_shape(albedo.shape)}")
        albedo = np.broadcast_to(albedo, (chunk_channels,))
        if not np.all(np.isfinite(albedo)):
            raise InvlightError(f"{where}: albedo must be finite; got {albedo.tolist()}")
    else:
        maps = albedo if albedo.shape[-1] == chunk_channels and albedo.ndim in (3, 4) else albedo[..., None]
        if maps.shape[:-1] not in ((height, width), (count, height, width)):
            raise InvlightError(f"{where}: an albedo map must be (H, W[, C]) or (n, H, W[, C]) for images "
                                f"{describe_shape(images.shape)}; got {describe_shape(albedo.shape)}")
        albedo = np.broadcast_to(maps, (count, height, width, chunk_channels)).reshape(pixels, chunk_channels)
    return values, flat_normals, selected, albedo, np.result_type(images.dtype, normals.dtype)


@dataclasses.dataclass
class Sums:
    """The float64 sums of one pass over the chunks (see the module's notes)."""

    channels: int
    dtype: object
    budget: int
    used: int = 0
    candidates: int = 0  # pixels seen (the subsample's running index)
    gram: np.ndarray = None  # (C, 9, 9) Σ a² d dᵀ
    shared: np.ndarray = None  # (9, 9) Σ d dᵀ
    rhs: np.ndarray = None  # (C, 9) Σ a d v
    squares: np.ndarray = None  # (C,) Σ v²
    total: np.ndarray = None  # (C,) Σ v
    stride: int = 1
    kept: list = dataclasses.field(default_factory=list)  # (indices, rows, values, albedo) per chunk
    kept_count: int = 0

    def __post_init__(self):
        channels = self.channels
        self.gram = np.zeros((channels, 9, 9))
        self.shared = np.zeros((9, 9))
        self.rhs = np.zeros((channels, 9))
        self.squares = np.zeros(channels)
        self.total = np.zeros(channels)

    def add(self, parts, albedo):
        """Add one chunk's sums (:func:`chunk_sums`); albedo (C,) for a constant one, else None."""
        factors = np.asarray(monomial_scales())
        outer = factors[:, None] * factors[None, :]
        table = moment_map()[1]
        shared = table @ parts["moments"] * outer
        self.shared += shared
        if albedo is not None:
            self.gram += (albedo**2)[:, None, None] * shared[None]
            self.rhs += albedo[:, None] * parts["rhs"] * factors
        else:
            self.gram += np.einsum("ijm,cm->cij", table, parts["albedo_moments"]) * outer
            self.rhs += parts["rhs"] * factors
        self.squares += parts["squares"]
        self.total += parts["total"]
        self.used += int(round(float(parts["count"])))

    def keep_subsample(self, normals, values, albedo, selected, clip_rule):
        """Keep the rows of every ``stride``-th candidate pixel of one chunk (those a clip rule
        keeps), for the sandwich; halve the subsample when it outgrows 2 × ``budget``."""
        pixels = selected.shape[0]
        # Thin out first (stride doubled) when this chunk would overflow, so that a large chunk
        # never has more than 2 × budget rows built. The stride runs over all pixels (used or
        # not, as the in-memory subsample): no pass over the chunk to find the used ones.
        while self.kept_count + pixels / self.stride > 2 * self.budget:
            self.halve()
        first = (-self.candidates) % self.stride
        picks = np.arange(first, pixels, self.stride)
        indices = self.candidates + picks
        self.candidates += pixels
        used = selected[picks] & valid_normals_numpy(normals[picks])
        picks, indices = picks[used], indices[used]
        if not picks.size:
            return
        rows = design_rows(normals[picks])
        picked_values = values[picks].astype(np.float64)
        picked_albedo = albedo[picks] if albedo.ndim == 2 else np.broadcast_to(albedo, (picks.size, self.channels))
        if clip_rule is not None:
            clip, coeffs, rms = clip_rule
            keep = np.all(picked_albedo * (rows @ coeffs) < clip - 3.0 * rms, axis=-1)
            indices, rows, picked_values, picked_albedo = indices[keep], rows[keep], picked_values[keep], picked_albedo[keep]
        self.kept.append((indices, rows, picked_values, np.array(picked_albedo, np.float64)))
        self.kept_count += indices.size

    def halve(self):
        """Double the subsample's stride: keep the rows whose running index it divides."""
        self.stride *= 2
        self.kept = [tuple(a[part[0] % self.stride == 0] for a in part) for part in self.kept]
        self.kept = [part for part in self.kept if part[0].size]
        self.kept_count = sum(part[0].size for part in self.kept)

    def solve(self, ridge: float):
        """(coeffs (9, C), rms (C,)) float64 of the accumulated normal equations."""
        n = max(self.used, 1)
        hessian = self.gram + ridge * n * np.eye(9)
        try:
            coeffs = np.linalg.solve(hessian, self.rhs[..., None])[..., 0]  # (C, 9)
        except np.linalg.LinAlgError:  # a singular system: assemble_result names it
            coeffs = np.full((self.channels, 9), np.nan)
        squares = (self.squares - 2.0 * np.einsum("ck,ck->c", coeffs, self.rhs)
                   + np.einsum("ck,ckj,cj->c", coeffs, self.gram, coeffs))
        return coeffs.T, np.sqrt(np.maximum(squares, 0.0) / n)

    def result(self, coeffs, rms, ridge: float) -> FitResult:
        """The :class:`FitResult` of ``coeffs`` (9, C): the sandwich from the kept subsample."""
        scores = np.zeros((self.channels, 9, 9))
        if self.kept_count:
            rows = np.concatenate([part[1] for part in self.kept])
            values = np.concatenate([part[2] for part in self.kept])
            albedo = np.concatenate([part[3] for part in self.kept])
            weighted = (albedo * (values - albedo * (rows @ coeffs))) ** 2  # (S, C): (a r)²
            for c in range(self.channels):
                scores[c] = rows.T @ (rows * weighted[:, c : c + 1])
            scores *= self.used / self.kept_count
        n = max(self.used, 1)
        return finished_result(self.dtype, coeffs, ridge, gram=self.gram, hessian=self.gram + ridge * n * np.eye(9),
                               scores=scores, shared=self.shared, used=float(self.used), rms=rms,
                               mean_value=self.total / n)


def finished_result(dtype, coeffs, ridge: float, **sums) -> FitResult:
    """The :class:`FitResult` of float64 sums (numpy) cast to ``dtype``: :func:`finish`."""
    channels = coeffs.shape[1]
    return finish(jnp.asarray(coeffs, dtype), scale=jnp.asarray(1.0, dtype),
                  robust_scale=jnp.full((channels,), jnp.nan, dtype),
                  outlier_fraction=jnp.full((channels,), jnp.nan, dtype), ridge=ridge,
                  **{name: jnp.asarray(value, dtype) for name, value in sums.items()})


def warm_finish(dtype, channels: int, ridge: float) -> threading.Thread:
    """Trace, lower and compile (or load from the compilation cache) :func:`finished_result`
    for ``channels`` and ``dtype`` in a background thread, on stand-in sums (an identity Gram
    matrix): JAX's caches then hold the programs when the real sums arrive. This is a second or
    more of a short streamed fit's fixed cost, done while the files are read (the reading thread
    and XLA's work release the GIL)."""
    eye = np.broadcast_to(np.eye(9), (channels, 9, 9))
    stand_in = dict(gram=eye, hessian=eye, scores=eye, shared=np.eye(9), used=1.0, rms=np.ones(channels),
                    mean_value=np.ones(channels))

    x64 = bool(jax.config.jax_enable_x64)  # the caller's (thread-local) setting, as its own call will have
    # float64 data without x64 becomes float32 in the real call (with JAX's warning there): the
    # stand-ins are cast here, so the warm-up compiles the same programs and warns of nothing.
    dtype = jax.dtypes.canonicalize_dtype(dtype)

    def run():
        try:
            with jax.enable_x64(x64):
                jax.block_until_ready(finished_result(dtype, np.zeros((9, channels)), ridge, **stand_in))
        except Exception:  # only a warm-up: the real call reports any error
            pass

    thread = threading.Thread(target=run, name="invlight-warm-finish", daemon=True)
    thread.start()
    return thread


@partial(jax.jit, static_argnames=("ridge",))
def finish(coeffs, *, ridge, **sums) -> FitResult:
    """:func:`assemble_result` of a streamed solution, jitted: one compilation per shape instead
    of one per operation."""
    return assemble_result(coeffs, **sums, status=FitStatus.successful, iterations=1, robust="none", ridge=ridge)


def finish_chunk(sums, where, resolve, values, normals, selected, albedo, clip_rule) -> None:
    """Add a chunk's sums (once computed) and its subsample rows to ``sums``; non-finite sums
    are traced back to the chunk's bad pixels."""
    parts = resolve()
    if not (np.all(np.isfinite(parts["squares"])) and np.all(np.isfinite(parts["rhs"]))):
        # Only now look at the data, to say which pixels are bad.
        with np.errstate(invalid="ignore"):
            selected = selected & valid_normals_numpy(normals)
            bad_values = selected & ~np.all(np.isfinite(values), axis=-1)
            if np.any(bad_values):
                raise InvlightError(f"{where}: {int(bad_values.sum())} used pixels (valid normal, in the "
                                    "mask) are NaN or Inf; mask them out or fix the images")
            if albedo.ndim == 2:
                bad_albedo = selected & ~np.all(np.isfinite(albedo), axis=-1)
                raise InvlightError(f"{where}: {int(bad_albedo.sum())} used pixels have a NaN or Inf albedo")
        raise InvlightError(f"{where}: the sums over its pixels are not finite (values too large?)")
    sums.add(parts, albedo if albedo.ndim == 1 else None)
    sums.keep_subsample(normals, values, albedo, selected, clip_rule)


def accumulate(chunks, default_albedo, thresholds, clip_rule, warm=None) -> Sums:
    """One pass over ``chunks``: their :class:`Sums`; ``clip_rule`` (clip, coeffs, rms) drops
    the pixels predicted within 3 RMS of the clip (the second pass of a clipped fit); ``warm``
    (the ridge) compiles the result's programs meanwhile (:func:`warm_finish`)."""
    sums = pending = None
    name_of = getattr(chunks, "chunk_name", None)  # a reader's name for a chunk (its file)
    for index, chunk in enumerate(chunks):
        where = f"chunk {index}" if name_of is None else name_of(index)
        values, normals, selected, albedo, dtype = chunk_layout(
            where, chunk, None if sums is None else sums.channels, default_albedo)
        if sums is None:
            dtype = jnp.float32 if np.finfo(dtype).bits < 32 else dtype
            sums = Sums(channels=values.shape[-1], dtype=dtype, budget=thresholds.sandwich_pixels)
            if warm is not None and clip_rule is None:
                warm_finish(dtype, sums.channels, warm)
        # The device sums this chunk while the next one is read (asynchronous dispatch).
        if pending is not None:
            finish_chunk(sums, *pending, clip_rule)
        pending = (where, chunk_sums(normals, values, albedo, selected, clip_rule, thresholds),
                   values, normals, selected, albedo)
    if pending is not None:
        finish_chunk(sums, *pending, clip_rule)
    if sums is None:
        raise InvlightError("the stream of chunks is empty: no images to fit")
    if sums.used == 0:
        raise InvlightError("no pixel of the chunks has a valid normal inside the mask; nothing to fit")
    if sums.used < 9:
        raise InvlightError(f"the chunks have only {sums.used} usable pixels; fitting 9 coefficients per channel "
                            "needs at least 9 (valid normal, in the mask, not saturated)")
    return sums


def streamed_fit_lighting(chunks, normals, *, albedo, albedo_known, clip_level, ridge, throw, thresholds,
                          **others) -> FitResult:
    """:func:`fit_stream` for ``fit_lighting(chunks, None, ...)``: the options a streamed fit
    cannot take (``others`` away from their defaults) are refused by name."""
    if normals is not None:
        raise InvlightError("fit_lighting was given a stream of chunks: the normals come in the chunks "
                            "(images, normals[, mask[, albedo]]), so pass normals=None")
    defaults = dict(transfer=None, mask=None, saturated=None, robust="none", robust_scale=None, nonnegative=False,
                    per_image=False, method="auto", model="sh")
    refused = [name for name, value in others.items() if name in defaults and value is not defaults[name]
               and value != defaults[name]]
    if refused:
        raise InvlightError(
            f"a streamed fit (chunks of images) does not take {', '.join(refused)}: it accumulates the normal "
            "equations of the plain least-squares SH fit (robust losses and the prior would need a pass over "
            "the data per iteration, per-image fits are independent fits: invlight batch); give mask and "
            "saturation per chunk as (images, normals, mask)")
    return streamed_fit(chunks, albedo=albedo, albedo_known=albedo_known, clip_level=clip_level, ridge=ridge,
                        throw=throw, thresholds=FitThresholds() if thresholds is None else thresholds)
