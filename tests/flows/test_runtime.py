"""Runtime plumbing: runner choice, worker environment, retries, branch outcomes, summaries."""

from __future__ import annotations

from pathlib import Path

import pytest
from prefect import flow, task
from prefect.artifacts import Artifact

from flows import reporting
from flows.runtime import RunnerConfig, make_task_runner, run_flow, worker_env
from storage_schemas.core.errors import ConfigError, InputError
from storage_schemas.core.settings import Settings
from tasks.core.caching import stage_cache


def test_runner_config_from_env_and_validation() -> None:
    assert RunnerConfig.from_env({}) == RunnerConfig()
    dask = RunnerConfig.from_env({"GESTUREBOT_DASK_ADDRESS": "tcp://10.0.0.5:8786"})
    assert (dask.kind, dask.address) == ("dask", "tcp://10.0.0.5:8786")
    with pytest.raises(ConfigError, match="unknown"):
        RunnerConfig(kind="ray")
    with pytest.raises(ConfigError, match="needs --task-runner dask"):
        RunnerConfig(kind="threads", address="tcp://x:1")
    runner = make_task_runner(RunnerConfig(kind="dask", workers=3))
    assert runner.cluster_kwargs["n_workers"] == 3
    assert runner.cluster_kwargs["host"] == "127.0.0.1"


def test_worker_env_points_results_under_the_data_root(settings: Settings) -> None:
    env = worker_env(settings, {"PATH": "/bin", "PREFECT_API_URL": "http://127.0.0.1:9/api"})
    assert env["GESTUREBOT_DATA"] == settings.data_root
    assert env["PREFECT_RESULTS_LOCAL_STORAGE_PATH"] == f"{settings.data_root}/prefect-results"
    assert env["PREFECT_API_URL"] == "http://127.0.0.1:9/api"  # the user's choice is kept
    assert env["DO_NOT_TRACK"] == "true"


@task(retries=2, retry_delay_seconds=0, **stage_cache(exclude=("marker",)))
def flaky(marker: str, value: int) -> int:
    """Fails on its first call (a marker file records the attempt), succeeds on the retry."""
    path = Path(marker)
    if not path.exists():
        path.write_text("failed once")
        raise InputError("transient failure (first attempt)")
    return value * 2


@task
def broken(value: int) -> int:
    if value == 2:
        raise InputError(f"input {value} is bad")
    return value


@flow
def retry_and_branches(marker: str, data_root: str | None = None) -> list[reporting.Outcome]:
    doubled = flaky.submit(marker, 21)
    branches = broken.map([1, 2, 3])
    return [*reporting.outcomes("flaky", ["x"], [doubled]),
            *reporting.outcomes("broken", [1, 2, 3], branches)]


@pytest.mark.parametrize("kind", ["threads", pytest.param("dask", marks=pytest.mark.slow)])
def test_a_failing_task_is_retried_and_one_bad_branch_fails_alone(
        prefect_harness, settings: Settings, tmp_path: Path, kind: str) -> None:
    marker = tmp_path / "attempted"
    state = run_flow(retry_and_branches, settings, RunnerConfig(kind=kind, workers=2),
                     marker=str(marker))
    assert state.is_completed()
    records = state.result()
    assert marker.exists()
    assert [(r.stage, r.item, r.ok) for r in records] == [
        ("flaky", "x", True), ("broken", "1", True), ("broken", "2", False),
        ("broken", "3", True)]
    assert "input 2 is bad" in records[2].message


@flow
def summarized(data_root: str | None = None) -> dict[str, int]:
    records = [reporting.Outcome("ingest", "v1", "Completed", True),
               reporting.Outcome("ingest", "v2", "Failed", False, "boom | bad")]
    return reporting.publish_summary("toy-build", records, Settings(data_root=data_root))


def test_summary_artifact_lists_failures_and_table_rows(prefect_harness,
                                                        settings: Settings) -> None:
    state = run_flow(summarized, settings)
    counts = state.result()
    assert counts["videos"] == 0 and set(counts) >= {"clips", "poses", "samples"}
    artifact = Artifact.get("toy-build-summary")
    assert artifact is not None
    assert "| ingest | 2 | 1 | 0 | 1 |" in artifact.data
    assert "boom / bad" in artifact.data
