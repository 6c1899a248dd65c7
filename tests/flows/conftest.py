"""Real services for the orchestration tests: a Prefect server, a worker, a moto S3 server.

Everything binds to 127.0.0.1 on a free port and is started with `subprocess.Popen` and
argument lists (docs/design.md: a worker started with `&` ignores SIGINT), and stopped by its pid.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from storage_schemas.core.settings import OFFLINE_ENV
from tasks.sources.manifest import synth_manifest_text

REPO_ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
SERVER_START_TIMEOUT_S = 300  # ~25 s on a fresh SQLite database; 120 s ran out at load 20
SERVER_START_ATTEMPTS = 2


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def stop(process: subprocess.Popen, grace_s: float = 10.0) -> None:
    """SIGTERM, then SIGKILL: a Prefect worker may need more than one signal (docs/design.md)."""
    if process.poll() is not None:
        return
    process.terminate()
    try:
        process.wait(grace_s)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait(grace_s)


@dataclass
class PrefectServer:
    """A running `prefect server start` and the environment that reaches it."""

    api_url: str
    env: dict[str, str]
    home: Path

    def cli(self, *args: str, env: dict[str, str] | None = None, timeout: float = 300,
            check: bool = True) -> subprocess.CompletedProcess[str]:
        """Run `prefect ARGS` against this server from the repository root."""
        result = subprocess.run([str(BIN / "prefect"), *args], cwd=REPO_ROOT, env=env or self.env,
                                capture_output=True, text=True, timeout=timeout)
        if check and result.returncode != 0:
            raise AssertionError(f"prefect {' '.join(args)} failed ({result.returncode}):\n"
                                 f"{result.stdout[-4000:]}\n{result.stderr[-4000:]}")
        return result

    def start_worker(self, pool: str, env: dict[str, str], log: Path) -> subprocess.Popen:
        with log.open("ab") as out:
            return subprocess.Popen(
                [str(BIN / "prefect"), "worker", "start", "--pool", pool, "--type", "process",
                 "--install-policy", "never", "--limit", "1"],
                cwd=REPO_ROOT, env=env, stdout=out, stderr=subprocess.STDOUT,
                start_new_session=True)


def _wait_healthy(url: str, process: subprocess.Popen, log: Path,
                  timeout_s: float = SERVER_START_TIMEOUT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"prefect server exited ({process.returncode}):\n"
                               f"{log.read_text()[-3000:]}")
        try:
            with urllib.request.urlopen(f"{url}/health", timeout=2) as response:
                if response.status == 200:
                    return
        except OSError:
            time.sleep(0.5)
    raise RuntimeError(f"prefect server not healthy after {timeout_s:.0f} s:\n"
                       f"{log.read_text()[-3000:]}")


def start_prefect_server(home: Path, attempts: int = SERVER_START_ATTEMPTS,
                         timeout_s: float = SERVER_START_TIMEOUT_S
                         ) -> tuple[subprocess.Popen, str, dict[str, str]]:
    """`prefect server start` on a free loopback port, healthy; tried again (a new port) when a
    start fails or is not healthy in time (a port taken meanwhile, a very loaded box)."""
    for attempt in range(1, attempts + 1):
        port = free_port()
        api_url = f"http://127.0.0.1:{port}/api"
        env = {**os.environ, **OFFLINE_ENV, "PREFECT_HOME": str(home),
               "PREFECT_API_URL": api_url, "PREFECT_LOGGING_LEVEL": "INFO",
               "PREFECT_CLI_PROMPT": "false"}
        env.pop("PREFECT_API_KEY", None)
        log = home / "server.log"
        with log.open("ab") as out:
            process = subprocess.Popen(
                [str(BIN / "prefect"), "server", "start", "--host", "127.0.0.1",
                 "--port", str(port)],
                cwd=home, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            _wait_healthy(api_url, process, log, timeout_s)
            return process, api_url, env
        except RuntimeError:
            stop(process)
            if attempt == attempts:
                raise
    raise AssertionError("unreachable")


@pytest.fixture(scope="session")
def prefect_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[PrefectServer]:
    """A real Prefect server (SQLite) on a free loopback port, shared by the session."""
    home = tmp_path_factory.mktemp("prefect-home")
    process, api_url, env = start_prefect_server(home)
    try:
        yield PrefectServer(api_url=api_url, env=env, home=home)
    finally:
        stop(process)


@dataclass
class S3Server:
    endpoint_url: str
    bucket: str


@pytest.fixture(scope="module")
def moto_s3(monkeypatch_module: pytest.MonkeyPatch) -> Iterator[S3Server]:
    """A moto S3 server on 127.0.0.1 with one bucket; AWS credentials are dummies."""
    from moto.server import ThreadedMotoServer

    port = free_port()
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
    server.start()
    endpoint = f"http://127.0.0.1:{port}"
    for key, value in {"AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing",
                       "AWS_DEFAULT_REGION": "us-east-1"}.items():
        monkeypatch_module.setenv(key, value)
    import boto3

    boto3.client("s3", endpoint_url=endpoint).create_bucket(Bucket="gesturebot-test")
    try:
        yield S3Server(endpoint_url=endpoint, bucket="gesturebot-test")
    finally:
        server.stop()


@pytest.fixture(scope="module")
def monkeypatch_module() -> Iterator[pytest.MonkeyPatch]:
    with pytest.MonkeyPatch.context() as patch:
        yield patch


def tiny_manifest(path: Path, episodes: int) -> Path:
    """A Synth Show of `episodes` 10-second episodes."""
    path.write_text(synth_manifest_text("tiny", "The Tiny Synth Show", episodes=episodes, seed=7,
                                        min_duration_s=10.0, max_duration_s=10.0))
    return path


def start_dask_nodes(work: Path, nodes: int, env: dict[str, str],
                     startup_s: float = 180.0) -> tuple[str, list[subprocess.Popen]]:
    """A Dask scheduler and `nodes` single-threaded `dask worker` processes on 127.0.0.1, each
    with its own working directory and HOME under `work` (as separate machines would be).

    Returns the scheduler address and the processes (stop them with `stop`)."""
    import json

    scheduler_file = work / "scheduler.json"
    env = {**env, "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}  # stages run process pools
    processes = [subprocess.Popen(
        [str(Path(sys.executable).parent / "dask"), "scheduler", "--host", "127.0.0.1",
         "--port", "0", "--no-dashboard", "--scheduler-file", str(scheduler_file)],
        cwd=work, env=env, stdout=(work / "scheduler.log").open("wb"),
        stderr=subprocess.STDOUT, start_new_session=True)]
    try:
        for i in range(nodes):
            node = work / f"node-{i}"
            (node / "home").mkdir(parents=True)
            processes.append(subprocess.Popen(
                [str(Path(sys.executable).parent / "dask"), "worker", "--scheduler-file",
                 str(scheduler_file), "--nworkers", "1", "--nthreads", "1", "--no-dashboard",
                 "--host", "127.0.0.1", "--local-directory", str(node / "dask")],
                cwd=node, env={**env, "HOME": str(node / "home")},
                stdout=(work / f"node-{i}.log").open("wb"), stderr=subprocess.STDOUT,
                start_new_session=True))
        from distributed import Client

        deadline = time.monotonic() + startup_s
        while not scheduler_file.exists():
            if time.monotonic() > deadline:
                raise RuntimeError(f"dask scheduler did not start: {work / 'scheduler.log'}")
            time.sleep(0.5)
        address = json.loads(scheduler_file.read_text())["address"]
        with Client(address, timeout=60) as client:
            client.wait_for_workers(nodes, timeout=startup_s)
    except BaseException:
        for process in processes:
            stop(process)
        raise
    return address, processes
