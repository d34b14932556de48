"""The public names of ``invlight.cli``: the package's one export list.

At run time ``lazy_loader.attach_stub`` (``__init__.py``) reads the imports below and makes each
name an attribute loaded from its module on first use; ``__all__`` and ``dir()`` are these names.
Type checkers and the API reference read the file as the package's stub (``X as X``: a
re-export). A new public name is one line here.
"""

# the typer app, its entry point, and the decorator that turns bad input into one line and exit code 1
from ._common import (
    app as app,
    main as main,
    run_command as run_command,
    usage_name as usage_name,
    CACHE_OPTIONS as CACHE_OPTIONS,
    compilation_cache_folder as compilation_cache_folder,
    enable_compilation_cache as enable_compilation_cache,
)
# the memory budget above which a plain `invlight fit` streams by itself
from ._memory import (
    MemorySettings as MemorySettings,
    MEMORY_BUDGET_VARIABLE as MEMORY_BUDGET_VARIABLE,
    parse_size as parse_size,
    available_memory as available_memory,
)
# the progress of a long computation on stderr, on a terminal or not
from ._progress import (
    ProgressReport as ProgressReport,
    ProgressSettings as ProgressSettings,
)
