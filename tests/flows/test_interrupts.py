"""Ctrl-C and kill -9 of a real `gesturebot build` (README "Reliability", interrupts).

Before: Ctrl-C during a build took minutes (the running tasks were waited for) and printed
`Error logging to API ... Connection refused` tracebacks (the temporary Prefect API got the
Ctrl-C first); after kill -9 the temporary API server was left running, adopted by init, and
so were the pose stage's worker processes, multiprocessing's forkserver and resource tracker.
"""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time
from contextlib import suppress
from pathlib import Path

import psutil
import pytest

from tests.flows.conftest import tiny_manifest
from tests.helpers import REPO_ROOT

pytestmark = pytest.mark.slow
START_LIMIT_S = 300.0  # the temporary API and the first render, on a loaded 2-core box
POSE_LIMIT_S = 900.0  # ... then speech, speakers and the pose stage's first frames
# Two pose workers and several frame ranges per clip: the pose stage runs in a worker pool.
POSE_IN_WORKERS = ("--set", "pose.workers=2", "--set", "pose.chunk_s=2.0")


def _build(tmp_path: Path, *options: str) -> subprocess.Popen:
    manifest = tiny_manifest(tmp_path / "tiny.toml", episodes=1)
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_API")}
    env.update(GESTUREBOT_DATA=str(tmp_path / "data"), PREFECT_HOME=str(tmp_path / "prefect"),
               PREFECT_LOGGING_LEVEL="INFO")
    # Its own session, as a command typed at a terminal is its own process group.
    return subprocess.Popen([sys.executable, "-m", "flows.cli", "build", str(manifest), *options],
                            cwd=REPO_ROOT, env=env, start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _api_server(cli: psutil.Process) -> psutil.Process | None:
    for child in cli.children(recursive=True):
        try:
            if "prefect.server.api.server:create_app" in " ".join(child.cmdline()):
                return child
        except psutil.Error:
            continue
    return None


def _wait_until_running(process: subprocess.Popen, tmp_path: Path) -> psutil.Process:
    """The build is under way: the API answers and the Synth Show stage has started."""
    cli = psutil.Process(process.pid)
    deadline = time.monotonic() + START_LIMIT_S
    while time.monotonic() < deadline:
        assert process.poll() is None, process.communicate()
        server = _api_server(cli)
        if server is not None and (tmp_path / "data" / "synth").exists():
            time.sleep(3.0)
            return server
        time.sleep(0.5)
    process.kill()
    raise AssertionError("the build never started")


def _pose_worker(cli: psutil.Process) -> psutil.Process | None:
    """A worker process of the CLI's pool (a forkserver's child) decoding the episode's video:
    the pose stage is estimating frames."""
    for child in cli.children(recursive=True):
        try:
            if "forkserver" in " ".join(child.parent().cmdline()) and any(
                    f.path.endswith(".mp4") for f in child.open_files()):
                return child
        except psutil.Error:
            continue
    return None


def _wait_for_pose(process: subprocess.Popen) -> list[psutil.Process]:
    """Every process the build runs once the pose stage is under way (its workers included)."""
    cli = psutil.Process(process.pid)
    deadline = time.monotonic() + POSE_LIMIT_S
    while time.monotonic() < deadline:
        assert process.poll() is None, process.communicate()[1][-3000:]
        if _pose_worker(cli) is not None and _api_server(cli) is not None:
            return cli.children(recursive=True)
        time.sleep(0.5)
    process.kill()
    raise AssertionError("the pose stage never started")


def _still_running(processes: list[psutil.Process], within_s: float) -> list[str]:
    deadline = time.monotonic() + within_s
    while True:
        alive = []
        for proc in processes:
            try:
                if proc.is_running() and proc.status() != psutil.STATUS_ZOMBIE:
                    alive.append(f"{proc.pid} {' '.join(proc.cmdline())[:120]}")
            except psutil.Error:
                continue
        if not alive or time.monotonic() > deadline:
            return alive
        time.sleep(0.2)


def _session_processes(sid: int) -> list[psutil.Process]:
    alive = []
    for proc in psutil.process_iter():
        try:
            if os.getsid(proc.pid) == sid:
                alive.append(proc)
        except (ProcessLookupError, PermissionError, psutil.Error):
            continue
    return alive


def test_ctrl_c_stops_a_build_within_seconds_cleanly(tmp_path: Path) -> None:
    process = _build(tmp_path)
    try:
        _wait_until_running(process, tmp_path)
        interrupted = time.monotonic()
        # Ctrl-C to the command (as `kill -INT`, a supervisor or `timeout` send it). A terminal
        # sends it to the whole process group, the command's workers included.
        os.kill(process.pid, signal.SIGINT)
        _, stderr = process.communicate(timeout=60)
        took = time.monotonic() - interrupted
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
    assert process.returncode == 130, stderr[-3000:]
    assert took < 10.0, (took, stderr[-3000:])
    assert "Traceback" not in stderr and "Error logging to API" not in stderr, stderr[-3000:]
    assert "interrupted" in stderr
    deadline = time.monotonic() + 10.0
    while _session_processes(process.pid) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert _session_processes(process.pid) == []
    # the run is recorded as cancelled, with why, in the API's database
    db = tmp_path / "prefect" / "prefect.db"
    states = [row[0] for row in sqlite3.connect(db).execute(
        "select state_type from flow_run")]
    assert states == ["CANCELLED"], states


def test_the_api_server_dies_with_a_killed_build(tmp_path: Path) -> None:
    process = _build(tmp_path)
    try:
        server = _wait_until_running(process, tmp_path)
        os.kill(process.pid, signal.SIGKILL)
        process.wait(timeout=30)
        server.wait(timeout=15)  # raises psutil.TimeoutExpired if it outlives the CLI
        assert not server.is_running()
    finally:
        for proc in _session_processes(process.pid):
            proc.kill()


def test_kill_9_during_pose_leaves_no_process_behind(tmp_path: Path) -> None:
    process = _build(tmp_path, *POSE_IN_WORKERS)
    children: list[psutil.Process] = []
    try:
        children = _wait_for_pose(process)
        os.kill(process.pid, signal.SIGKILL)
        process.communicate(timeout=30)
        # pose workers, the forkserver, the resource tracker and the API server all end
        assert _still_running(children, within_s=20.0) == []
    finally:
        for proc in [*children, *_session_processes(process.pid)]:
            with suppress(psutil.Error):
                proc.kill()


def test_ctrl_c_during_pose_stops_within_seconds_cleanly(tmp_path: Path) -> None:
    process = _build(tmp_path, *POSE_IN_WORKERS)
    children: list[psutil.Process] = []
    try:
        children = _wait_for_pose(process)
        interrupted = time.monotonic()
        os.kill(process.pid, signal.SIGINT)
        _, stderr = process.communicate(timeout=60)
        took = time.monotonic() - interrupted
        assert process.returncode == 130, stderr[-3000:]
        assert took < 10.0, (took, stderr[-3000:])
        assert "Traceback" not in stderr and "Error logging to API" not in stderr, stderr[-3000:]
        assert _still_running(children, within_s=10.0) == []
    finally:
        if process.poll() is None:
            process.kill()
        for proc in [*children, *_session_processes(process.pid)]:
            with suppress(psutil.Error):
                proc.kill()
