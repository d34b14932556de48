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


def _integer(name, value, low, high=None):
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low \
            or (high is not None and value > high):
        bound = f"from {low} to {high}" if high is not None else f">= {low}"
        raise InvlightError(f"AlbedoSettings({name}=...) must be an integer {bound}; got {value!r}")
    return int(value)


def _number(name, value, low, high, *, high_open=True):
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not np.isfinite(value) or value < low \
            or (value >= high if high_open else value > high):
        raise InvlightError(f"AlbedoSettings({name}=...) must be a number in [{low}, {high}{')' if high_open else ']'}; "
                            f"got {value!r}")
    return float(value)


@dataclasses.dataclass(frozen=True)
class AlbedoSettings:
    """How :func:`invlight.photos.estimate_albedo` estimates a shared albedo (every field has a default).

    Attributes
    ----------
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
    """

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

    def __post_init__(self):
        put = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731 (frozen)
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
        if self.view is not None:
            try:
                vector = np.asarray(self.view, np.float64)
            except (TypeError, ValueError):
                vector = np.zeros(0)
            if vector.shape != (3,) or not np.all(np.isfinite(vector)) or np.linalg.norm(vector) == 0:
                raise InvlightError("AlbedoSettings(view=...) must be a non-zero direction (x, y, z) in the normals' "
                                    f"frame, from the surface towards the camera; got {self.view!r}")
            put("view", tuple(float(v) for v in vector / np.linalg.norm(vector)))

    @property
    def view_vector(self):
        """The view as a (3,) float64 array, or None."""
        return None if self.view is None else np.asarray(self.view, np.float64)
