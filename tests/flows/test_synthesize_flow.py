"""Flow `synthesize`: champion -> scene -> files, logged to the model's MLflow run, summarised."""

from __future__ import annotations

import json

import pytest

from tasks.core import mlflow_store
from tasks.learning import registry
from tasks.learning.train import TrainConfig, model_config, train
from tests.models.factories import write_samples


@pytest.mark.slow
def test_synthesize_flow_logs_the_video_to_mlflow_and_links_it_from_prefect(
        settings, prefect_harness, monkeypatch):
    from prefect.artifacts import Artifact

    from flows.synthesize import synthesize

    monkeypatch.setenv("MLFLOW_TRACKING_URI", settings.mlflow_tracking_uri)
    write_samples(settings, kinds=("speaking",))
    trained = train(settings, "tiny", "speaking", "vector", "both",
                    TrainConfig(model=model_config(hidden_size=16), max_epochs=2,
                                batch_size=16, progress=False))
    mlflow_store.client(settings).set_registered_model_alias(
        trained.model_name, registry.CHAMPION, trained.model_version)

    result = synthesize(text="hello you big", name="flow-test", data_root=settings.data_root)
    assert result.video.is_file() and result.n_frames == 30
    report = json.loads(result.report.read_text())
    assert report["robot_motion"] == f"speaking ({trained.model_name} v{trained.model_version})"
    logged = {a.path for a in mlflow_store.client(settings).list_artifacts(
        trained.run_id, "synthesis/flow-test")}
    assert "synthesis/flow-test/avatar.mp4" in logged
    assert "synthesis/flow-test/pepper_timeline.json" in logged
    summary = Artifact.get("synthesize-summary")
    assert summary is not None and f"/runs/{trained.run_id}" in str(summary.data)
    assert "hello you big" in str(summary.data)
