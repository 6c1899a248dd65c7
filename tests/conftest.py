"""Session-wide test setup: offline settings, a temporary data root, one Prefect harness."""

from __future__ import annotations

import os
from contextlib import ExitStack
from pathlib import Path

import pytest

from storage_schemas.core.settings import Settings, apply_offline_env

apply_offline_env()
os.environ.setdefault("PREFECT_LOGGING_LEVEL", "WARNING")


def pytest_configure(config: pytest.Config) -> None:
    # Small models on 2 shared cores: one torch thread per process avoids oversubscription
    # (measured: 2 threads made the model tests ~10x slower on a loaded machine).
    import torch

    torch.set_num_threads(1)


@pytest.fixture
def settings(tmp_path: Path) -> Settings:
    """A fresh, empty data root for one test."""
    return Settings(data_root=str(tmp_path / "data"))


@pytest.fixture(scope="session")
def prefect_harness(tmp_path_factory: pytest.TempPathFactory):
    """One temporary Prefect server for the whole session (~15 s to start; docs/design.md).

    Cache records live in result storage, not in the harness database, so each session gets
    its own result storage path.
    """
    from prefect.settings import PREFECT_RESULTS_LOCAL_STORAGE_PATH, temporary_settings

    results = tmp_path_factory.mktemp("prefect-results")
    with temporary_settings({PREFECT_RESULTS_LOCAL_STORAGE_PATH: str(results)}), \
            ExitStack() as stack:
        start_harness(stack)
        yield


# Prefect's harness counts only its own 0.1 s sleeps between health checks, so on a loaded box
# the real wait is longer than this; at load 20 a 120 s limit still ran out now and then.
HARNESS_START_TIMEOUT_S = 300
HARNESS_ATTEMPTS = 2


def start_harness(stack: ExitStack, attempts: int = HARNESS_ATTEMPTS,
                  timeout_s: int = HARNESS_START_TIMEOUT_S) -> int:
    """Enter Prefect's test harness on `stack`, starting its server again (a fresh port and
    database) when a start fails; the failed server process is stopped. Returns the attempt
    that worked."""
    from prefect.server.api.server import SubprocessASGIServer
    from prefect.testing.utilities import prefect_test_harness

    for attempt in range(1, attempts + 1):
        try:
            stack.enter_context(prefect_test_harness(server_startup_timeout=timeout_s))
            return attempt
        except RuntimeError:
            # the harness registered its server as the default one and left it running
            failed = SubprocessASGIServer._instances.pop(None, None)
            if failed is not None:
                failed.stop()
            if attempt == attempts:
                raise
    raise AssertionError("unreachable")
