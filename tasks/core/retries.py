"""Which failures a stage task retries: transient ones only (network, I/O, a dead worker).

Every stage task passes `retry_condition_fn=transient_only` beside its `retries`: Prefect then
retries a run only when its exception may go away by itself. A deterministic error (the
project's `InputError`, `ConfigError`, `SchemaError`, `InvariantError`, a bug's `ValueError`)
fails the task at once, instead of costing the retry delays and ending the same way.
"""

from __future__ import annotations

from concurrent.futures.process import BrokenProcessPool
from typing import Any

from storage_schemas.core.errors import GesturebotError, StorageError

# OSErrors that a retry does not cure: the path is wrong, not the moment.
_PERMANENT_OS_ERRORS = (FileNotFoundError, IsADirectoryError, NotADirectoryError,
                        PermissionError, FileExistsError)

# Exception class names of transient failures in libraries we do not import here
# (distributed's KilledWorker: a Dask worker died under the task).
_TRANSIENT_NAMES = frozenset({"KilledWorker", "CommClosedError"})


def is_transient(exc: BaseException) -> bool:
    """True for a failure worth retrying: network, I/O, a lost commit race, a dead worker."""
    if getattr(exc, "transient", None) is not None:  # an error that knows (e.g. a download)
        return bool(exc.transient)
    if isinstance(exc, StorageError):  # a commit that lost to other writers, a store hiccup
        return True
    if isinstance(exc, GesturebotError):
        return False
    if isinstance(exc, BrokenProcessPool | ConnectionError | TimeoutError):
        return True
    if isinstance(exc, OSError):
        return not isinstance(exc, _PERMANENT_OS_ERRORS)
    return type(exc).__name__ in _TRANSIENT_NAMES


def transient_only(task: Any, task_run: Any, state: Any) -> bool:
    """Prefect `retry_condition_fn`: retry the run only if it failed transiently."""
    try:
        state.result()
    except BaseException as exc:  # noqa: BLE001 - classified, not swallowed
        return is_transient(exc)
    return False
