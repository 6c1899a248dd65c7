"""Registry: versions per kind, `champion` moves only on a win on the same test set."""

from __future__ import annotations

import mlflow
import mlflow.pytorch
import pytest
import torch

from models import SpeakingModel
from models.metrics import score
from storage_schemas.core.errors import ConfigError, InputError
from storage_schemas.core.skeleton import N_KEYPOINTS
from tasks.core import mlflow_store
from tasks.learning import registry
from tasks.learning.evaluate import MEAN_POSE, MODEL, evaluate, evaluate_model
from tasks.learning.registry import (
    CHAMPION,
    ChampionGate,
    promote,
    promote_champion,
    record_test_scores,
)
from tasks.learning.sample_sets import load_samples, predict_all
from tasks.learning.served_model import load_network
from tasks.learning.train import TrainConfig, model_config, pip_requirements, train, train_model
from tests.models.factories import write_samples

TINY = TrainConfig(model=model_config(hidden_size=8), max_epochs=3, patience=50,
                   batch_size=32, progress=False)
NAME = "gesturebot-speaking"
# The fixture's 3-epoch model is no better than the mean pose: these tests are about the
# comparison with the champion, so the mean-pose guard is off (tested on its own below).
NO_BASELINE_GUARD = ChampionGate(max_L_vs_mean_pose=None)


@pytest.fixture
def evaluated(settings):
    """One trained + evaluated speaking model (version 1) on the factory data."""
    write_samples(settings, kinds=("speaking",), per_video=8)
    trained = train(settings, "tiny", "speaking", "vector", "both", TINY)
    return trained, evaluate(settings, trained)


def _new_version(settings, method: str = "vector", seed: int = 1) -> str:
    """Log and register an untrained model (a stand-in candidate) and return its version."""
    torch.manual_seed(seed)
    with mlflow_store.start_run(settings, "tiny", run_name="candidate"):
        info = mlflow.pytorch.log_model(SpeakingModel(model_config(hidden_size=8)).eval(),
                                        name="model", serialization_format="pickle",
                                        pip_requirements=pip_requirements())
    tags = {"gesturebot.show": "tiny", "gesturebot.kind": "speaking",
            "gesturebot.method": method, "gesturebot.learning_target": "both"}
    return str(registry.register_model(settings, info.model_uri, "speaking", tags).version)


def test_champion_moves_only_when_the_candidate_wins_and_loads_by_alias(settings, evaluated):
    trained, result = evaluated
    first = promote(settings, NAME, trained.model_version, gate=NO_BASELINE_GUARD)
    assert first.promoted and first.reason == "no champion yet"

    fingerprint, best_L = result.test_fingerprint, result.scores["seq2seq"].L
    worse = _new_version(settings)
    record_test_scores(settings, NAME, worse, fingerprint, best_L + 1.0, 9.0)
    kept = promote(settings, NAME, worse, gate=NO_BASELINE_GUARD)
    assert not kept.promoted and kept.champion_version == trained.model_version
    assert kept.champion_L == pytest.approx(best_L) and "not better" in kept.reason
    client = mlflow_store.client(settings)
    assert str(client.get_model_version_by_alias(NAME, CHAMPION).version) == trained.model_version
    assert "not better" in client.get_model_version(NAME, worse).tags["gesturebot.promotion"]

    better = _new_version(settings, seed=2)
    record_test_scores(settings, NAME, better, fingerprint, best_L / 2, 9.0)
    assert promote(settings, NAME, better, gate=NO_BASELINE_GUARD).promoted
    assert str(client.get_model_version_by_alias(NAME, CHAMPION).version) == better

    mlflow_store.configure(settings)
    model = mlflow.pytorch.load_model(f"models:/{NAME}@{CHAMPION}")
    assert isinstance(model, SpeakingModel)
    test_set = load_samples(settings, "tiny", "speaking", "vector", "both")["test"]
    out = model.generate(test_set.word_vectors[:1], test_set.word_mask[:1])
    assert out.shape == (1, 7, 360) and torch.isfinite(out).all()


