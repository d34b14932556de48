"""The public names of ``invlight.refine``: the package's one export list.

At run time ``lazy_loader.attach_stub`` (``__init__.py``) reads the imports below and makes each
name an attribute loaded from its module on first use; ``__all__`` and ``dir()`` are these names.
A new public name is one line here.
"""

from ._refine import (
    refine_depth as refine_depth,
    levenberg_marquardt_step as levenberg_marquardt_step,
    refine_problem as refine_problem,
    RefineProblem as RefineProblem,
    RefineResult as RefineResult,
)
from ._settings import (
    RefineSettings as RefineSettings,
    METHODS as METHODS,
    LOSSES as LOSSES,
    SOLVERS as SOLVERS,
)
from ._views import (
    depth_view as depth_view,
    DepthView as DepthView,
)
