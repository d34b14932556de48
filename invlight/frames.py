"""Moving SH lighting coefficients between frames by any orthogonal 3 × 3 matrix.

If directions in frame B are d_B = R d_A (R orthogonal: a rotation or a reflection), a lighting
L_A(d_A) is, in frame B, L_B(d_B) = L_A(Rᵀ d_B). Each band l of real SH is closed under
orthogonal maps (Y_lm are harmonic homogeneous polynomials of degree l), so
L_B = D(R) L_A with D(R) block-diagonal, one (2l+1) × (2l+1) block per band:

    D(R)_jk = ∫ Y_j(ω) Y_k(Rᵀ ω) dω,

computed here by a product Gauss–Legendre × uniform-azimuth quadrature that is exact for
polynomials of degree 2L on the sphere. D is differentiable in R, D(R1 R2) = D(R1) D(R2), and
the same R that moves the coefficients moves the normals: irradiance(D(R) L, R n) equals
irradiance(L, n).

Named frames (docs/conventions.md), each given by the matrix taking its directions to the world frame:

- ``"world"``: right-handed, z up.
- ``"rh01"``: the frame of RH01's prefilter program; d_world = (d.z, −d.x, d.y), a reflection.
- ``"openexr"``: OpenEXR's y-up environment-map frame; d_world = (d.z, d.x, d.y), a rotation.
- ``"gltf"``: the y-up world of glTF and three.js (+z toward the viewer), as Blender's glTF
  exporter maps it; d_world = (d.x, −d.z, d.y), a rotation. Blender's own world is z-up and
  already the world frame.
- ``"unity"``: the left-handed y-up world of Unity and Babylon.js (x right, y up, z forward);
  d_world = (−d.x, −d.z, d.y), a reflection. It is the ``gltf`` frame with x negated, which is
  how Babylon's glTF loader brings a right-handed glTF scene into its left-handed world (a root
  node scaled by (1, 1, −1) and turned 180° about y: @babylonjs/loaders glTF/2.0/glTFLoader.ts,
  ``GLTFLoaderCoordinateSystemMode.AUTO``) and how UnityGLTF imports one.
"""

from __future__ import annotations

from functools import lru_cache

import jax.numpy as jnp
import numpy as np

from invlight.errors import InvlightError, describe_shape
from invlight.sh import check_coefficients, sh_basis
from invlight.vocabulary import FRAME_NAMES

__all__ = [
    "FRAMES",
    "frame_matrix",
    "sh_rotation_matrix",
    "rotate_coefficients",
    "change_frame",
    "rotation_matrix",
]

_MATRICES = {
    "world": np.eye(3),
    "rh01": np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
    "openexr": np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
    "gltf": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
    "unity": np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
}
#: For each named frame, the 3 × 3 matrix F with d_world = F d_frame; the names are
#: :data:`invlight.vocabulary.FRAME_NAMES` (plain Python, read by the command line at start-up),
#: in that order.
FRAMES: dict[str, np.ndarray] = {name: _MATRICES[name] for name in FRAME_NAMES}


def frame_matrix(frame: str) -> np.ndarray:
    """The 3 × 3 float64 matrix F of a named frame: d_world = F d_frame.

    Parameters
    ----------
    frame : str
        One of :data:`FRAMES` (world, rh01, openexr, gltf, unity).
    """
    try:
        return FRAMES[frame].copy()
    except KeyError:
        raise InvlightError(
            f"frame must be one of {', '.join(sorted(FRAMES))}; got {frame!r}"
        ) from None


def rotation_matrix(axis, angle):
    """Rotation by ``angle`` (radians, right-handed) about ``axis`` (3,): Rodrigues' formula.

    Parameters
    ----------
    axis : (3,) float
    angle : float

    Returns
    -------
    (3, 3) float
    """
    axis = jnp.asarray(axis, dtype=jnp.result_type(float))
    if axis.shape != (3,):
        raise InvlightError(f"axis must have shape (3,); got {describe_shape(axis.shape)}")
    axis = axis / jnp.linalg.norm(axis)
    k = jnp.array(
        [[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]],
        dtype=axis.dtype,
    )
    angle = jnp.asarray(angle, axis.dtype)
    return jnp.eye(3, dtype=axis.dtype) + jnp.sin(angle) * k + (1.0 - jnp.cos(angle)) * (k @ k)


