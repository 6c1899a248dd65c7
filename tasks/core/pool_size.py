"""How many processes one stage's pool may start: this host's cores shared by its task slots.

A stage that runs its own process pool (pose estimation, the Synth Show's renderer) keeps about
one core busy per process. On the thread runner one build owns the machine, so a pool gets every
core. On Dask several workers may share one host, each running tasks at the same time; a pool of
every core in each of them would put (workers x cores) processes on the cores and run slower
than one worker (measured: 2 workers at 0.77x the speed of 1 on a 2-core machine). So on a Dask
worker a pool gets the host's cores divided by the task slots (`nthreads`, summed over the Dask
workers the scheduler knows on that host), at least 1. A setting > 0 overrides the rule.

`distributed` is looked up only when it is already imported (a Dask worker has it): the thread
runner does not pay for importing it.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable, Mapping
from typing import Any

AUTOMATIC = 0  # a pool-size setting of 0: the rule of this module
MAX_PROCESSES = 8  # past 8 the per-process memory (~0.5 GB for a landmarker) buys little


def host_cores() -> int:
    """The cores this process may run on (its CPU affinity: a container's or taskset's limit)."""
    try:
        return len(os.sched_getaffinity(0)) or 1
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def slots_on_host(host: str, workers: Iterable[Mapping[str, Any]]) -> int:
    """The task slots (threads) of the Dask workers on `host`, from the scheduler's worker
    records (`Client.scheduler_info()["workers"].values()`: `host`, `nthreads`); at least 1."""
    return max(1, sum(int(w.get("nthreads") or 1) for w in workers if w.get("host") == host))


def share_of_cores(cores: int, slots: int, cap: int = MAX_PROCESSES) -> int:
    """Processes for one task when `slots` tasks share `cores` cores: cores // slots, in
    [1, cap]."""
    return max(1, min(cap, cores // max(1, slots)))


def dask_slots_here() -> int | None:
    """The task slots of the Dask workers on this process's host, None when this process is
    not a Dask worker (or the scheduler cannot be asked)."""
    if "distributed" not in sys.modules:
        return None
    from distributed import get_client, get_worker
    from distributed.comm import get_address_host

    try:
        worker = get_worker()
    except ValueError:  # distributed is imported, but this is no worker (a client, a test)
        return None
    try:
        info = get_client().scheduler_info(n_workers=-1)
    except (OSError, TimeoutError, ValueError):
        return None
    return slots_on_host(get_address_host(worker.address), info.get("workers", {}).values())


def pool_size(setting: int = AUTOMATIC, cap: int = MAX_PROCESSES) -> int:
    """The processes of one stage's pool: `setting` when > 0, else this host's cores shared by
    the Dask task slots on it (all of them, up to `cap`, outside Dask)."""
    if setting > 0:
        return setting
    slots = dask_slots_here()
    return share_of_cores(host_cores(), slots or 1, cap)
