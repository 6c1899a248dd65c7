"""Multi-node: a build on 2 Dask worker processes that share no local path, against moto S3.

Each worker is its own `dask worker` process with its own working directory and HOME (as two
machines would be); the flow runs here, in a third folder. With an `s3://` data root every
file the build writes (episodes, audio, word vectors, the report, Prefect's cache records)
goes to the store, and a task reads what another task wrote from there, so the tables equal
those of the same show built by the local (threads) runner, and a rebuild on the cluster is
all cache hits.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import polars as pl
import pytest

from flows.build_dataset import BuildSummary, build_dataset
from flows.runtime import RunnerConfig, run_flow
from storage_schemas import TABLES, io
from storage_schemas.core.settings import Settings
from tests.flows.conftest import S3Server, start_dask_nodes, stop, tiny_manifest

pytestmark = pytest.mark.slow

# Columns that hold a time of the build itself, not data.
WALL_CLOCK = {"ingested_at", "created_at", "computed_at"}


@pytest.fixture(scope="module")
def cluster(moto_s3: S3Server, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A Dask scheduler and 2 worker processes, each in its own folders and HOME."""
    env = {**os.environ, "AWS_ENDPOINT_URL": moto_s3.endpoint_url,
           "GESTUREBOT_S3_ENDPOINT_URL": moto_s3.endpoint_url}
    address, processes = start_dask_nodes(tmp_path_factory.mktemp("cluster"), 2, env)
    try:
        yield address
    finally:
        for process in processes:
            stop(process)


def _build(settings: Settings, manifest: Path, runner: RunnerConfig) -> BuildSummary:
    state = run_flow(build_dataset, settings, runner, manifest=str(manifest))
    assert state.is_completed(), state.message
    return state.result()


def _frame(name: str, settings: Settings) -> pl.DataFrame:
    frame = io.read(name, settings)
    keep = [c for c in frame.columns if c not in WALL_CLOCK]
    return frame.select(keep).sort(TABLES[name].primary_key)


def test_a_build_on_two_nodes_equals_the_local_build(
        prefect_harness, moto_s3: S3Server, cluster: str, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("AWS_ENDPOINT_URL", moto_s3.endpoint_url)
    manifest = tiny_manifest(tmp_path / "tiny.toml", episodes=1)
    (tmp_path / "flow").mkdir()
    monkeypatch.chdir(tmp_path / "flow")
    remote = Settings(data_root=f"s3://{moto_s3.bucket}/multinode",
                      s3_endpoint_url=moto_s3.endpoint_url)
    on_cluster = _build(remote, manifest, RunnerConfig(kind="dask", address=cluster))
    assert on_cluster.failed == []
    local = Settings(data_root=str(tmp_path / "local"))
    here = _build(local, manifest, RunnerConfig())
    assert on_cluster.table_rows == here.table_rows
    for name in TABLES:
        assert _frame(name, remote).equals(_frame(name, local)), name

    again = _build(remote, manifest, RunnerConfig(kind="dask", address=cluster))
    stages = {(o.stage, o.item): o.state for o in again.outcomes}
    assert stages[("estimate_poses", "tiny-7-e000")] == "Cached", stages
    assert stages[("build_samples", "tiny")] == "Cached", stages
    # Every kind of file the build writes is on the store, not only on a node's disk.
    import boto3

    listed = boto3.client("s3", endpoint_url=moto_s3.endpoint_url).get_paginator(
        "list_objects_v2").paginate(Bucket=moto_s3.bucket, Prefix="multinode/")
    folders = {o["Key"].split("/")[1] for page in listed for o in page.get("Contents", [])}
    assert {"tables", "synth", "media", "models", "reports", "prefect-results"} <= folders
