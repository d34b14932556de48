"""The public names of ``invlight.batch``: the package's one export list.

At run time ``lazy_loader.attach_stub`` (``__init__.py``) reads the imports below and makes each
name an attribute loaded from its module on first use; ``__all__`` and ``dir()`` are these names.
Type checkers and the API reference read the file as the package's stub (``X as X``: a
re-export). A new public name is one line here.
"""

# running a batch: the cluster, resuming, collecting the records
from ._run import (
    fit_batch as fit_batch,
    prefilter_batch as prefilter_batch,
    prefilter_items as prefilter_items,
    run_batch as run_batch,
    completed_batches as completed_batches,
    BatchResult as BatchResult,
    BatchTimings as BatchTimings,
    dask_client as dask_client,
    default_workers as default_workers,
    pin_workers_to_cores as pin_workers_to_cores,
    items_per_task as items_per_task,
    task_sizes as task_sizes,
    CONNECT_TIMEOUT as CONNECT_TIMEOUT,
)
# manifests: rows → items
from ._manifest import (
    read_manifest as read_manifest,
    manifest_items as manifest_items,
    FitItem as FitItem,
    FIT_OPTIONS as FIT_OPTIONS,
    CAPTURE_OPTIONS as CAPTURE_OPTIONS,
    NOT_PER_ROW as NOT_PER_ROW,
)
# what a worker runs for one item
from ._items import (
    fit_item as fit_item,
    prefilter_item as prefilter_item,
    PrefilterItem as PrefilterItem,
    compilation_count as compilation_count,
    task_normal_map as task_normal_map,
    RECORD_FIELDS as RECORD_FIELDS,
    STATUSES as STATUSES,
)
# one Dask task: its items, their fits stacked
from ._tasks import (
    run_items as run_items,
    STACK_SIZE as STACK_SIZE,
)
# the summary table
from ._summary import (
    summary_table as summary_table,
    write_summary as write_summary,
    coefficient_columns as coefficient_columns,
    SUMMARY_FILES as SUMMARY_FILES,
)
