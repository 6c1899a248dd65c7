"""Evaluation: baselines on the same test set, L / S_c, the paper's tables, MLflow artifacts."""

from __future__ import annotations

import math

import pytest
import torch

from models.metrics import Scores, keypoint_view, score
from storage_schemas import io
from storage_schemas.core.errors import InputError
from storage_schemas.core.skeleton import N_KEYPOINTS, SKELETON
from tasks.core import mlflow_store
from tasks.learning.evaluate import (
    MEAN_POSE,
    MIMICRY,
    MODEL,
    NEAREST_NEIGHBOUR,
    TRUTH,
    EvaluationResult,
    build_tables,
    evaluate,
    mean_pose_baseline,
    mirror_steps,
    nearest_neighbour_baseline,
    report,
    summary_rows,
)
from tasks.learning.fgd import FgdConfig
from tasks.learning.sample_sets import load_samples
from tasks.learning.train import TrainConfig, model_config, train
from tests.models.factories import make_rows, write_samples

FAST = TrainConfig(model=model_config(hidden_size=32), max_epochs=25, patience=50,
                   batch_size=16, progress=False)


def test_mean_pose_is_the_mean_valid_training_frame_held_still(settings):
    write_samples(settings, kinds=("speaking",), per_video=4)
    train_set = load_samples(settings, "tiny", "speaking", "vector", "both")["train"]
    baseline = mean_pose_baseline(train_set, 3)
    assert baseline.shape == (3, 7, 360)
    frames = keypoint_view(train_set.target_steps, N_KEYPOINTS).flatten(3)  # (N, 7, 10, 36)
    valid = frames[train_set.step_mask]  # (n_valid_steps, 10, 36): padding excluded
    expected = valid.reshape(-1, 36).double().mean(0).float()
    torch.testing.assert_close(keypoint_view(baseline, N_KEYPOINTS).flatten(3)[1, 4, 7], expected)


def test_nearest_neighbour_returns_the_target_of_the_closest_words(settings):
    write_samples(settings, kinds=("speaking",), per_video=4)
    data = load_samples(settings, "tiny", "speaking", "vector", "both")
    train_set = data["train"]
    picked = nearest_neighbour_baseline(train_set, train_set.take(torch.tensor([5, 2])))
    torch.testing.assert_close(picked, train_set.target_steps[[5, 2]])  # itself is closest
    test_pick = nearest_neighbour_baseline(train_set, data["test"], chunk=3)
    distances = torch.cdist(data["test"].word_vectors.flatten(1),
                            train_set.word_vectors.flatten(1))
    torch.testing.assert_close(test_pick, train_set.target_steps[distances.argmin(1)])


def test_mirroring_swaps_left_and_right_and_reflects_x_per_method():
    steps = torch.rand(1, 7, 360, generator=torch.Generator().manual_seed(0)) + 0.1
    steps[0, 5:] = 0.0  # padding
    left, right = SKELETON.index("left_wrist"), SKELETON.index("right_wrist")
    head = SKELETON.index("head_top")
    for method, reflect in (("vector", lambda x: -x), ("global", lambda x: 1 - x),
                            ("individual", lambda x: 1 - x)):
        mirrored = keypoint_view(mirror_steps(steps, method), N_KEYPOINTS)
        original = keypoint_view(steps, N_KEYPOINTS)
        torch.testing.assert_close(mirrored[0, 0, 0, left, 0], reflect(original[0, 0, 0, right, 0]))
        torch.testing.assert_close(mirrored[0, 0, 0, left, 1:], original[0, 0, 0, right, 1:])
        torch.testing.assert_close(mirrored[0, 2, 3, head, 0], reflect(original[0, 2, 3, head, 0]))
        assert torch.count_nonzero(mirrored[0, 5:]) == 0  # padding stays zero
        torch.testing.assert_close(mirror_steps(mirror_steps(steps, method), method), steps)


def test_mimicry_is_perfect_when_the_listener_mirrors_the_speaker(settings):
    write_samples(settings, kinds=("listening",), method="global", per_video=4)
    test_set = load_samples(settings, "tiny", "listening", "global", "both")["test"]
    mirrored = mirror_steps(test_set.input_steps, "global")
    mimicry = score(mirrored, test_set.target_steps, test_set.step_mask, N_KEYPOINTS)
    loss = mimicry.L
    assert loss == pytest.approx(0.0)


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    """Both kinds trained on the learnable factory data and evaluated (shared: ~20 s)."""
    from storage_schemas.core.settings import Settings

    settings = Settings(data_root=str(tmp_path_factory.mktemp("evaluate") / "data"))
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    write_samples(settings)
    results = {}
    for kind in ("speaking", "listening"):
        trained = train(settings, "tiny", kind, "vector", "both", FAST)
        results[kind] = (trained, evaluate(settings, trained))
    torch.set_num_threads(previous)
    return settings, results


