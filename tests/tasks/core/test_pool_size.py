"""A stage's process pool: this host's cores shared by the Dask task slots on it.

The rule itself on the scheduler's worker records, then on a real Dask cluster of 1 and 2
workers on this machine (a task asks from inside its worker) and outside Dask.
"""

from __future__ import annotations

import pytest

from tasks.core.pool_size import (
    MAX_PROCESSES,
    dask_slots_here,
    host_cores,
    pool_size,
    share_of_cores,
    slots_on_host,
)

WORKERS = [{"host": "10.0.0.1", "nthreads": 1}, {"host": "10.0.0.1", "nthreads": 1},
           {"host": "10.0.0.2", "nthreads": 4}]


def test_slots_are_counted_per_host() -> None:
    assert slots_on_host("10.0.0.1", WORKERS) == 2
    assert slots_on_host("10.0.0.2", WORKERS) == 4
    assert slots_on_host("10.0.0.3", WORKERS) == 1  # unknown host: at least this task


@pytest.mark.parametrize(("cores", "slots", "expected"), [
    (2, 1, 2), (2, 2, 1), (2, 3, 1), (16, 2, 8), (16, 4, 4), (7, 2, 3), (64, 1, MAX_PROCESSES)])
def test_each_task_gets_its_share_of_the_cores(cores: int, slots: int, expected: int) -> None:
    assert share_of_cores(cores, slots) == expected


def test_a_setting_overrides_the_rule() -> None:
    assert pool_size(3) == 3
    assert pool_size(1) == 1


def test_outside_dask_a_pool_gets_every_core() -> None:
    assert dask_slots_here() is None
    assert pool_size() == min(MAX_PROCESSES, host_cores())


@pytest.mark.parametrize("workers", [1, 2])
def test_on_a_dask_cluster_the_workers_of_one_host_share_its_cores(workers: int) -> None:
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                      host="127.0.0.1", dashboard_address=None) as cluster, \
            Client(cluster) as client:
        sizes = client.gather([client.submit(pool_size, pure=False, workers=[w])
                               for w in client.scheduler_info()["workers"]])
        slots = client.submit(dask_slots_here, pure=False).result()
        overridden = client.submit(pool_size, 5, pure=False).result()
    assert slots == workers
    assert sizes == [share_of_cores(host_cores(), workers)] * workers
    assert overridden == 5
