"""The public names of ``invlight.lights``: the package's one export list.

At run time ``lazy_loader.attach_stub`` (``__init__.py``) reads the imports below and makes each
name an attribute loaded from its module on first use; ``__all__`` and ``dir()`` are these names.
A new public name is one line here.
"""

from ._model import (
    LightModel as LightModel,
    first_order_columns as first_order_columns,
    first_order_fit as first_order_fit,
    numpy64 as numpy64,
)
from ._sh import (
    SH as SH,
)
from ._directional import (
    Directional as Directional,
    AMBIENT_MODELS as AMBIENT_MODELS,
    AMBIENT_TERMS as AMBIENT_TERMS,
    LUMINANCE as LUMINANCE,
    attached_cosines as attached_cosines,
    ambient_columns as ambient_columns,
)
from ._ggx import (
    GGX as GGX,
    GRAZING_COSINE as GRAZING_COSINE,
    diffuse_of_cosines as diffuse_of_cosines,
    ggx_distribution as ggx_distribution,
    lobe_of_cosines as lobe_of_cosines,
    smith_masking as smith_masking,
    specular_lobe as specular_lobe,
)
