"""The public names of ``invlight.fit``: the package's one export list.

At run time ``lazy_loader.attach_stub`` (``__init__.py``) reads the imports below and makes each
name an attribute loaded from its module on first use; ``__all__`` and ``dir()`` are these names.
A new public name is one line here.
"""

from ._api import (
    fit_lighting as fit_lighting,
    fit_program as fit_program,
)
from ._stream import (
    fit_stream as fit_stream,
)
from ._inputs import (
    check_fit_inputs as check_fit_inputs,
    used_pixels as used_pixels,
)
from ._parametric import (
    eroded_mask as eroded_mask,
)
from ._options import (
    LeastSquares as LeastSquares,
    Huber as Huber,
    Cauchy as Cauchy,
    RobustLoss as RobustLoss,
    LOSS_TYPES as LOSS_TYPES,
    check_group as check_group,
    loss_named as loss_named,
    Ridge as Ridge,
    NonNegative as NonNegative,
    Albedo as Albedo,
    Selection as Selection,
    Solver as Solver,
)
from ._vocabulary import (
    FitThresholds as FitThresholds,
    COEFFICIENT_NAMES as COEFFICIENT_NAMES,
    FLOAT_COUNT_PIXELS as FLOAT_COUNT_PIXELS,
    AMBIENT_MODELS as AMBIENT_MODELS,
    EXPOSURES as EXPOSURES,
    FALLBACKS as FALLBACKS,
    METHODS as METHODS,
    MODELS as MODELS,
    REFINE_CONDITION as REFINE_CONDITION,
    REFINEMENT_STEPS as REFINEMENT_STEPS,
    ROBUST_LOSSES as ROBUST_LOSSES,
    SANDWICH_PIXELS as SANDWICH_PIXELS,
    SANDWICH_RUN as SANDWICH_RUN,
    SUM_BLOCK as SUM_BLOCK,
    SUM_CHUNK as SUM_CHUNK,
    SUMMED_PIXELS as SUMMED_PIXELS,
    WEAK_VARIANCE_INFLATION as WEAK_VARIANCE_INFLATION,
)
from ._result import (
    FitResult as FitResult,
    FitStatus as FitStatus,
)
from ._report import (
    Hints as Hints,
    format_report as format_report,
    format_lights as format_lights,
)
from ._design import (
    GRID_SIZE as GRID_SIZE,
    sphere_grid as sphere_grid,
)
from ._prior import (
    NONNEGATIVE_WEIGHT as NONNEGATIVE_WEIGHT,
)
from ._robust import (
    CAUCHY_TUNING as CAUCHY_TUNING,
    HUBER_TUNING as HUBER_TUNING,
    MAD_TO_SIGMA as MAD_TO_SIGMA,
    robust_weights as robust_weights,
)
from ._linalg import (
    stationary as stationary,
)
# a direction moved by two tangent-plane angles (the directional fit's parametrisation; the
# joint real-photo estimator's too)
from ._directional_model import (
    directions_of as directions_of,
    tangent_basis as tangent_basis,
)
# the directional fit's lowered programs kept on disk within the command line's cache
from .programs import (
    program_cache as program_cache,
)
# the directional model's cast-shadow loop: one re-cast of each light's visibility and its band
from ._visibility import (
    cone_directions as cone_directions,
    visibility_and_band as visibility_and_band,
)