def test_both_models_beat_the_mean_pose_baseline_on_learnable_data(evaluated):
    _, results = evaluated
    for kind, (_, result) in results.items():
        assert set(result.scores) >= {MODEL, MEAN_POSE, NEAREST_NEIGHBOUR}
        assert result.beats_mean_pose, (kind, result.scores[MODEL].L, result.scores[MEAN_POSE].L)
        assert result.test_samples == 16
    assert MIMICRY in results["listening"][1].scores
    assert MIMICRY not in results["speaking"][1].scores
    mimicry = results["listening"][1].scores[MIMICRY]
    loss = mimicry.L
    assert loss == pytest.approx(0.0, abs=1e-6)


def test_evaluation_is_logged_to_the_training_run_and_the_version(evaluated):
    settings, results = evaluated
    trained, result = results["speaking"]
    client = mlflow_store.client(settings)
    run = client.get_run(trained.run_id)
    assert run.data.metrics["test_L"] == pytest.approx(result.scores[MODEL].L)
    assert run.data.metrics["test_L_mean_pose"] == pytest.approx(result.scores[MEAN_POSE].L)
    tables = {a.path for a in client.list_artifacts(trained.run_id, "tables")}
    assert {"tables/test_summary.md", "tables/test_summary.csv",
            "tables/table_iv_per_keypoint_vector.csv"} <= tables
    plots = {a.path for a in client.list_artifacts(trained.run_id, "plots")}
    assert {"plots/keypoint_vectors.png", "plots/predicted_vs_true.png"} <= plots
    version = client.get_model_version(trained.model_name, trained.model_version)
    assert float(version.tags["gesturebot.test_L"]) == pytest.approx(result.scores[MODEL].L)
    assert version.tags["gesturebot.test_fingerprint"] == result.test_fingerprint


def test_distribution_metrics_sit_beside_L_for_the_model_the_baselines_and_the_truth(
        evaluated):
    settings, results = evaluated
    trained, result = results["listening"]
    assert set(result.distribution) == {MODEL, MEAN_POSE, NEAREST_NEIGHBOUR, MIMICRY, TRUTH}
    truth, mean_pose = result.distribution[TRUTH], result.distribution[MEAN_POSE]
    assert truth.fgd == pytest.approx(0.0, abs=1e-6) and truth.motion.speed_w1 == 0
    # the mean pose never moves and is one window repeated
    assert mean_pose.diversity == pytest.approx(0.0, abs=1e-5)
    assert mean_pose.motion.speed_mean == 0
    assert mean_pose.motion.speed_w1 == pytest.approx(truth.motion.speed_mean, rel=0.05)
    # mimicry is the exact truth on this data: the same features, so FGD 0
    assert result.distribution[MIMICRY].fgd == pytest.approx(0.0, abs=1e-4)
    assert result.distribution[MODEL].fgd < mean_pose.fgd
    rows = {row["predictor"]: row for row in summary_rows(result)}
    assert rows["ground truth"]["FGD"] == pytest.approx(0.0, abs=1e-6)
    assert rows["mean pose"]["diversity"] == pytest.approx(0.0, abs=1e-5)
    assert {"FGD", "diversity", "speed", "speed W1", "accel", "accel W1"} <= set(rows["mean pose"])

    client = mlflow_store.client(settings)
    metrics = client.get_run(trained.run_id).data.metrics
    assert metrics["test_fgd"] == pytest.approx(result.distribution[MODEL].fgd)
    assert metrics["test_fgd_mean_pose"] == pytest.approx(mean_pose.fgd)
    assert metrics["test_diversity_ground_truth"] == pytest.approx(truth.diversity)
    version = client.get_model_version(trained.model_name, trained.model_version)
    assert float(version.tags["gesturebot.test_fgd"]) == pytest.approx(
        result.distribution[MODEL].fgd)
    assert version.tags["gesturebot.fgd_key"] == result.fgd_key

    # the autoencoder was fitted on the training split once, logged as its own run, cached
    runs = client.search_runs([client.get_run(trained.run_id).info.experiment_id],
                              "tags.`gesturebot.fgd_key` = '" + result.fgd_key + "'")
    assert len(runs) == 1 and runs[0].data.params["train_windows"] == "64"
    assert [m.step for m in client.get_metric_history(runs[0].info.run_id, "train_loss")] == \
        list(range(1, FgdConfig().epochs + 1))
    history = client.get_metric_history(runs[0].info.run_id, "train_loss")
    assert history[-1].value < 0.5 * history[0].value  # it learned to reconstruct
    again = evaluate(settings, trained)
    assert again.fgd_key == result.fgd_key
    assert again.distribution[MODEL].fgd == result.distribution[MODEL].fgd
    assert len(client.search_runs([runs[0].info.experiment_id],
                                  "tags.`gesturebot.fgd_key` = '" + result.fgd_key + "'")) == 1


