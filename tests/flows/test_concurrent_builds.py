"""Two `gesturebot build` processes of one show at once (the real CLI, a shared Prefect API):
the second waits for the first, and the tables are the ones a single build leaves."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from flows.build_dataset import build_dataset
from flows.runtime import run_flow
from storage_schemas.core.settings import Settings
from tests.flows.conftest import REPO_ROOT, tiny_manifest
from tests.flows.test_build_cache_contract import assert_same_tables, snapshot

pytestmark = pytest.mark.slow

BIN = Path(sys.executable).parent


def test_two_concurrent_builds_of_one_show_leave_the_tables_of_one_build(
        prefect_harness, tmp_path: Path) -> None:
    from prefect.settings import PREFECT_API_URL

    manifest = tiny_manifest(tmp_path / "tiny.toml", episodes=1)
    twice = Settings(data_root=str(tmp_path / "twice"))
    env = {**os.environ, "PREFECT_API_URL": str(PREFECT_API_URL.value()),
           "GESTUREBOT_DATA": twice.data_root, "PREFECT_LOGGING_LEVEL": "WARNING"}
    builds = [subprocess.Popen([str(BIN / "gesturebot"), "build", str(manifest)], cwd=REPO_ROOT,
                               env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               text=True) for _ in range(2)]
    try:
        logs = [b.communicate(timeout=1500)[0] for b in builds]
    finally:
        for b in builds:
            b.kill()
    assert [b.returncode for b in builds] == [0, 0], "\n".join(log[-3000:] for log in logs)
    assert any("another build is running" in log for log in logs), logs

    once = Settings(data_root=str(tmp_path / "once"))
    state = run_flow(build_dataset, once, manifest=str(manifest))
    assert state.is_completed(), state.message
    # Two data roots render their own episode files: compare what the pipeline made of them, not
    # the encoder's bytes.
    media = frozenset({"sha256", "size_bytes"})
    assert_same_tables(snapshot(once, media), snapshot(twice, media))
