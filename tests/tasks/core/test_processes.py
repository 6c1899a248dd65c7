"""Worker processes never outlive the process that owns their pool (README "Reliability").

A real owner process, a real forkserver pool, `kill -9` of the owner: before, its workers (busy
or idle), the forkserver and multiprocessing's resource tracker all stayed alive, adopted by
init; with `owned_pool` every one of them ends within seconds.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from contextlib import suppress

import psutil
import pytest

from tests.helpers import REPO_ROOT

OWNER = """
import json, multiprocessing, multiprocessing.forkserver, multiprocessing.resource_tracker
import sys, time
from concurrent.futures import ProcessPoolExecutor
from tasks.core.processes import owned_pool

context = multiprocessing.get_context("forkserver")
if sys.argv[1] == "owned":
    pool = owned_pool(2, context)
else:
    pool = ProcessPoolExecutor(2, mp_context=context)
busy = pool.submit(time.sleep, 600)  # one worker in the middle of a job,
pool.submit(time.sleep, 0).result()  # one idle (each submit starts a worker until there are 2)
print(json.dumps({
    "workers": list(pool._processes),
    "forkserver": multiprocessing.forkserver._forkserver._forkserver_pid,
    "tracker": multiprocessing.resource_tracker._resource_tracker._pid,
}), flush=True)
time.sleep(600)
"""


def _alive(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def _kill_owner(kind: str) -> dict[str, list[int]]:
    owner = subprocess.Popen([sys.executable, "-c", OWNER, kind], cwd=REPO_ROOT,
                             stdout=subprocess.PIPE, text=True)
    try:
        started = json.loads(owner.stdout.readline())
    finally:
        os.kill(owner.pid, signal.SIGKILL)
        owner.wait()
    return {"workers": started["workers"], "forkserver": [started["forkserver"]],
            "tracker": [started["tracker"]]}


def _survivors(pids: dict[str, list[int]], within_s: float) -> dict[str, list[int]]:
    deadline = time.monotonic() + within_s
    while True:
        alive = {k: [p for p in v if _alive(p)] for k, v in pids.items()}
        if not any(alive.values()) or time.monotonic() > deadline:
            return {k: v for k, v in alive.items() if v}
        time.sleep(0.1)


def test_workers_forkserver_and_tracker_end_after_kill_9_of_the_owner() -> None:
    pids = _kill_owner("owned")
    assert len(pids["workers"]) == 2
    assert _survivors(pids, within_s=15.0) == {}


def test_a_plain_pool_leaves_its_processes_behind() -> None:
    """The "before" of the README row: the mechanism `owned_pool` exists for."""
    pids = _kill_owner("plain")
    try:
        left = _survivors(pids, within_s=2.0)
        assert set(left) == {"workers", "forkserver", "tracker"}, left
    finally:
        for pid in [p for v in pids.values() for p in v]:
            with suppress(psutil.Error):
                psutil.Process(pid).kill()
    assert _survivors(pids, within_s=10.0) == {}


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="pidfd and prctl are Linux")
def test_a_worker_whose_owner_is_already_gone_ends_at_once() -> None:
    from tasks.core.processes import OWNER_GONE_EXIT

    code = ("import os, sys\nfrom tasks.core.processes import exit_with_owner\n"
            "exit_with_owner(int(sys.argv[1]))\nprint('still here')\n")
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    done = subprocess.run([sys.executable, "-c", code, str(gone.pid)], cwd=REPO_ROOT,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == OWNER_GONE_EXIT and "still here" not in done.stdout


def test_every_worker_pool_of_the_project_is_an_owned_pool() -> None:
    """docs/architecture.md house rule 17: a plain pool anywhere would bring the orphans back."""
    plain = []
    for package in ("tasks", "flows", "storage_schemas", "models"):
        for path in sorted((REPO_ROOT / package).rglob("*.py")):
            if path.name == "processes.py" and path.parent.name == "core":
                continue
            for number, line in enumerate(path.read_text().splitlines(), 1):
                if "ProcessPoolExecutor(" in line or "multiprocessing.Pool(" in line:
                    plain.append(f"{path.relative_to(REPO_ROOT)}:{number}: {line.strip()}")
    assert plain == [], "use tasks.core.processes.owned_pool:\n" + "\n".join(plain)
