"""Real photographs: what the known-albedo fit of :mod:`invlight.fit` needs estimated first.

- :func:`estimate_albedo`: N ≥ 2 photos of one view under different lights share one unknown
  albedo map; each photo gets its own lighting (an alternation of :func:`invlight.fit.fit_lighting`
  per photo and a closed-form albedo, with regions, a smooth-factor gauge and, for one
  directional light per photo, the specular highlights' correction);
- :class:`AlbedoSettings`: every tunable of it, documented with its default (the highlight cue's
  in the nested :class:`HighlightSettings`);
- :class:`AlbedoResult`: the albedo map and the per-photo lighting.

Its steps are public modules, usable on their own: :mod:`~invlight.photos.steps` (the
alternation's two blocks), :mod:`~invlight.photos.regions` (albedo regions),
:mod:`~invlight.photos.albedo_map` (the robust per-pixel map),
:mod:`~invlight.photos.highlights` (the specular-highlight cue) and
:mod:`~invlight.photos.joint` (the joint estimator of lights, albedo and a specular lobe, the
default for one directional light per photo).

Above :mod:`invlight.fit` in the layers (docs/architecture.md): it calls the fit's public API and
nothing calls back into it. The design notes and the measurements behind the defaults:
docs/design/photos.md.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)
