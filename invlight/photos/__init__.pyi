"""The public names of ``invlight.photos``: the package's one export list.

At run time ``lazy_loader.attach_stub`` (``__init__.py``) reads the imports below and makes each
name an attribute loaded from its module on first use; ``__all__`` and ``dir()`` are these names.
A new public name is one line here.
"""

from ._alternation import (
    estimate_albedo as estimate_albedo,
)
from ._result import (
    AlbedoResult as AlbedoResult,
)
from .joint import (
    JointFit as JointFit,
    Reflectance as Reflectance,
)
from ._settings import (
    AlbedoSettings as AlbedoSettings,
    HighlightSettings as HighlightSettings,
    SpecularSettings as SpecularSettings,
    METHODS as METHODS,
    LOBES as LOBES,
    HIGHLIGHTS as HIGHLIGHTS,
    SEGMENTATIONS as SEGMENTATIONS,
)
