"""The embedded MLflow store survives kill -9 during its first set-up (README "Reliability").

Before: a process killed while MLflow created its SQLite tables left a database every later
run refused (`table _alembic_tmp_latest_metrics already exists`).
"""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from storage_schemas.core.settings import Settings
from tasks.core import mlflow_store
from tests.helpers import REPO_ROOT

# A fresh process: create the show's experiment (the first thing a training run does).
SETUP = """
import sys
from storage_schemas.core.settings import Settings
from tasks.core import mlflow_store
settings = Settings(data_root=sys.argv[1])
print(mlflow_store.ensure_experiment(settings, "synth"), flush=True)
"""
# What MLflow alone does on a first use (the behaviour before ensure_store).
PLAIN_MLFLOW = """
import sys
from mlflow import MlflowClient
MlflowClient(tracking_uri=sys.argv[1]).search_experiments()
"""


def _python(code: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", code, *args], cwd=REPO_ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "MLFLOW_TRACKING_URI": ""})


def _kill_when(process: subprocess.Popen, ready, timeout_s: float = 120.0) -> bool:  # noqa: ANN001
    """kill -9 `process` as soon as `ready()` holds; False if it finished first."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if process.poll() is not None:
            return False
        if ready():
            os.kill(process.pid, signal.SIGKILL)
            process.wait()
            return True
        time.sleep(0.005)
    process.kill()
    raise AssertionError("the set-up never started")


def _rerun(root: Path) -> str:
    done = subprocess.run([sys.executable, "-c", SETUP, str(root)], cwd=REPO_ROOT,
                          capture_output=True, text=True, timeout=300,
                          env={**os.environ, "MLFLOW_TRACKING_URI": ""})
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout.strip()


@pytest.mark.slow
def test_kill_during_first_set_up_then_rerun_succeeds(tmp_path: Path) -> None:
    root = tmp_path / "data"
    db = root / "mlflow.db"
    process = _python(SETUP, str(root))
    # The set-up is under way once its temporary database exists; kill it then.
    killed = _kill_when(process, lambda: any(root.glob(".mlflow.db.tmp-*")))
    assert killed, "the set-up finished before it could be killed"
    assert not db.exists(), "a half-made store must never be in place"
    experiment = _rerun(root)
    assert experiment
    assert not list(root.glob(".mlflow.db.tmp-*"))
    assert _rerun(root) == experiment  # and the next run finds the same store


@pytest.mark.slow
def test_a_half_made_store_from_plain_mlflow_is_made_again(tmp_path: Path) -> None:
    root = tmp_path / "data"
    root.mkdir()
    db = root / "mlflow.db"
    process = _python(PLAIN_MLFLOW, f"sqlite:///{db}")
    # MLflow creates the file first and its tables over the next seconds.
    killed = _kill_when(process, lambda: db.exists() and db.stat().st_size > 0)
    if killed:
        assert mlflow_store._incomplete(db)
    _rerun(root)
    tables = {r[0] for r in sqlite3.connect(db).execute(
        "select name from sqlite_master where type='table'")}
    assert "runs" in tables and not any(t.startswith("_alembic_tmp") for t in tables)


def test_a_store_holding_runs_is_never_replaced(tmp_path: Path) -> None:
    root = tmp_path / "data"
    root.mkdir()
    db = root / "mlflow.db"
    with sqlite3.connect(db) as con:  # an old store: no alembic head, but a run in it
        con.execute("create table runs (run_uuid text)")
        con.execute("insert into runs values ('r1')")
    assert not mlflow_store._incomplete(db)


def test_a_store_whose_writer_was_killed_mid_write_keeps_its_runs(tmp_path: Path) -> None:
    """kill -9 during a write (a training logging its metrics) leaves a hot journal; the next
    process must roll it back and keep the store, not take it for a half-made one."""
    settings = Settings(data_root=str(tmp_path / "data"))
    # Each step in its own process, as in the field: this one never held the store open.
    made = subprocess.run([sys.executable, "-c", SETUP + (
        "print(mlflow_store.client(settings).create_run("
        "mlflow_store.ensure_experiment(settings, 'synth')).info.run_id)\n"),
        settings.data_root], cwd=REPO_ROOT, capture_output=True, text=True, timeout=300,
        env={**os.environ, "MLFLOW_TRACKING_URI": ""})
    assert made.returncode == 0, made.stderr[-3000:]
    run_id = made.stdout.split()[-1]
    db = mlflow_store.sqlite_path(settings.mlflow_tracking_uri)
    assert db is not None
    writer = subprocess.run([sys.executable, "-c", (
        "import os, sqlite3, sys\n"
        "db = sqlite3.connect(sys.argv[1])\n"
        "db.execute('pragma cache_size = 1')\n"
        "db.execute('begin')\n"
        "for i in range(5000):\n"
        "    db.execute('insert into params values (?, ?, ?)', (f'k{i}', 'x' * 200, sys.argv[2]))\n"
        "os._exit(0)\n"), str(db), run_id], timeout=120)
    assert writer.returncode == 0
    assert db.with_name(db.name + "-journal").exists(), "no hot journal: the scenario is gone"
    assert not mlflow_store._incomplete(db)
    mlflow_store._READY.discard(db)  # as a fresh process: check the store again
    mlflow_store.ensure_store(settings)
    assert not list(db.parent.glob("mlflow.db.incomplete-*"))
    again = mlflow_store.client(settings).get_run(run_id)
    assert again.info.run_id == run_id and again.data.params == {}


def test_garbage_in_place_of_the_store_is_moved_aside(tmp_path: Path) -> None:
    settings = Settings(data_root=str(tmp_path / "data"))
    db = mlflow_store.sqlite_path(settings.mlflow_tracking_uri)
    assert db is not None
    db.parent.mkdir(parents=True)
    db.write_bytes(b"\x00not a database" * 10)
    mlflow_store.ensure_store(settings)
    assert list(db.parent.glob("mlflow.db.incomplete-*"))
    assert mlflow_store.client(settings).search_experiments() is not None


def test_other_stores_are_left_to_mlflow() -> None:
    assert mlflow_store.sqlite_path("http://127.0.0.1:5000") is None
    assert mlflow_store.sqlite_path("postgresql://u@h/db") is None
    assert mlflow_store.sqlite_path("sqlite:///:memory:") is None
    assert mlflow_store.sqlite_path("sqlite:////tmp/a b/mlflow.db") == Path("/tmp/a b/mlflow.db")