def test_a_champion_measured_on_another_test_set_is_rescored_on_the_candidates(
        settings, evaluated):
    trained, result = evaluated
    assert promote(settings, NAME, trained.model_version, gate=NO_BASELINE_GUARD).promoted
    record_test_scores(settings, NAME, trained.model_version, "an older test set", 0.0, 9.0)
    candidate = _new_version(settings)
    record_test_scores(settings, NAME, candidate, result.test_fingerprint, 1e9, 9.0)
    outcome = promote(settings, NAME, candidate, gate=NO_BASELINE_GUARD)
    # the champion's recorded 0.0 is from another test set: it must not be compared
    test_set = load_samples(settings, "tiny", "speaking", "vector", "both")["test"]
    mlflow_store.configure(settings)
    champion = load_network(trained.model_uri)
    expected = score(predict_all(champion, test_set), test_set.target_steps,
                     test_set.step_mask, N_KEYPOINTS).L
    assert outcome.champion_L == pytest.approx(expected) and not outcome.promoted
    assert "re-scored" in outcome.reason


def test_a_champion_of_another_method_is_kept_unless_forced(settings, evaluated):
    trained, result = evaluated
    assert promote(settings, NAME, trained.model_version, gate=NO_BASELINE_GUARD).promoted
    candidate = _new_version(settings, method="global")
    record_test_scores(settings, NAME, candidate, "global test set", 0.001, 9.0)
    outcome = promote(settings, NAME, candidate, gate=NO_BASELINE_GUARD)
    assert not outcome.promoted and "not comparable" in outcome.reason
    assert promote(settings, NAME, candidate, force=True, gate=NO_BASELINE_GUARD).promoted


def test_the_gate_refuses_a_model_no_better_than_standing_still(settings, evaluated):
    trained, result = evaluated
    mean_L = result.scores[MEAN_POSE].L
    record_test_scores(settings, NAME, trained.model_version, result.test_fingerprint,
                       mean_L * 1.01, mean_L, 1.0, 2.0, result.fgd_key)
    refused = promote(settings, NAME, trained.model_version)
    assert not refused.promoted and "not below 1 x the mean pose" in refused.reason
    assert refused.failed_guards and refused.failed_guards[0].startswith("L ")
    fgd_guard = ChampionGate(max_L_vs_mean_pose=None, max_fgd_vs_mean_pose=0.4)
    assert "FGD 1.0000 not below" in promote(settings, NAME, trained.model_version,
                                             gate=fgd_guard).reason
    forced = promote(settings, NAME, trained.model_version, force=True)
    assert forced.promoted and "promoted because force=True" in forced.reason


def test_the_secondary_metric_guards_a_win_in_the_primary(settings, evaluated):
    trained, result = evaluated
    fingerprint = result.test_fingerprint
    record_test_scores(settings, NAME, trained.model_version, fingerprint, 1.0, 9.0, 1.0, 9.0)
    assert promote(settings, NAME, trained.model_version).promoted
    collapsed = _new_version(settings)  # lower L, but a far worse motion distribution
    record_test_scores(settings, NAME, collapsed, fingerprint, 0.9, 9.0, 2.0, 9.0)
    outcome = promote(settings, NAME, collapsed)
    assert not outcome.promoted and "better; guard failed: fgd 2.0000 above 1.1" in outcome.reason
    by_fgd = ChampionGate(primary="fgd")
    moving = _new_version(settings, seed=3)  # lower FGD, L within 10% of the champion's
    record_test_scores(settings, NAME, moving, fingerprint, 1.05, 9.0, 0.5, 9.0)
    assert not promote(settings, NAME, moving).promoted  # not better in L
    chosen = promote(settings, NAME, moving, gate=by_fgd)
    assert chosen.promoted and chosen.primary == "fgd" and "candidate fgd 0.5000" in chosen.reason
    with pytest.raises(ConfigError, match="primary"):
        ChampionGate(primary="S_c")


