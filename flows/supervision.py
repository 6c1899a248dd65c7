"""The Prefect API a command-line run talks to, started and supervised by the CLI.

With no `PREFECT_API_URL`, Prefect would start a temporary API server by itself, as a plain
child process. That child was the source of three problems: Ctrl-C reached it together with the
CLI (it is in the terminal's process group), so it died first and every later log call printed
`Error logging to API ... Connection refused`; after `kill -9` of the CLI it stayed alive,
adopted by init; and its 20 s start-up limit was too short on a loaded machine.

Here the CLI starts the same server (Prefect's own app, `prefect.server.api.server:create_app`
under uvicorn, as Prefect's `SubprocessASGIServer` does) itself:

- in its own session, so a Ctrl-C meant for the build does not stop it before the build has
  recorded how it ended;
- with the parent-death signal (tasks/core/processes.py), so it ends with the CLI even after
  `kill -9`;
- waiting up to `STARTUP_TIMEOUT_S` (or Prefect's
  `PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS`, where longer) for its health check,
  starting it again on a new port if it exits first, with one clear error if it never answers.

A configured `PREFECT_API_URL` (a real server, the test harness) is used as it is.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import IO

from storage_schemas.core.errors import GesturebotError
from tasks.core.processes import dies_with_this_process

STARTUP_TIMEOUT_S = 180.0  # a fresh SQLite database on a loaded 2-core box: ~25-90 s
STOP_TIMEOUT_S = 10.0
START_ATTEMPTS = 3  # a server that exits before answering is started again on a new port
_LOGS: dict[int, IO[bytes]] = {}  # pid -> the server's stderr


class ApiStartError(GesturebotError):
    """The temporary Prefect API server did not start."""


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def _healthy(url: str) -> bool:
    import httpx

    try:
        return httpx.get(f"{url}/health", timeout=2.0).status_code == 200
    except httpx.HTTPError:
        return False


def startup_timeout_s() -> float:
    """How long to wait for the API: STARTUP_TIMEOUT_S, or Prefect's own
    PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS where that is set longer."""
    from prefect.settings import PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS

    return max(STARTUP_TIMEOUT_S, float(PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS.value()))


def _launch(port: int) -> subprocess.Popen:
    import prefect
    from prefect.settings import get_current_settings

    env = {**os.environ, "PREFECT_UI_ENABLED": "0", "PREFECT__SERVER_EPHEMERAL": "1",
           "PREFECT__SERVER_FINAL": "1",
           **get_current_settings().to_environment_variables(exclude_unset=True)}
    env.pop("PREFECT_API_URL", None)
    # Its messages go to a temporary file, not a pipe: a pipe nobody reads during a long build
    # fills up and then blocks the server.
    log = tempfile.TemporaryFile()  # noqa: SIM115 - closed by stop_api
    process = subprocess.Popen(
        [sys.executable, "-m", "uvicorn", "--app-dir", str(Path(prefect.__file__).parent.parent),
         "--factory", "prefect.server.api.server:create_app", "--host", "127.0.0.1",
         "--port", str(port), "--log-level", "error", "--lifespan", "on"],
        env=env, start_new_session=True, preexec_fn=dies_with_this_process(),
        stdout=subprocess.DEVNULL, stderr=log)
    _LOGS[process.pid] = log
    return process


def _last_words(process: subprocess.Popen) -> str:
    """The server's first error line (uvicorn prints why it stopped before any traceback of
    the shutdown that follows), else its last line."""
    log = _LOGS.get(process.pid)
    if log is None or log.closed:
        return ""
    log.seek(0)
    lines = [line.strip() for line in log.read().decode(errors="replace").splitlines()
             if line.strip()]
    errors = [line for line in lines if "error" in line.lower() and "Traceback" not in line]
    return (errors or lines or [""])[0][:500]


def start_api(timeout_s: float | None = None, attempts: int = START_ATTEMPTS
              ) -> tuple[subprocess.Popen, str]:
    """Start a temporary Prefect API on 127.0.0.1; returns the process and its API url.

    Waits up to `timeout_s` (default `startup_timeout_s()`) for the health check, in all. A
    server that exits before it answers (its port taken meanwhile, the database busy) is
    started again on a new port, up to `attempts` times.
    """
    limit = startup_timeout_s() if timeout_s is None else timeout_s
    deadline = time.monotonic() + limit
    exits: list[str] = []
    while True:
        port = _free_port()
        url = f"http://127.0.0.1:{port}/api"
        process = _launch(port)
        while time.monotonic() < deadline:
            if process.poll() is not None:
                break
            if _healthy(url):
                return process, url
            time.sleep(0.25)
        if process.poll() is None:  # still starting at the deadline
            stop_api(process)
            raise ApiStartError(
                f"the temporary Prefect API server did not answer within {limit:.0f} s "
                "(a very loaded machine?): set PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS "
                "higher, or run one with `make prefect-server` and set PREFECT_API_URL")
        error = _last_words(process)
        stop_api(process)
        exits.append(f"code {process.returncode}: {error or 'no output'}")
        if len(exits) >= attempts or time.monotonic() >= deadline:
            raise ApiStartError(f"the temporary Prefect API server exited {len(exits)} time(s) "
                                f"before it answered (last: {exits[-1]}); run one with "
                                "`make prefect-server` and set PREFECT_API_URL")


def stop_api(process: subprocess.Popen) -> None:
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
    log = _LOGS.pop(process.pid, None)
    if log is not None:
        log.close()


@contextmanager
def prefect_api() -> Iterator[str]:
    """The API url for this run: PREFECT_API_URL if configured, else a supervised server."""
    from prefect.settings import PREFECT_API_URL, temporary_settings

    configured = PREFECT_API_URL.value()
    if configured:
        yield configured
        return
    process, url = start_api()
    try:
        with temporary_settings({PREFECT_API_URL: url}):
            try:
                yield url
            finally:
                _send_queued_logs()
    finally:
        stop_api(process)


def _send_queued_logs(timeout_s: float = 10.0) -> None:
    """Send the run logs still queued for the API before the API stops: otherwise Prefect's
    log worker posts them to a stopped server and prints '--- Error logging to API ---'."""
    from prefect.logging.handlers import APILogWorker

    with suppress(Exception):  # the run is over: a log line that cannot be sent is no error
        APILogWorker.drain_all(timeout=timeout_s)


# --------------------------------------------------------------------------------------------
# Ctrl-C: stop within seconds, record the run as cancelled, leave no process behind.

INTERRUPT_GRACE_S = 4.0  # Prefect records the interrupted run meanwhile; then we stop anyway
INTERRUPTED_EXIT = 130  # 128 + SIGINT, what shells report for a Ctrl-C


class Interrupted(GesturebotError):
    """The run was stopped by Ctrl-C (or SIGTERM)."""


def _stop_children(grace_s: float = 3.0) -> None:
    """Terminate every process this one started (pose workers, servers, forkservers), then
    kill what is left after `grace_s`."""
    import psutil

    def ours(child: psutil.Process) -> bool:
        # multiprocessing's resource tracker ends by itself with this process, after it has
        # released what the workers left; stopping it first makes it report leaks.
        try:
            return "multiprocessing.resource_tracker" not in " ".join(child.cmdline())
        except psutil.Error:
            return False

    children = [c for c in psutil.Process().children(recursive=True) if ours(c)]
    for child in children:
        with suppress(psutil.Error):
            child.terminate()
    _, alive = psutil.wait_procs(children, timeout=grace_s)
    for child in alive:
        with suppress(psutil.Error):
            child.kill()


def _mark_cancelled(since: float) -> int:
    """Flow runs of this command that Prefect left Crashed/Running after the interrupt are
    recorded Cancelled (with why). Returns how many."""
    from datetime import UTC, datetime

    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import (
        FlowRunFilter,
        FlowRunFilterStartTime,
        FlowRunFilterState,
        FlowRunFilterStateType,
    )
    from prefect.client.schemas.objects import StateType
    from prefect.states import Cancelled

    stuck = FlowRunFilter(
        start_time=FlowRunFilterStartTime(after_=datetime.fromtimestamp(since, UTC)),
        state=FlowRunFilterState(type=FlowRunFilterStateType(
            any_=[StateType.CRASHED, StateType.RUNNING, StateType.PENDING])))
    with get_client(sync_client=True) as client:
        runs = client.read_flow_runs(flow_run_filter=stuck)
        for run in runs:
            client.set_flow_run_state(run.id, Cancelled(
                message="interrupted (Ctrl-C): completed tasks are cached; rerun to go on"),
                force=True)
    return len(runs)


@contextmanager
def interruptible() -> Iterator[None]:
    """Run flows in the CLI so that Ctrl-C (SIGINT) or SIGTERM stops them within seconds.

    The Prefect API (`prefect_api`) is held for the whole command. The first signal raises
    KeyboardInterrupt in the flow (Prefect records the run) and arms a timer: after
    INTERRUPT_GRACE_S the process stops anyway (running tasks are not waited for: their work
    is lost, everything completed is cached). Either way the run is recorded Cancelled, every
    child process is stopped, and `Interrupted` is raised (the CLI prints one line and exits
    130). Only in the main thread.
    """
    import signal
    import threading

    from prefect.settings import PREFECT_API_URL, temporary_settings

    started = time.time()
    state: dict[str, object] = {"signal": None}

    with prefect_api() as url:

        def finish() -> None:
            # The API may be gone already: stopping matters more than the record.
            with suppress(Exception), temporary_settings({PREFECT_API_URL: url}):
                _mark_cancelled(started)
            _stop_children()

        def hard_stop() -> None:
            # The main thread is still unwinding (releasing the build slot, reporting the
            # run): once the API stops, its calls fail and Prefect prints their tracebacks.
            # This process ends in a moment, so from here on only our one line is shown.
            sys.stderr.flush()
            terminal = os.dup(2)
            with open(os.devnull, "w") as devnull:
                os.dup2(devnull.fileno(), 2)
            try:
                finish()
            finally:  # whatever stopping met, the process ends now, with its one line
                os.write(terminal, b"error: interrupted: stopped without waiting for running"
                         b" tasks; completed work is cached, rerun the command to go on\n")
                os._exit(INTERRUPTED_EXIT)

        def on_signal(signum: int, frame: object) -> None:
            if state["signal"] is None:
                state["signal"] = signum
                timer = threading.Timer(INTERRUPT_GRACE_S, hard_stop)
                timer.daemon = True
                timer.start()
            raise KeyboardInterrupt

        previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield
        except KeyboardInterrupt:
            finish()
            raise Interrupted("interrupted: the run was stopped and recorded as cancelled; "
                              "completed work is cached, rerun the command to go on") from None
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
