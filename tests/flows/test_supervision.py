"""The CLI's own temporary Prefect API (flows/supervision.py) on a loaded or hostile box.

Real uvicorn + Prefect server processes on 127.0.0.1. Before: one try with a 20 s limit (then
180 s), and a server that lost its port to another process was a traceback.
"""

from __future__ import annotations

import socket
from collections.abc import Iterator
from pathlib import Path

import pytest

from flows import supervision
from flows.supervision import ApiStartError, start_api, stop_api

pytestmark = pytest.mark.slow


@pytest.fixture(autouse=True)
def prefect_home(tmp_path: Path) -> Iterator[None]:
    from prefect.settings import PREFECT_HOME, temporary_settings

    with temporary_settings({PREFECT_HOME: str(tmp_path / "prefect")}):
        yield


@pytest.fixture
def taken_port() -> Iterator[int]:
    """A loopback port another process holds (as when it is taken between probe and bind)."""
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        yield int(holder.getsockname()[1])


def test_a_server_that_loses_its_port_is_started_again_on_another(
        monkeypatch: pytest.MonkeyPatch, taken_port: int) -> None:
    free = supervision._free_port
    ports = iter([taken_port])
    monkeypatch.setattr(supervision, "_free_port", lambda: next(ports, None) or free())
    process, url = start_api()
    try:
        assert f":{taken_port}/" not in url
        assert supervision._healthy(url)
    finally:
        stop_api(process)
    assert process.poll() is not None


def test_a_server_that_keeps_exiting_is_one_clear_error(
        monkeypatch: pytest.MonkeyPatch, taken_port: int) -> None:
    monkeypatch.setattr(supervision, "_free_port", lambda: taken_port)
    with pytest.raises(ApiStartError, match=r"exited 2 time\(s\) before it answered .*"
                                            r"PREFECT_API_URL") as failed:
        start_api(attempts=2)
    assert "address already in use" in str(failed.value).lower()


def test_a_server_that_does_not_answer_in_time_names_the_setting_and_is_stopped(
        monkeypatch: pytest.MonkeyPatch) -> None:
    launched = []
    launch = supervision._launch
    monkeypatch.setattr(supervision, "_launch", lambda port: launched.append(launch(port))
                        or launched[-1])
    with pytest.raises(ApiStartError, match="PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS"):
        start_api(timeout_s=0.5)
    assert [p.poll() is not None for p in launched] == [True]


def test_prefects_own_startup_setting_is_honoured_where_longer() -> None:
    from prefect.settings import (
        PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS,
        temporary_settings,
    )

    assert supervision.startup_timeout_s() == supervision.STARTUP_TIMEOUT_S
    with temporary_settings({PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS: 900}):
        assert supervision.startup_timeout_s() == 900


_LOGGING_FLOW = """
from prefect import flow, get_run_logger

from flows.supervision import prefect_api


@flow
def chatty() -> None:
    for i in range(300):
        get_run_logger().info("line %d", i)


with prefect_api():
    chatty()
print("done")
"""


@pytest.mark.slow
def test_the_run_logs_are_sent_before_the_temporary_api_stops(tmp_path: Path) -> None:
    # The demo ended with '--- Error logging to API ---': Prefect's log worker still held the
    # last lines when the CLI stopped its temporary API.
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_API")}
    env.update(PREFECT_HOME=str(tmp_path / "prefect"), PREFECT_LOGGING_LEVEL="INFO")
    done = subprocess.run([sys.executable, "-c", _LOGGING_FLOW], cwd=Path(__file__).parents[2],
                          env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0 and done.stdout.strip().endswith("done"), done.stderr[-2000:]
    assert "Error logging to API" not in done.stderr, done.stderr[-2000:]


_SLOW_UNWIND = """
import subprocess, sys, time
from flows.supervision import INTERRUPT_GRACE_S, interruptible

# a worker that ignores SIGTERM: the hard stop takes its 3 s grace to kill it
worker = subprocess.Popen([sys.executable, "-c", "import signal, time; "
                           "signal.signal(signal.SIGTERM, signal.SIG_IGN); time.sleep(60)"])
with interruptible():
    try:
        print("ready", flush=True)
        time.sleep(60)
    except KeyboardInterrupt:
        # a run still unwinding when the grace period ends: its clean-up calls the stopped
        # API, fails, and the failure is printed while the hard stop is stopping processes
        time.sleep(INTERRUPT_GRACE_S + 0.5)
        for _ in range(100):
            print("Traceback (most recent call last): unwinding", file=sys.stderr, flush=True)
            time.sleep(0.05)
        raise
"""


def test_a_run_still_unwinding_after_the_grace_period_prints_only_the_interrupt_line(
        tmp_path: Path) -> None:
    # CI saw a Ctrl-C'd build print the concurrency slot's release traceback: the hard stop had
    # stopped the API while the build was still releasing its slot.
    import os
    import signal
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_API")}
    # a configured API: nothing is started, and recording the run as cancelled fails quietly
    env.update(PREFECT_HOME=str(tmp_path / "prefect"), PREFECT_API_URL="http://127.0.0.1:9/api")
    process = subprocess.Popen([sys.executable, "-c", _SLOW_UNWIND], cwd=Path(__file__).parents[2],
                               env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert process.stdout is not None
        assert process.stdout.readline().strip() == "ready"
        process.send_signal(signal.SIGINT)
        _, stderr = process.communicate(timeout=120)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == supervision.INTERRUPTED_EXIT, stderr[-2000:]
    assert "Traceback" not in stderr and "unwinding" not in stderr, stderr[-2000:]
    assert stderr.strip().endswith("completed work is cached, rerun the command to go on"), stderr
