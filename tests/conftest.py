"""Session-wide test setup: offline settings, a temporary data root, one Prefect harness."""

from __future__ import annotations

import os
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
    from prefect.testing.utilities import prefect_test_harness

    results = tmp_path_factory.mktemp("prefect-results")
    with temporary_settings({PREFECT_RESULTS_LOCAL_STORAGE_PATH: str(results)}), \
            prefect_test_harness(server_startup_timeout=120):
        yield