def test_the_event_recall_guards_a_win_that_loses_the_gestures(settings, evaluated):
    trained, result = evaluated
    fingerprint = result.test_fingerprint
    record_test_scores(settings, NAME, trained.model_version, fingerprint, 1.0, 9.0,
                       test_event_recall=0.6, event_detector_key="d1")
    assert promote(settings, NAME, trained.model_version).promoted
    calmer = _new_version(settings)  # lower L, but it makes far fewer of the gestures
    record_test_scores(settings, NAME, calmer, fingerprint, 0.9, 9.0,
                       test_event_recall=0.4, event_detector_key="d1")
    outcome = promote(settings, NAME, calmer)
    assert not outcome.promoted
    assert "guard failed: event recall 0.400 more than 0.05 below the champion's 0.600" \
        in outcome.reason and outcome.failed_guards
    assert promote(settings, NAME, calmer,
                   gate=ChampionGate(max_event_recall_drop=None)).promoted  # guard off
    # measured by another detector: not comparable, so not applied (and said so)
    other = _new_version(settings, seed=4)
    record_test_scores(settings, NAME, other, fingerprint, 0.8, 9.0,
                       test_event_recall=0.1, event_detector_key="d2")
    moved = promote(settings, NAME, other)
    assert moved.promoted and "event-recall guard not applied" in moved.reason
    close = _new_version(settings, seed=5)  # within the allowed drop
    record_test_scores(settings, NAME, close, fingerprint, 0.7, 9.0,
                       test_event_recall=0.08, event_detector_key="d2")
    assert promote(settings, NAME, close).promoted
    with pytest.raises(ConfigError, match="max_event_recall_drop"):
        ChampionGate(max_event_recall_drop=1.5)


def test_an_unevaluated_version_cannot_be_promoted(settings):
    write_samples(settings, kinds=("speaking",), per_video=2)
    version = _new_version(settings)
    with pytest.raises(InputError, match="evaluate it first"):
        promote(settings, NAME, version)


def test_prefect_tasks_train_evaluate_promote_and_publish_tables(settings, prefect_harness):
    from prefect import flow
    from prefect.artifacts import Artifact

    write_samples(settings, kinds=("speaking",), per_video=8)

    @flow
    def pipeline():
        trained = train_model(settings, "tiny", "speaking", "vector", "both", TINY)
        result = evaluate_model(settings, trained)
        return trained, result, promote_champion(settings, trained.model_name,
                                                 trained.model_version, gate=NO_BASELINE_GUARD)

    trained, result, promotion = pipeline()
    assert promotion.promoted
    # the evaluation's scores are what the registry compares later
    version = mlflow_store.client(settings).get_model_version(trained.model_name,
                                                             trained.model_version)
    assert float(version.tags[registry.TEST_L]) == pytest.approx(result.scores[MODEL].L)
    assert float(version.tags[registry.TEST_L_MEAN_POSE]) == pytest.approx(
        result.scores[MEAN_POSE].L)
    artifact = Artifact.get("tiny-speaking-vector-both-test")
    assert artifact is not None and "mean pose" in str(artifact.data)
    assert Artifact.get("tiny-speaking-vector-both-table-iv") is not None
    # the MLflow run names its Prefect flow and task runs; Prefect links to the MLflow run
    run = mlflow_store.client(settings).get_run(trained.run_id)
    assert run.data.tags[mlflow_store.PREFECT_TASK_RUN_ID]
    assert run.data.tags[mlflow_store.PREFECT_FLOW_RUN_ID]
    link = Artifact.get("mlflow-speaking-vector-both")
    assert link is not None and f"/runs/{trained.run_id}" in str(link.data)

    again, _, _ = pipeline()  # same inputs, config and code: a cache hit, no new run
    assert again.run_id == trained.run_id
    assert len(mlflow_store.client(settings).search_model_versions(f"name='{NAME}'")) == 1
