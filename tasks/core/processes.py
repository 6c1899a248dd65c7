"""Child processes that never outlive the process that started them.

Linux's parent-death signal (`prctl(PR_SET_PDEATHSIG)`, prctl(2)) is delivered to a child when
the thread that created it exits, including after `kill -9` of the parent, which no cleanup
handler survives. `die_with_parent` sets it; use it as a `preexec_fn` of a `subprocess.Popen`
started from the main thread. On other systems it does nothing.

Worker pools need more: multiprocessing's forkserver (the start method of every pool here) is
the parent of the workers, not the process that owns the pool, and each worker holds the
forkserver's "alive" pipe and the resource tracker's pipe open. After `kill -9` of the owner the
workers therefore wait for work forever, the forkserver waits for them and the tracker for all
of them. `owned_pool` starts a pool whose workers end as soon as its owner ends
(`exit_with_owner`); the forkserver and the tracker then see their pipes close and end too.
"""

from __future__ import annotations

import ctypes
import os
import select
import signal
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from multiprocessing.context import BaseContext
from typing import Any

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
OWNER_GONE_EXIT = 128 + signal.SIGKILL  # a worker whose owner died ends as if killed with it
OWNER_POLL_S = 0.5  # where pidfd_open(2) is not available


def die_with_parent(sig: int = signal.SIGTERM, parent: int | None = None) -> None:
    """Ask the kernel to send `sig` to this process when its parent dies.

    `parent`: the pid the parent had when it started us; if we already have another parent
    (it died before this call), `sig` is sent at once.
    """
    if not sys.platform.startswith("linux"):
        return
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) != 0:
        raise OSError(ctypes.get_errno(), "prctl(PR_SET_PDEATHSIG) failed")
    if parent is not None and os.getppid() != parent:
        os.kill(os.getpid(), sig)


def dies_with_this_process(sig: int = signal.SIGTERM) -> Callable[[], None]:
    """A `preexec_fn` for `subprocess.Popen`: the child gets `sig` when this process dies."""
    parent = os.getpid()
    return lambda: die_with_parent(sig, parent)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def exit_with_owner(owner: int) -> None:
    """Worker-process initializer: end this process as soon as process `owner` ends.

    A daemon thread waits on a pidfd of `owner` (Linux >= 5.3; elsewhere it polls), so the
    worker ends even in the middle of a job and after `kill -9` of the owner. Ends at once if
    the owner is already gone.
    """
    pidfd: int | None = None
    try:
        pidfd = os.pidfd_open(owner)
    except ProcessLookupError:
        os._exit(OWNER_GONE_EXIT)
    except (AttributeError, OSError):  # not Linux, an old kernel, or a sandbox refusing it
        pidfd = None
    if pidfd is None and not _alive(owner):
        os._exit(OWNER_GONE_EXIT)

    def watch() -> None:
        if pidfd is not None:
            select.select([pidfd], [], [])  # readable when the process has ended
        else:
            while _alive(owner):
                time.sleep(OWNER_POLL_S)
        os._exit(OWNER_GONE_EXIT)

    threading.Thread(target=watch, name="exit-with-owner", daemon=True).start()


def owned_pool(workers: int, context: BaseContext, **kwargs: Any) -> ProcessPoolExecutor:
    """A process pool (`ProcessPoolExecutor` arguments in `kwargs`) whose workers end when
    this process ends, however it ends (`exit_with_owner`)."""
    return ProcessPoolExecutor(workers, mp_context=context, initializer=exit_with_owner,
                               initargs=(os.getpid(),), **kwargs)
