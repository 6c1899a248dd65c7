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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import polars as pl
import pytest
from prefect import flow, task, unmapped

from flows.build_dataset import BuildSummary, build_dataset
from flows.runtime import RunnerConfig, make_task_runner, run_flow
from storage_schemas import TABLES, io
from storage_schemas.core.settings import Settings
from tasks.core.pool_size import host_cores, pool_size, share_of_cores
from tasks.sources.synth_show import SynthShowConfig
from tasks.sources.synth_show.stage import render_synth_episode
from tests.flows.conftest import S3Server, start_dask_nodes, stop, tiny_manifest

pytestmark = pytest.mark.slow

# Columns that hold a time of the build itself, not data.
WALL_CLOCK = {"ingested_at", "created_at", "computed_at"}


@dataclass(frozen=True)
class Cluster:
    address: str
    folder: Path  # node-<i>/ under it: each worker's working directory (its "machine")


@pytest.fixture(scope="module")
def cluster(moto_s3: S3Server, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cluster]:
    """A Dask scheduler and 2 worker processes, each in its own folders and HOME."""
    env = {**os.environ, "AWS_ENDPOINT_URL": moto_s3.endpoint_url,
           "GESTUREBOT_S3_ENDPOINT_URL": moto_s3.endpoint_url}
    folder = tmp_path_factory.mktemp("cluster")
    address, processes = start_dask_nodes(folder, 2, env)
    try:
        yield Cluster(address, folder)
    finally:
        for process in processes:
            stop(process)


def _build(settings: Settings, manifest: Path, runner: RunnerConfig) -> BuildSummary:
    state = run_flow(build_dataset, settings, runner, manifest=str(manifest))
    assert state.is_completed(), state.message
    # The Synth Show's episodes are rendered one task each (so Dask can spread them).
    assert "render_synth_episode[tiny/tiny-7-e000]" in _task_run_names(state)
    return state.result()


def _frame(name: str, settings: Settings) -> pl.DataFrame:
    frame = io.read(name, settings)
    keep = [c for c in frame.columns if c not in WALL_CLOCK]
    return frame.select(keep).sort(TABLES[name].primary_key)


def _task_run_names(state: Any) -> set[str]:
    from prefect import get_client
    from prefect.client.schemas.filters import FlowRunFilter, FlowRunFilterId

    with get_client(sync_client=True) as client:
        runs = client.read_task_runs(flow_run_filter=FlowRunFilter(
            id=FlowRunFilterId(any_=[state.state_details.flow_run_id])))
    return {run.name for run in runs}


def test_a_build_on_two_nodes_equals_the_local_build(
        prefect_harness, moto_s3: S3Server, cluster: Cluster, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("AWS_ENDPOINT_URL", moto_s3.endpoint_url)
    manifest = tiny_manifest(tmp_path / "tiny.toml", episodes=1)
    (tmp_path / "flow").mkdir()
    monkeypatch.chdir(tmp_path / "flow")
    remote = Settings(data_root=f"s3://{moto_s3.bucket}/multinode",
                      s3_endpoint_url=moto_s3.endpoint_url)
    on_cluster = _build(remote, manifest, RunnerConfig(kind="dask", address=cluster.address))
    assert on_cluster.failed == []
    local = Settings(data_root=str(tmp_path / "local"))
    here = _build(local, manifest, RunnerConfig())
    assert on_cluster.table_rows == here.table_rows
    for name in TABLES:
        assert _frame(name, remote).equals(_frame(name, local)), name

    again = _build(remote, manifest, RunnerConfig(kind="dask", address=cluster.address))
    stages = {(o.stage, o.item): o.state for o in again.outcomes}
    assert stages[("estimate_poses", "tiny-7-e000")] == "Cached", stages
    assert stages[("build_samples", "tiny")] == "Cached", stages
    # Every kind of file the build writes is on the store, not only on a node's disk.
    import boto3

    listed = boto3.client("s3", endpoint_url=moto_s3.endpoint_url).get_paginator(
        "list_objects_v2").paginate(Bucket=moto_s3.bucket, Prefix="multinode/")
    folders = {o["Key"].split("/")[1] for page in listed for o in page.get("Contents", [])}
    assert {"tables", "synth", "media", "models", "reports", "prefect-results"} <= folders


def test_the_episodes_of_a_show_render_on_both_nodes(
        prefect_harness, moto_s3: S3Server, cluster: Cluster, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Two episodes, two idle workers: each worker renders one, with one renderer process
    (its host's 2 cores shared by 2 task slots: tasks/core/pool_size.py)."""
    monkeypatch.setenv("AWS_ENDPOINT_URL", moto_s3.endpoint_url)
    monkeypatch.chdir(tmp_path)
    config = SynthShowConfig(show="spread", n_episodes=2, seed=11, min_duration_s=8.0,
                             max_duration_s=8.0, turn_max_s=4.0, width=320, height=180,
                             focal_px=300.0)
    settings = Settings(data_root=f"s3://{moto_s3.bucket}/spread",
                        s3_endpoint_url=moto_s3.endpoint_url)

    share = task(name="pool_size")(pool_size)  # what a stage's pool gets on a node

    @flow(task_runner=make_task_runner(RunnerConfig(kind="dask", address=cluster.address)))
    def render_show():
        return ([e.result() for e in render_synth_episode.map(
            unmapped(config), range(config.n_episodes), unmapped(settings))],
            share.submit().result())

    episodes, processes = render_show()
    assert processes == share_of_cores(host_cores(), 2)  # 2 workers of 1 thread on this host
    assert [e.video_id for e in episodes] == [config.video_id(0), config.video_id(1)]
    # Each episode's folder is the copy of the worker that rendered it: one on each node.
    nodes = {next(p for p in e.folder.parts if p.startswith("node-")) for e in episodes}
    assert nodes == {"node-0", "node-1"}, [e.folder for e in episodes]
    import boto3

    keys = {o["Key"] for o in boto3.client("s3", endpoint_url=moto_s3.endpoint_url)
            .list_objects_v2(Bucket=moto_s3.bucket, Prefix="spread/synth/")["Contents"]}
    for episode in episodes:
        assert f"spread/synth/spread/{episode.video_id}/{episode.video_id}.mp4" in keys
