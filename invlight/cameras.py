"""Calibrated pinhole cameras: intrinsics, world-to-camera extrinsics and lens distortion.

A :class:`PinholeCamera` projects world points to pixels and turns pixels into rays, so it can
be given to :func:`invlight.geometry.render_normals` in place of a look-at
:class:`invlight.geometry.Camera` (which uses ``rays()``, ``width``, ``height``, ``eye`` and
``basis()``).

Conventions (the OpenCV camera frame, COLMAP's pixel coordinates):

- camera frame: x right, y down, z forward; ``x_cam = R x_world + t``;
- distortion: OpenCV's radial-tangential model on the normalised image plane
  (x, y) = (X/Z, Y/Z), r² = x² + y²::

      x_d = x (1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2 x²)
      y_d = y (1 + k1 r² + k2 r⁴ + k3 r⁶) + p1 (r² + 2 y²) + 2 p2 x y

  then ``u = fx x_d + cx``, ``v = fy y_d + cy``;
- pixel coordinates: (u, v) = (0, 0) is the upper-left corner of the upper-left pixel, u grows
  to the right and v downwards; pixel (column i, row j) covers [i, i + 1) × [j, j + 1) and has
  its centre at (i + ½, j + ½). This is COLMAP's convention ("the upper left pixel center has
  coordinate (0.5, 0.5)", src/colmap/sensor/models.h) and nerfstudio's. OpenCV puts pixel
  centres at integers (the upper-left pixel's centre is (0, 0)), so an OpenCV camera matrix
  has ``cx_opencv = cx − ½`` and ``cy_opencv = cy − ½`` (COLMAP FAQ, "cx_colmap = cx_opencv +
  0.5"; :meth:`PinholeCamera.opencv_camera_matrix`).

The ``model`` names are COLMAP's, restricted to the parameters above: SIMPLE_PINHOLE (f, cx,
cy), PINHOLE (fx, fy, cx, cy), SIMPLE_RADIAL (f, cx, cy, k1), RADIAL (f, cx, cy, k1, k2), OPENCV
(fx, fy, cx, cy, k1, k2, p1, p2) and FULL_OPENCV (OPENCV plus k3; COLMAP's k4, k5, k6 are 0).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from invlight.errors import InvlightError, describe_shape

__all__ = ["PinholeCamera", "CAMERA_MODELS", "check_rotation", "rotation_from_quaternion",
           "quaternion_from_rotation"]

# Which parameters each model may use: (one focal length, distortion names).
_MODEL_PARAMETERS = {
    "SIMPLE_PINHOLE": (True, ()),
    "PINHOLE": (False, ()),
    "SIMPLE_RADIAL": (True, ("k1",)),
    "RADIAL": (True, ("k1", "k2")),
    "OPENCV": (False, ("k1", "k2", "p1", "p2")),
    "FULL_OPENCV": (False, ("k1", "k2", "p1", "p2", "k3")),
}
CAMERA_MODELS = tuple(_MODEL_PARAMETERS)
_DISTORTION = ("k1", "k2", "p1", "p2", "k3")

# R must satisfy |R Rᵀ − I| ≤ this: loose enough for rotations printed with 7 digits.
_ORTHONORMAL_TOLERANCE = 1e-5


def _finite(name: str, value) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise InvlightError(f"camera {name} must be a number; got {value!r}") from None
    if isinstance(value, bool) or not math.isfinite(number):
        raise InvlightError(f"camera {name} must be a finite number; got {value!r}")
    return number


def _size(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer, float, np.floating)):
        raise InvlightError(f"camera {name} must be a positive integer; got {value!r}")
    if not math.isfinite(value) or int(value) != value or value < 1:
        raise InvlightError(f"camera {name} must be a positive integer; got {value!r}")
    return int(value)


def check_rotation(rotation, *, what: str = "camera R") -> np.ndarray:
    """The (3, 3) float64 rotation ``rotation``, checked orthonormal with determinant +1.

    A matrix within 1e-5 of orthonormal (rounded digits in a file) is replaced by the nearest
    rotation (its polar factor), so that every camera holds an exact rotation.
    """
    matrix = np.array(rotation, dtype=np.float64)
    if matrix.shape != (3, 3):
        raise InvlightError(f"{what} must be a (3, 3) rotation matrix; got shape "
                            f"{describe_shape(matrix.shape)}")
    if not np.all(np.isfinite(matrix)):
        raise InvlightError(f"{what} must be finite; got {matrix.tolist()}")
    error = float(np.max(np.abs(matrix @ matrix.T - np.eye(3))))
    if error > _ORTHONORMAL_TOLERANCE:
        raise InvlightError(f"{what} must be orthonormal (R Rᵀ = I within {_ORTHONORMAL_TOLERANCE:g}); "
                            f"|R Rᵀ − I| is {error:.3g} for {np.round(matrix, 6).tolist()}")
    if np.linalg.det(matrix) < 0:
        raise InvlightError(f"{what} must be a rotation (determinant +1); got a reflection "
                            f"(determinant {np.linalg.det(matrix):.6g})")
    if error > 1e-13:
        u, _, vt = np.linalg.svd(matrix)
        matrix = u @ vt
    return matrix


def rotation_from_quaternion(quaternion) -> np.ndarray:
    """The rotation matrix of a Hamilton quaternion (qw, qx, qy, qz) (normalised here).

    Parameters
    ----------
    quaternion : (4,) float
        Scalar first, as in COLMAP's images.txt and Eigen.

    Returns
    -------
    (3, 3) float64
    """
    q = np.asarray(quaternion, dtype=np.float64)
    norm = float(np.linalg.norm(q)) if q.shape == (4,) else float("nan")
    if not (math.isfinite(norm) and norm > 1e-8):
        raise InvlightError(f"quaternion must be 4 finite numbers (qw, qx, qy, qz), not all zero; "
                            f"got {np.asarray(quaternion).tolist()}")
    w, x, y, z = q / norm
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def quaternion_from_rotation(rotation) -> np.ndarray:
    """The unit Hamilton quaternion (qw, qx, qy, qz), qw ≥ 0, of a (3, 3) rotation matrix."""
    m = check_rotation(rotation, what="rotation")
    # Shepperd's method: divide by the largest of the four candidate components (stable).
    trace = np.trace(m)
    candidates = np.array([trace, m[0, 0], m[1, 1], m[2, 2]])
    k = int(np.argmax(candidates))
    if k == 0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif k == 1:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif k == 2:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


def _smallest_model(fx, fy, distortion: dict) -> str:
    used = {name for name, value in distortion.items() if value != 0}
    for model, (single_focal, names) in _MODEL_PARAMETERS.items():
        if (fx == fy or not single_focal) and used <= set(names):
            return model
    raise AssertionError("FULL_OPENCV accepts every parameter")


@dataclasses.dataclass(frozen=True, eq=False)
class PinholeCamera:
    """A calibrated pinhole camera with OpenCV lens distortion (conventions: module docstring).

    Attributes
    ----------
    fx, fy : float
        Focal lengths in pixels (> 0).
    cx, cy : float
        Principal point in invlight's (COLMAP's) pixel coordinates: the upper-left pixel's
        centre is (0.5, 0.5). A camera centred on a W × H image has (cx, cy) = (W/2, H/2).
    width, height : int
        Image size in pixels.
    R : (3, 3) float64
        World-to-camera rotation (orthonormal, determinant +1; read-only array).
    t : (3,) float64
        World-to-camera translation: ``x_cam = R x_world + t`` (read-only array).
    k1, k2, p1, p2, k3 : float
        OpenCV distortion coefficients (radial k1, k2, k3; tangential p1, p2), default 0.
    model : str or None
        One of :data:`CAMERA_MODELS`; ``None`` picks the smallest model that holds the
        parameters. A given model is checked: SIMPLE_* and RADIAL need fx == fy, and no model
        may carry a distortion coefficient it does not have.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    R: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(3))
    t: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    k3: float = 0.0
    model: str | None = None

    def __post_init__(self):
        for name in ("fx", "fy"):
            value = _finite(name, getattr(self, name))
            if value <= 0:
                raise InvlightError(f"camera {name} must be a positive focal length in pixels; "
                                    f"got {getattr(self, name)!r}")
            object.__setattr__(self, name, value)
        for name in ("cx", "cy", *_DISTORTION):
            object.__setattr__(self, name, _finite(name, getattr(self, name)))
        for name in ("width", "height"):
            object.__setattr__(self, name, _size(name, getattr(self, name)))
        rotation = check_rotation(self.R)
        translation = np.array(self.t, dtype=np.float64)
        if translation.shape != (3,) or not np.all(np.isfinite(translation)):
            raise InvlightError(f"camera t must be 3 finite numbers; got {np.asarray(self.t).tolist()}")
        rotation.flags.writeable = False
        translation.flags.writeable = False
        object.__setattr__(self, "R", rotation)
        object.__setattr__(self, "t", translation)
        distortion = self.distortion_dict()
        if self.model is None:
            object.__setattr__(self, "model", _smallest_model(self.fx, self.fy, distortion))
        else:
            if self.model not in _MODEL_PARAMETERS:
                raise InvlightError(f"camera model must be one of {', '.join(CAMERA_MODELS)}; "
                                    f"got {self.model!r}")
            single_focal, names = _MODEL_PARAMETERS[self.model]
            if single_focal and self.fx != self.fy:
                raise InvlightError(f"camera model {self.model} has one focal length; got fx = "
                                    f"{self.fx!r} and fy = {self.fy!r}")
            extra = sorted(name for name, value in distortion.items()
                           if value != 0 and name not in names)
            if extra:
                raise InvlightError(f"camera model {self.model} has distortion parameters "
                                    f"{list(names) or 'none'}; got non-zero {extra}")

    # -- construction -----------------------------------------------------------------------

    @classmethod
    def look_at(cls, eye, target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0), *, width: int,
                height: int, fx: float, fy: float | None = None, cx: float | None = None,
                cy: float | None = None, **distortion) -> "PinholeCamera":
        """A camera at ``eye`` looking at ``target``, image up along ``up`` projected.

        Image right is ``forward × up`` (as for :class:`invlight.geometry.Camera`); ``fy``
        defaults to ``fx`` and the principal point to the image centre (W/2, H/2).
        ``distortion`` takes k1, k2, p1, p2, k3 and model.
        """
        eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
        for name, vector in (("eye", eye), ("target", target), ("up", up)):
            if vector.shape != (3,) or not np.all(np.isfinite(vector)):
                raise InvlightError(f"{name} must be 3 finite numbers (x, y, z); got {vector.tolist()}")
        forward = target - eye
        if np.linalg.norm(forward) == 0:
            raise InvlightError(f"camera eye and target must differ; both are {eye.tolist()}")
        forward = forward / np.linalg.norm(forward)
        right = np.cross(forward, up)
        if np.linalg.norm(right) < 1e-6 * max(np.linalg.norm(up), 1e-300):
            raise InvlightError(f"camera up {up.tolist()} must not be parallel to the view "
                                f"direction {forward.tolist()}")
        right /= np.linalg.norm(right)
        image_up = np.cross(right, forward)
        rotation = np.stack([right, -image_up, forward])  # rows: camera x, y (down), z in world
        return cls(fx=fx, fy=fx if fy is None else fy,
                   cx=width / 2 if cx is None else cx, cy=height / 2 if cy is None else cy,
                   width=width, height=height, R=rotation, t=-rotation @ eye, **distortion)

    @classmethod
    def from_look_at_camera(cls, camera) -> "PinholeCamera":
        """The calibrated form of a perspective :class:`invlight.geometry.Camera`.

        Its rays are the look-at camera's: the vertical field of view ``fov`` spans the image
        height, so fx = fy = H / (2 tan(fov/2)) and the principal point is (W/2, H/2).
        """
        if getattr(camera, "projection", None) != "perspective":
            raise InvlightError(f"only a perspective look-at camera has a pinhole form; got "
                                f"projection {getattr(camera, 'projection', None)!r}")
        focal = camera.height / (2.0 * math.tan(math.radians(camera.fov) / 2.0))
        return cls.look_at(camera.eye, camera.target, camera.up, width=camera.width,
                           height=camera.height, fx=focal)

    @classmethod
    def from_dict(cls, document: dict) -> "PinholeCamera":
        """The camera described by ``document`` (as written by :meth:`to_dict`)."""
        if not isinstance(document, dict):
            raise InvlightError(f"camera must be a JSON object; got {type(document).__name__}")
        names = {field.name for field in dataclasses.fields(cls)}
        unknown = sorted(set(document) - names)
        if unknown:
            raise InvlightError(f"camera has unknown entries {unknown}; expected {sorted(names)}")
        missing = sorted({"fx", "fy", "cx", "cy", "width", "height"} - set(document))
        if missing:
            raise InvlightError(f"camera is missing {missing}")
        return cls(**document)

    def to_dict(self) -> dict:
        """A JSON-serialisable description; inverse of :meth:`from_dict`."""
        return {"model": self.model, "width": self.width, "height": self.height,
                "fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
                **self.distortion_dict(), "R": self.R.tolist(), "t": self.t.tolist()}

    def replace(self, **changes) -> "PinholeCamera":
        """A copy with some attributes changed (``model`` is re-derived unless given)."""
        changes.setdefault("model", None)
        return dataclasses.replace(self, **changes)

    # -- derived quantities -----------------------------------------------------------------

    def __eq__(self, other):
        if not isinstance(other, PinholeCamera):
            return NotImplemented
        return (self.model == other.model and self.width == other.width
                and self.height == other.height
                and all(getattr(self, name) == getattr(other, name)
                        for name in ("fx", "fy", "cx", "cy", *_DISTORTION))
                and np.array_equal(self.R, other.R) and np.array_equal(self.t, other.t))

    __hash__ = None

    def distortion_dict(self) -> dict:
        """{"k1", "k2", "p1", "p2", "k3"}: the distortion coefficients by name."""
        return {name: getattr(self, name) for name in _DISTORTION}

    @property
    def distortion(self) -> np.ndarray:
        """(5,) float64: OpenCV's ``distCoeffs`` order (k1, k2, p1, p2, k3)."""
        return np.array([getattr(self, name) for name in _DISTORTION])

    @property
    def has_distortion(self) -> bool:
        return any(getattr(self, name) != 0 for name in _DISTORTION)

    @property
    def camera_matrix(self) -> np.ndarray:
        """(3, 3) float64 K in invlight's (COLMAP's) pixel coordinates."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def opencv_camera_matrix(self) -> np.ndarray:
        """(3, 3) float64 K in OpenCV's pixel coordinates (integer pixel centres): the
        principal point moved by −½ pixel. ``cv2.projectPoints`` with this K and
        :attr:`distortion` gives :meth:`project` − ½."""
        matrix = self.camera_matrix
        matrix[:2, 2] -= 0.5
        return matrix

    @property
    def center(self) -> np.ndarray:
        """(3,) float64: the camera position in the world, −Rᵀ t."""
        return -self.R.T @ self.t

    @property
    def eye(self) -> np.ndarray:
        """(3,) float64: :attr:`center` under the name :class:`invlight.geometry.Camera` uses
        (``render_normals`` measures depth from ``camera.eye`` along ``basis()[2]``)."""
        return self.center

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(right, up, forward): the camera's axes in the world frame, float64, as
        :meth:`invlight.geometry.Camera.basis` gives them (up is image up, −y of the camera)."""
        return self.R[0].copy(), -self.R[1], self.R[2].copy()

    @property
    def forward(self) -> np.ndarray:
        """(3,) float64: the optical axis (camera +z) in the world frame."""
        return self.R[2].copy()

    def camera_to_world(self) -> np.ndarray:
        """(4, 4) float64 camera-to-world transform in the OpenCV camera convention."""
        matrix = np.eye(4)
        matrix[:3, :3] = self.R.T
        matrix[:3, 3] = self.center
        return matrix

    # -- projection -------------------------------------------------------------------------

    def distort(self, normalized) -> np.ndarray:
        """Apply the lens distortion to normalised image points (X/Z, Y/Z).

        Parameters
        ----------
        normalized : (..., 2) float

        Returns
        -------
        (..., 2) float64
        """
        points = np.asarray(normalized, dtype=np.float64)
        x, y = points[..., 0], points[..., 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
        xd = x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x)
        yd = y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y
        return np.stack([xd, yd], axis=-1)

    def undistort(self, distorted, *, max_iterations: int = 50) -> np.ndarray:
        """Invert :meth:`distort`: normalised points whose distorted images are ``distorted``.

        Parameters
        ----------
        distorted : (..., 2) float
            Distorted normalised points ((u − cx)/fx, (v − cy)/fy).
        max_iterations : int, keyword-only

        Returns
        -------
        (..., 2) float64

        Raises
        ------
        InvlightError
            If the iteration does not converge (the distortion folds over itself there, so no
            unique ray exists: the coefficients are not valid that far from the centre).
        """
        target = np.asarray(distorted, dtype=np.float64)
        if not self.has_distortion:
            return target.copy()
        # The iterative inverse that OpenCV's undistortPoints and COLMAP's
        # IterativeUndistortion compute. OpenCV iterates the fixed point
        # x = (x_d − tangential(x)) / radial(x) a fixed number of times (5 by default); we take
        # Newton steps on distort(x) = x_d instead (COLMAP's choice), which reach the same
        # fixed point to 1e-15 in a few iterations even where the fixed point is slow.
        x, y = target[..., 0].copy(), target[..., 1].copy()
        k1, k2, k3, p1, p2 = self.k1, self.k2, self.k3, self.p1, self.p2
        scale = 1.0 + np.abs(target).max(initial=0.0)
        for _ in range(max_iterations):
            r2 = x * x + y * y
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r²
            fx = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - target[..., 0]
            fy = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - target[..., 1]
            a = radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x
            b = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y
            c = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y
            d = radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x
            determinant = a * d - b * c
            with np.errstate(divide="ignore", invalid="ignore"):
                dx = (d * fx - b * fy) / determinant
                dy = (a * fy - c * fx) / determinant
            x -= dx
            y -= dy
            if np.all(np.abs(dx) + np.abs(dy) <= 1e-15 * scale):
                break
        residual = np.abs(self.distort(np.stack([x, y], axis=-1)) - target).max(axis=-1)
        bad = ~(residual <= 1e-9 * scale)
        if np.any(bad):
            index = np.unravel_index(int(np.argmax(bad)), bad.shape) if bad.ndim else ()
            raise InvlightError(
                f"camera distortion (k1, k2, p1, p2, k3) = {tuple(self.distortion.tolist())} has no "
                f"inverse at normalised point {target[index].tolist()}: the model folds over "
                f"itself inside the image, so these coefficients are not valid there")
        return np.stack([x, y], axis=-1)

    def project(self, points_world) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates and depths of world points, lens distortion applied.

        Parameters
        ----------
        points_world : (..., 3) float

        Returns
        -------
        pixels : (..., 2) float64
            (u, v) in invlight's pixel coordinates (the upper-left pixel's centre is
            (0.5, 0.5)); NaN for points not in front of the camera (depth ≤ 0).
        depth : (...) float64
            z in the camera frame (distance along the optical axis).
        """
        points = np.asarray(points_world, dtype=np.float64)
        if points.ndim == 0 or points.shape[-1] != 3:
            raise InvlightError(f"points_world must have shape (..., 3); got "
                                f"{describe_shape(points.shape)}")
        camera = points @ self.R.T + self.t
        depth = camera[..., 2]
        in_front = depth > 0
        safe = np.where(in_front, depth, 1.0)
        normalized = camera[..., :2] / safe[..., None]
        distorted = self.distort(normalized)
        pixels = distorted * np.array([self.fx, self.fy]) + np.array([self.cx, self.cy])
        pixels[~in_front] = np.nan
        return pixels, depth

    def pixel_rays(self, pixels) -> np.ndarray:
        """Unit world directions of the rays through pixel coordinates ``pixels`` (undistorted).

        Parameters
        ----------
        pixels : (..., 2) float
            (u, v) in invlight's pixel coordinates.

        Returns
        -------
        (..., 3) float64
        """
        pixels = np.asarray(pixels, dtype=np.float64)
        if pixels.ndim == 0 or pixels.shape[-1] != 2:
            raise InvlightError(f"pixels must have shape (..., 2); got {describe_shape(pixels.shape)}")
        distorted = (pixels - np.array([self.cx, self.cy])) / np.array([self.fx, self.fy])
        normalized = self.undistort(distorted)
        camera = np.concatenate([normalized, np.ones(normalized.shape[:-1] + (1,))], axis=-1)
        directions = camera @ self.R  # Rᵀ applied to each row
        return directions / np.linalg.norm(directions, axis=-1, keepdims=True)

    def rays(self) -> tuple[np.ndarray, np.ndarray]:
        """Ray origins and unit directions through every pixel centre (i + ½, j + ½).

        Returns
        -------
        origins : (H, W, 3) float64
            The camera centre, repeated.
        directions : (H, W, 3) float64
            Unit world directions, the lens distortion undone.
        """
        u, v = np.meshgrid(np.arange(self.width) + 0.5, np.arange(self.height) + 0.5)
        directions = self.pixel_rays(np.stack([u, v], axis=-1))
        origins = np.broadcast_to(self.center, directions.shape).copy()
        return origins, directions

    def __repr__(self):
        distortion = "".join(f", {name}={getattr(self, name)!r}" for name in _DISTORTION
                             if getattr(self, name) != 0)
        return (f"PinholeCamera(model={self.model!r}, width={self.width}, height={self.height}, "
                f"fx={self.fx!r}, fy={self.fy!r}, cx={self.cx!r}, cy={self.cy!r}{distortion}, "
                f"center={np.round(self.center, 6).tolist()})")
