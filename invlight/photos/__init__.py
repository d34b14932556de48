"""Real photographs: what the known-albedo fit of :mod:`invlight.fit` needs estimated first.

- :func:`estimate_albedo`: N ≥ 2 photos of one view under different lights share one unknown
  albedo map; each photo gets its own lighting (an alternation of :func:`invlight.fit.fit_lighting`
  per photo and a closed-form albedo, with regions, a smooth-factor gauge and, for one
  directional light per photo, the specular highlights' correction);
- :class:`AlbedoSettings`: every tunable of it, documented with its default;
- :class:`AlbedoResult`: the albedo map and the per-photo lighting.

Above :mod:`invlight.fit` in the layers (docs/architecture.md): it calls the fit's public API and
nothing calls back into it. The design notes and the measurements behind the defaults:
docs/design/photos.md.
"""

from __future__ import annotations

import lazy_loader

#: The public surface, one name per line with the module that defines it: ``__all__``, ``dir()``
#: and the (lazy, PEP 562) attributes all come from this one table.
EXPORTS = {
    "estimate_albedo": "_alternation",
    "AlbedoResult": "_alternation",
    "AlbedoSettings": "_settings",
    "HIGHLIGHTS": "_settings",
    "SEGMENTATIONS": "_settings",
}

__getattr__, __dir__, __all__ = lazy_loader.attach(
    __name__, submod_attrs={module: [n for n, m in EXPORTS.items() if m == module] for module in set(EXPORTS.values())})