def test_evaluation_uses_exactly_the_samples_the_model_was_trained_on(evaluated):
    settings, results = evaluated
    trained, before = results["speaking"]
    tags = mlflow_store.client(settings).get_model_version(trained.model_name,
                                                            trained.model_version).tags
    assert tags["gesturebot.lineage.samples_version"] == str(trained.lineage.samples_version)
    assert tags["gesturebot.lineage.code_version"] == trained.lineage.code_version
    rows = make_rows("speaking", "vector", "tiny", "v5", 3, seed=99)
    io.write_partition("samples", rows, settings, method="vector", kind="speaking",
                       show="tiny", video_id="v5")  # the test video's samples change
    again = evaluate(settings, trained)  # read at the trained-on version (time travel)
    assert again.test_fingerprint == before.test_fingerprint
    assert pytest.approx(before.scores[MODEL].L) == again.scores[MODEL].L
    io.vacuum("samples", settings, retention_hours=0, dry_run=False)  # old versions' files go
    with pytest.raises(InputError, match=r"no longer holds the rows it was trained on"):
        evaluate(settings, trained)


def test_report_logs_the_four_tables_in_the_papers_layout(evaluated):
    settings, results = evaluated
    outcome = report(settings, "tiny", [r for _, r in results.values()])
    table_i = outcome.tables["table_i_L_by_method"]
    assert list(table_i[0]) == ["dataset", "model", "predictor", "individual", "global",
                                "vector"]
    ours = next(r for r in table_i if r["model"] == "speaking" and "ours" in r["predictor"])
    assert ours["vector"] == pytest.approx(results["speaking"][1].scores[MODEL].L)
    assert math.isnan(ours["individual"])  # not trained: shown as n/a, never invented
    assert "| tiny | speaking | mean pose |" in outcome.markdown
    table_iii = outcome.tables["table_iii_learning_target"]
    assert {"host", "guest", "both"} <= set(table_iii[0])
    table_iv = outcome.tables["table_iv_per_keypoint_vector"]
    assert len(table_iv) == 2 * len(SKELETON)
    assert table_iv[0]["keypoint vector"] == "belly (the center)"
    table_v = outcome.tables["table_v_distribution"]
    listening = [r for r in table_v if r["model"] == "listening"]
    assert [r["predictor"] for r in listening] == ["seq2seq (ours)", "mean pose",
                                                   "nearest neighbour", "mimicry (mirrored)",
                                                   "ground truth"]
    assert listening[0]["FGD"] == pytest.approx(results["listening"][1].distribution[MODEL].fgd)
    assert "| FGD |" in outcome.markdown
    artifacts = {a.path for a in mlflow_store.client(settings).list_artifacts(outcome.run_id,
                                                                          "tables")}
    assert {f"tables/{name}.{ext}" for name in outcome.tables for ext in ("md", "csv")} \
        <= artifacts


def _fake_result(method: str, target: str, value: float) -> EvaluationResult:
    scores = Scores(value, 0.9, 10, 0, (value,) * 12, (0.9,) * 12)
    worse = Scores(value + 1, 0.8, 10, 0, (value + 1,) * 12, (0.8,) * 12)
    return EvaluationResult("run", "show", "speaking", method, target, "m", "1", "fp", 10,
                            {MODEL: scores, MEAN_POSE: worse})


def test_tables_pick_the_papers_setting_for_each_cell():
    results = [_fake_result("vector", "host", 0.3), _fake_result("global", "host", 0.4),
               _fake_result("vector", "guest", 0.5), _fake_result("vector", "both", 0.6),
               _fake_result("individual", "guest", 0.7)]
    tables = {name: rows for name, (_, rows) in build_tables(results).items()}
    ours = tables["table_i_L_by_method"][0]
    assert (ours["vector"], ours["global"], ours["individual"]) == (0.3, 0.4, 0.7)
    row = next(r for r in tables["table_iii_learning_target"]
               if r["metric"] == "L" and "ours" in r["predictor"])
    assert (row["host"], row["guest"], row["both"]) == (0.3, 0.5, 0.6)
    assert {r["method"] for r in tables["table_iv_per_keypoint_vector"]} == {"vector"}
    assert {r["learning target"] for r in tables["table_iv_per_keypoint_vector"]} == {"host"}
    # results without distribution metrics (an older evaluation) show n/a, never a number
    assert math.isnan(tables["table_v_distribution"][0]["FGD"])
