"""Progress where users look: a Prefect progress artifact updated in place, plain log lines."""

from __future__ import annotations

import logging

import pytest

from tasks.core.progress import Progress


def test_outside_a_run_it_logs_plain_lines(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.INFO, logger="gesturebot"), \
            Progress("render ep1", total=4, unit="frames", log_every_s=0) as progress:
        for _ in range(4):
            progress.advance(1, "note")
    lines = [r.getMessage() for r in caplog.records]
    assert lines[-1].startswith("render ep1: 4/4 frames (100 %")
    assert all("\x1b" not in line and "\r" not in line for line in lines)


def test_in_a_task_run_a_progress_artifact_reaches_100(prefect_harness) -> None:
    from prefect import flow, task
    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import ArtifactFilter, ArtifactFilterType

    @task
    def work() -> str:
        from prefect.runtime import task_run

        with Progress("poses v1", total=30, unit="frames", update_every_s=0) as progress:
            for _ in range(3):
                progress.advance(10)
        return str(task_run.id)

    @flow
    def run() -> str:
        return work()

    task_run_id = run()
    with get_client(sync_client=True) as client:
        artifacts = client.read_artifacts(
            artifact_filter=ArtifactFilter(type=ArtifactFilterType(any_=["progress"])))
    mine = [a for a in artifacts if str(a.task_run_id) == task_run_id]
    assert len(mine) == 1, artifacts  # one artifact, updated in place
    assert float(mine[0].data) == 100.0
    assert mine[0].description.startswith("poses v1: 30/30 frames (100 %")
