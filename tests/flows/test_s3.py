"""Scale-out storage: tables and MLflow artifacts on S3 through a moto server on 127.0.0.1."""

from __future__ import annotations

from pathlib import Path

import pytest

from storage_schemas import TABLES, io
from storage_schemas.core.settings import Settings
from tests.flows.conftest import S3Server
from tests.storage_schemas.factories import partition_of, valid_rows


@pytest.fixture
def s3_settings(moto_s3: S3Server, request: pytest.FixtureRequest) -> Settings:
    return Settings(data_root=f"s3://{moto_s3.bucket}/{request.node.name}",
                    s3_endpoint_url=moto_s3.endpoint_url)


def test_every_table_round_trips_on_s3(s3_settings: Settings) -> None:
    for name, spec in TABLES.items():
        rows = valid_rows(name, 3)  # one row where the key lies inside the partition
        result = io.write_partition(name, rows, s3_settings, **partition_of(spec))
        assert result.rows == len(rows) >= 1
        assert io.partitions(name, s3_settings) == [partition_of(spec)]
        assert result.fingerprint == io.fingerprint(name, s3_settings)
        frame = io.read(name, s3_settings)
        assert frame.height == len(rows)
        assert frame.columns == spec.column_names
        for key, value in partition_of(spec).items():
            assert frame.get_column(key).to_list() == [value] * len(rows)


def test_rewrite_replaces_the_partition_and_changes_the_fingerprint(s3_settings: Settings) -> None:
    spec = TABLES["clips"]
    io.write_partition("clips", valid_rows("clips", 3), s3_settings, **partition_of(spec))
    before = io.fingerprint("clips", s3_settings)
    io.write_partition("clips", valid_rows("clips", 5), s3_settings, **partition_of(spec))
    assert io.read("clips", s3_settings).height == 5  # replaced, not appended
    assert io.fingerprint("clips", s3_settings) != before
    assert io.delete_partition("clips", s3_settings, **partition_of(spec))
    assert io.read("clips", s3_settings).height == 0
    assert io.table_version("clips", s3_settings) == 2  # write, replace, delete: 3 commits
    assert io.scan("clips", s3_settings, version=1).collect().height == 5


def test_mlflow_artifacts_go_to_s3(moto_s3: S3Server, tmp_path: Path,
                                   monkeypatch: pytest.MonkeyPatch) -> None:
    import boto3
    import mlflow

    monkeypatch.setenv("MLFLOW_S3_ENDPOINT_URL", moto_s3.endpoint_url)
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path}/mlflow.db")
    experiment = mlflow.create_experiment(
        "s3-artifacts", artifact_location=f"s3://{moto_s3.bucket}/mlruns")
    with mlflow.start_run(experiment_id=experiment) as run:
        mlflow.log_text("hello", "notes/hello.txt")
    listed = boto3.client("s3", endpoint_url=moto_s3.endpoint_url).list_objects_v2(
        Bucket=moto_s3.bucket, Prefix="mlruns/")
    keys = [item["Key"] for item in listed.get("Contents", [])]
    assert any(k.endswith(f"{run.info.run_id}/artifacts/notes/hello.txt") for k in keys), keys
    assert mlflow.artifacts.load_text(f"runs:/{run.info.run_id}/notes/hello.txt") == "hello"


# ----------------------------------------------------------------- files and results on the store


