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