@lru_cache(maxsize=None)
def _quadrature(order: int) -> tuple[np.ndarray, np.ndarray]:
    """Nodes (N, 3) and weights (N,) exact for polynomials of degree ≤ 2·order on the sphere."""
    count_z = order + 1  # Gauss–Legendre with n nodes is exact to degree 2n − 1 ≥ 2·order
    count_phi = 2 * order + 1  # uniform azimuth: exact for trigonometric degree ≤ 2·order
    z, weight_z = np.polynomial.legendre.leggauss(count_z)
    phi = 2.0 * np.pi * (np.arange(count_phi) + 0.5) / count_phi
    sin_theta = np.sqrt(1.0 - z * z)
    nodes = np.stack(
        [
            np.outer(sin_theta, np.cos(phi)).ravel(),
            np.outer(sin_theta, np.sin(phi)).ravel(),
            np.repeat(z, count_phi),
        ],
        axis=-1,
    )
    weights = np.repeat(weight_z, count_phi) * (2.0 * np.pi / count_phi)
    return nodes, weights


def sh_rotation_matrix(matrix, *, order: int = 2):
    """D(R): the ((L+1)², (L+1)²) block-diagonal matrix moving SH coefficients by R.

    Parameters
    ----------
    matrix : (3, 3) float
        Orthogonal (rotation or reflection); directions move as d_new = R d_old.
    order : int, keyword-only
        Highest SH degree L (static). Default 2: a 9 × 9 matrix.

    Returns
    -------
    ((L+1)², (L+1)²) float
        Exactly block-diagonal (entries between bands are set to 0).
    """
    matrix = jnp.asarray(matrix)
    if not jnp.issubdtype(matrix.dtype, jnp.floating):
        matrix = matrix.astype(jnp.result_type(float))
    if matrix.shape != (3, 3):
        raise InvlightError(
            f"matrix must have shape (3, 3); got {describe_shape(matrix.shape)}"
        )
    nodes, weights = _quadrature(int(order))
    nodes = jnp.asarray(nodes, matrix.dtype)
    weights = jnp.asarray(weights, matrix.dtype)
    basis = sh_basis(nodes, order=order)  # Y_j(ω)
    moved = sh_basis(nodes @ matrix, order=order)  # Y_k(Rᵀ ω): row vector ω·R = (Rᵀω)ᵀ
    full = jnp.einsum("n,nj,nk->jk", weights, basis, moved)
    return full * jnp.asarray(_band_mask(int(order)), matrix.dtype)


@lru_cache(maxsize=None)
def _band_mask(order: int) -> np.ndarray:
    bands = np.repeat(np.arange(order + 1), [2 * l + 1 for l in range(order + 1)])
    return (bands[:, None] == bands[None, :]).astype(np.float64)


def _check_orthogonal_numpy(matrix: np.ndarray, name: str) -> None:
    error = np.max(np.abs(matrix @ matrix.T - np.eye(3)))
    if not np.isfinite(error) or error > 1e-4:
        raise InvlightError(f"{name} must be orthogonal (R Rᵀ = I); got |R Rᵀ − I| = {error:.3g}")


def rotate_coefficients(coeffs, matrix):
    """Coefficients of the lighting moved by R: L'(ω) = L(Rᵀ ω).

    Parameters
    ----------
    coeffs : ((L+1)², C) float
    matrix : (3, 3) float
        Orthogonal. When it is a concrete array its orthogonality is checked.

    Returns
    -------
    ((L+1)², C) float
    """
    coeffs, order = check_coefficients(coeffs)
    if isinstance(matrix, (np.ndarray, list, tuple)):
        _check_orthogonal_numpy(np.asarray(matrix, dtype=np.float64), "matrix")
    rotation = sh_rotation_matrix(jnp.asarray(matrix, coeffs.dtype), order=order)
    return rotation @ coeffs


def change_frame(coeffs, *, source: str = "world", target: str = "world"):
    """Re-express coefficients given in frame ``source`` in frame ``target`` (named frames).

    Parameters
    ----------
    coeffs : ((L+1)², C) float
    source, target : {"world", "rh01", "openexr"}, keyword-only

    Returns
    -------
    ((L+1)², C) float
        The same lighting, as coefficients in ``target``.
    """
    # d_target = F_targetᵀ F_source d_source (F orthogonal, so F⁻¹ = Fᵀ).
    matrix = frame_matrix(target).T @ frame_matrix(source)
    return rotate_coefficients(coeffs, matrix)