def test_a_file_written_on_one_machine_is_read_on_another(
        s3_settings: Settings, moto_s3: S3Server, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Each machine works on its own copy (its working folder); the store holds the file."""
    import boto3

    from storage_schemas import files, layout
    from tasks.core.caching import FileOutput

    monkeypatch.chdir((tmp_path / "machine-a").mkdir() or tmp_path / "machine-a")
    written = s3_settings.local_path("media", "tiny", "v1", "audio.npy")
    written.parent.mkdir(parents=True)
    written.write_bytes(b"samples")
    record = FileOutput.of(s3_settings, written)  # a stage's output record publishes it
    stored = layout.relative_to_root(s3_settings, written)
    assert stored == record.path == "media/tiny/v1/audio.npy"
    prefix = s3_settings.data_root.removeprefix(f"s3://{moto_s3.bucket}/")
    listed = boto3.client("s3", endpoint_url=moto_s3.endpoint_url).list_objects_v2(
        Bucket=moto_s3.bucket, Prefix=f"{prefix}/media/")
    assert [o["Key"] for o in listed["Contents"]] == [f"{prefix}/media/tiny/v1/audio.npy"]

    monkeypatch.chdir((tmp_path / "machine-b").mkdir() or tmp_path / "machine-b")
    assert not s3_settings.local_path(stored).exists()
    here = Path(layout.resolve_stored(s3_settings, stored))  # from a table: fetched
    assert here.is_relative_to(tmp_path / "machine-b") and here.read_bytes() == b"samples"
    here.unlink()
    # a path handed over by a task on machine A names A's copy: re-rooted here, fetched
    assert files.local(s3_settings, written) == here and here.read_bytes() == b"samples"
    assert record.stale_reason(s3_settings) is None
    files.publish(s3_settings, here)  # an unchanged file is not uploaded again
    boto3.client("s3", endpoint_url=moto_s3.endpoint_url).delete_object(
        Bucket=moto_s3.bucket, Key=f"{prefix}/media/tiny/v1/audio.npy")
    here.unlink()
    assert record.stale_reason(s3_settings) == "output file media/tiny/v1/audio.npy is missing"


def test_settings_take_the_endpoints_of_the_process_they_arrive_in(
        s3_settings: Settings, monkeypatch: pytest.MonkeyPatch) -> None:
    import pickle

    for name in ("GESTUREBOT_S3_ENDPOINT_URL", "AWS_ENDPOINT_URL", "MLFLOW_TRACKING_URI",
                 "GESTUREBOT_MLFLOW_ARTIFACTS"):
        monkeypatch.delenv(name, raising=False)
    assert pickle.loads(pickle.dumps(s3_settings)) == s3_settings
    monkeypatch.setenv("GESTUREBOT_S3_ENDPOINT_URL", "http://minio:9000")
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://mlflow:5000")
    arrived = pickle.loads(pickle.dumps(s3_settings))  # as a Dask worker unpickles it
    assert (arrived.data_root, arrived.s3_endpoint_url, arrived.mlflow_tracking_uri) == (
        s3_settings.data_root, "http://minio:9000", "http://mlflow:5000")
    assert io.storage_options(arrived)["aws_endpoint_url"] == "http://minio:9000"


def _toy_partition(settings: Settings) -> io.WriteResult:
    CALLS.append(Path.cwd().name)
    return io.write_partition("words", valid_rows("words", 2), settings,
                              **partition_of(TABLES["words"]))


CALLS: list[str] = []


def test_cache_records_live_on_the_store_and_hit_from_another_machine(
        prefect_harness, s3_settings: Settings, moto_s3: S3Server, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    import boto3
    from prefect import flow, task

    from flows.runtime import flow_environment, results_under_data_root
    from tasks.core.caching import stage_cache

    monkeypatch.setenv("AWS_ENDPOINT_URL", moto_s3.endpoint_url)
    stage = task(name="toy_words", **stage_cache())(_toy_partition)

    @flow
    def toy(settings: Settings) -> str:
        with results_under_data_root(settings):
            return stage(settings, return_state=True).name

    names = []
    for machine in ("machine-a", "machine-b"):
        monkeypatch.chdir((tmp_path / machine).mkdir() or tmp_path / machine)
        with flow_environment(s3_settings):
            names.append(toy(s3_settings))
    assert names == ["Completed", "Cached"] and CALLS == ["machine-a"]
    prefix = s3_settings.data_root.removeprefix(f"s3://{moto_s3.bucket}/")
    listed = boto3.client("s3", endpoint_url=moto_s3.endpoint_url).list_objects_v2(
        Bucket=moto_s3.bucket, Prefix=f"{prefix}/prefect-results/")
    assert listed.get("KeyCount", 0) >= 1
    assert not any((tmp_path / m / "data").exists() for m in ("machine-a", "machine-b"))


# ------------------------------------------------------- a training killed on one machine resumes

_SLOW_TRAIN = """
import sys, time
import torch
torch.set_num_threads(1)
from storage_schemas.core.settings import Settings
from tasks.learning import train as stage
from tests.flows.test_s3 import RESUME_CONFIG
saved = stage.save_checkpoint
def slowly(path, state):  # slow epochs, so the test can kill the run in the middle
    saved(path, state)
    time.sleep(0.3)
stage.save_checkpoint = slowly
root, endpoint, tracking, artifacts = sys.argv[1:]
stage.train(Settings(data_root=root, s3_endpoint_url=endpoint, mlflow_tracking_uri=tracking,
                     mlflow_artifact_root=artifacts), "tiny", "speaking", "vector", "both",
            RESUME_CONFIG)
"""


def _resume_config():
    from tasks.learning.train import TrainConfig, model_config

    return TrainConfig(model=model_config(hidden_size=16), max_epochs=40, patience=500,
                       batch_size=16, progress=False)


RESUME_CONFIG = _resume_config()


def test_a_training_killed_on_one_machine_resumes_from_the_store_on_another(
        moto_s3: S3Server, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Machine A is killed (SIGKILL) mid-training; machine B has no local copy of anything and
    continues the same MLflow run from the checkpoint A uploaded after its last epoch."""
    import io as bytes_io
    import os
    import signal
    import subprocess
    import sys
    import time

    import boto3
    import torch

    from storage_schemas import files, layout
    from tasks.core import mlflow_store
    from tasks.learning.train import CHECKPOINT_FILE, train
    from tests.helpers import REPO_ROOT
    from tests.models.factories import write_samples

    settings = Settings(data_root=f"s3://{moto_s3.bucket}/resume",
                        s3_endpoint_url=moto_s3.endpoint_url,
                        # a tracking store both machines reach (a server in production)
                        mlflow_tracking_uri=f"sqlite:///{tmp_path}/mlflow.db",
                        mlflow_artifact_root=str(tmp_path / "mlruns"))
    for machine in ("machine-a", "machine-b"):
        (tmp_path / machine).mkdir()
    monkeypatch.chdir(tmp_path / "machine-a")
    write_samples(settings, kinds=("speaking",), per_video=4)
    files.publish(settings, layout.models_dir(settings))  # the word model the samples name

    store = boto3.client("s3", endpoint_url=moto_s3.endpoint_url)
    process = subprocess.Popen(
        [sys.executable, "-c", _SLOW_TRAIN, settings.data_root, moto_s3.endpoint_url,
         settings.mlflow_tracking_uri, settings.mlflow_artifact_root],
        cwd=tmp_path / "machine-a", env={**os.environ, "PYTHONPATH": str(REPO_ROOT)})
    uploaded = None
    deadline = time.monotonic() + 180
    try:
        while time.monotonic() < deadline and process.poll() is None:
            listed = store.list_objects_v2(Bucket=moto_s3.bucket, Prefix="resume/checkpoints/")
            keys = [o["Key"] for o in listed.get("Contents", [])
                    if o["Key"].endswith(f"/{CHECKPOINT_FILE}")]
            if keys:
                body = store.get_object(Bucket=moto_s3.bucket, Key=keys[0])["Body"].read()
                uploaded = torch.load(bytes_io.BytesIO(body), weights_only=True)
                if len(uploaded["history"]) >= 2:  # uploaded during the run, not at its end
                    process.send_signal(signal.SIGKILL)
                    break
            time.sleep(0.1)
    finally:
        process.kill()
        process.wait()
    assert uploaded is not None and process.returncode == -signal.SIGKILL, "not killed mid-run"
    assert len(uploaded["history"]) < RESUME_CONFIG.max_epochs

    monkeypatch.chdir(tmp_path / "machine-b")  # another node: no local copy of anything
    assert not (tmp_path / "machine-b" / "data").exists()
    result = train(settings, "tiny", "speaking", "vector", "both", RESUME_CONFIG)
    assert result.run_id == uploaded["meta"]["run_id"]  # the same MLflow run continues
    assert result.metrics["epochs"] == RESUME_CONFIG.max_epochs
    assert Path(result.checkpoint_dir).is_relative_to(tmp_path / "machine-b")
    history = mlflow_store.client(settings).get_metric_history(result.run_id, "train_loss")
    assert {m.step for m in history} == set(range(1, RESUME_CONFIG.max_epochs + 1))
    assert [m.step for m in history].count(1) == 1  # resumed, not trained again from epoch 1


def test_refresh_replaces_a_stale_copy_and_background_uploads_send_the_newest(
        s3_settings: Settings, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from storage_schemas import files

    monkeypatch.chdir((tmp_path / "machine-a").mkdir() or tmp_path / "machine-a")
    on_a = s3_settings.local_path("checkpoints", "run", "last.pt")
    on_a.parent.mkdir(parents=True)
    with files.BackgroundPublisher(s3_settings) as uploads:
        for epoch in range(1, 6):  # rewritten faster than uploaded: the newest one arrives
            on_a.write_bytes(b"epoch %d " % epoch * epoch)
            uploads.offer(on_a)
    monkeypatch.chdir((tmp_path / "machine-b").mkdir() or tmp_path / "machine-b")
    on_b = files.refresh(s3_settings, s3_settings.local_path("checkpoints", "run", "last.pt"))
    assert on_b.read_bytes() == b"epoch 5 " * 5
    on_b.write_bytes(b"epoch 2 " * 2)  # a copy this machine kept from an earlier attempt
    assert files.refresh(s3_settings, on_b).read_bytes() == b"epoch 5 " * 5  # the store wins
    assert files.refresh(s3_settings, s3_settings.local_path("absent.pt")) \
        == s3_settings.local_path("absent.pt")  # nothing on the store: left as it is
