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
