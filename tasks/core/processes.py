"""Child processes that never outlive the process that started them.

Linux's parent-death signal (`prctl(PR_SET_PDEATHSIG)`, prctl(2)) is delivered to a child when
the thread that created it exits, including after `kill -9` of the parent, which no cleanup
handler survives. `die_with_parent` sets it; use it as a `preexec_fn` of a `subprocess.Popen`
started from the main thread, or as the initializer of a worker process. On other systems it
does nothing.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
from collections.abc import Callable

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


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
