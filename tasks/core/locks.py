"""One build of a show at a time: a lock file under the data root + a Prefect concurrency limit.

Two builds of the same show would run the same stages on the same partitions at once: the
tables stay consistent (every write is one Delta commit), but the work is done twice and the
two runs' cache records race. So `build-dataset` holds the show's build slot for its whole run:

- a **lock file** `<data root>/locks/build-<show>.lock` (`fcntl.flock`, released by the kernel
  when the process dies, so a killed build never leaves a stale lock): serialises every build
  on one machine, also `gesturebot build` runs that each start their own ephemeral Prefect API;
- a **Prefect global concurrency limit** `build-dataset-<show>` of 1 slot: serialises builds
  that share a Prefect server (deployment runs on several workers and machines, S3 data roots,
  where no lock file is taken). Its lease (60 s, renewed while the build runs) expires if the
  holder dies.

The second build waits (logging who holds the slot) up to `wait_s`, then refuses with
`ShowBusy` naming the holder.
"""

from __future__ import annotations

import datetime as dt
import errno
import fcntl
import json
import logging
import os
import socket
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path

from storage_schemas import layout
from storage_schemas.core.errors import GesturebotError
from storage_schemas.core.settings import Settings

log = logging.getLogger(__name__)

POLL_S = 0.5
LEASE_S = 60.0


class ShowBusy(GesturebotError):
    """Another build of the same show holds its build slot."""


def concurrency_limit_name(show: str) -> str:
    return f"build-dataset-{layout.validate_id(show, 'show')}"


def lock_path(settings: Settings, show: str) -> Path:
    return settings.local_path(layout.LOCKS_DIR,
                               f"build-{layout.validate_id(show, 'show')}.lock")


def _holder(path: Path) -> str:
    try:
        info = json.loads(path.read_text() or "{}")
    except (OSError, ValueError):
        return "another process"
    return (f"pid {info.get('pid')} on {info.get('host')} since {info.get('since')}"
            if info else "another process")


@contextmanager
def _file_lock(settings: Settings, show: str, wait_s: float | None,
               logger: logging.Logger | logging.LoggerAdapter) -> Iterator[None]:
    path = lock_path(settings, show)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle = path.open("a+")
    try:
        deadline = None if wait_s is None else time.monotonic() + wait_s
        told = False
        while True:
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except OSError as exc:
                if exc.errno not in (errno.EAGAIN, errno.EACCES):
                    raise
            holder = _holder(path)
            if deadline is not None and time.monotonic() >= deadline:
                raise ShowBusy(
                    f"show {show}: another build holds {path} ({holder}); waited {wait_s:.0f} s."
                    " Wait for it to finish (its work is cached for this one) or rerun later")
            if not told:
                logger.warning("show %s: another build is running (%s); waiting for it", show,
                               holder)
                told = True
            time.sleep(POLL_S)
        handle.seek(0)
        handle.truncate()
        handle.write(json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                                 "since": dt.datetime.now(dt.UTC).isoformat(timespec="seconds")}))
        handle.flush()
        try:
            yield
        finally:
            handle.seek(0)
            handle.truncate()
            handle.flush()
            fcntl.flock(handle, fcntl.LOCK_UN)
    finally:
        handle.close()


@contextmanager
def _prefect_slot(show: str, wait_s: float | None,
                  logger: logging.Logger | logging.LoggerAdapter) -> Iterator[None]:
    from prefect import get_client
    from prefect.concurrency.sync import concurrency
    from prefect.exceptions import ObjectAlreadyExists

    name = concurrency_limit_name(show)
    # suppress: another build may have created the limit a moment ago
    with get_client(sync_client=True) as client, suppress(ObjectAlreadyExists):
        client.upsert_global_concurrency_limit_by_name(name, limit=1)
    # A 60 s lease, renewed while the build runs: a build whose process died frees the
    # slot within a minute.
    slot = concurrency(name, occupy=1, timeout_seconds=wait_s, strict=True,
                       lease_duration=LEASE_S)
    try:
        slot.__enter__()
    except TimeoutError:
        raise ShowBusy(
            f"show {show}: another build holds the Prefect concurrency limit {name!r}; waited "
            f"{wait_s:.0f} s. Wait for it to finish or rerun later") from None
    try:
        yield
    except BaseException:
        # The build failed or was interrupted (Ctrl-C stops the API server too): a slot that
        # cannot be released now expires with its lease; the build's own error is the one
        # to report, not the release's.
        try:
            slot.__exit__(*sys.exc_info())
        except Exception as error:  # noqa: BLE001 - any release failure, see above
            logger.debug("show %s: build slot %s not released (%s); its lease expires in %.0f s",
                         show, name, error, LEASE_S)
        raise
    else:
        slot.__exit__(None, None, None)


@contextmanager
def show_build_slot(settings: Settings, show: str, wait_s: float | None = 3600.0,
                    logger: logging.Logger | logging.LoggerAdapter | None = None
                    ) -> Iterator[None]:
    """Hold the show's build slot (module docstring) for the duration of the block."""
    logger = logger or log
    if settings.local_root is not None:
        with _file_lock(settings, show, wait_s, logger), _prefect_slot(show, wait_s, logger):
            yield
    else:
        with _prefect_slot(show, wait_s, logger):
            yield
