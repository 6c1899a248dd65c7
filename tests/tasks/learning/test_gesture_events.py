"""Gesture-level truth: windows get their recorded events, a detector trained on true motion
finds them in the truth and not in a motionless baseline, and evaluation logs it all."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from storage_schemas import io, layout
from storage_schemas.core.settings import Settings
from storage_schemas.core.skeleton import FPS, FRAMES_PER_STEP, MAX_STEPS, N_KEYPOINTS, SKELETON
from tasks.core import mlflow_store
from tasks.learning import gesture_events
from tasks.learning.evaluate import (
    MEAN_POSE,
    MODEL,
    NEAREST_NEIGHBOUR,
    TRUTH,
    build_tables,
    evaluate,
)
from tasks.learning.sample_sets import load_samples
from tasks.learning.train import TrainConfig, model_config, train
from tests.models.factories import SPLIT_OF_VIDEO, make_rows, write_word_model

SHOW = "tiny"
FAST = TrainConfig(model=model_config(hidden_size=32), max_epochs=10, patience=50,
                   batch_size=16, progress=False)


def write_show_with_events(settings: Settings, per_video: int = 16) -> dict[str, list[int]]:
    """Speaking samples whose target raises the right wrist once per window (a Gaussian bump,
    at a random frame), and a truth.json per video recording each raise as a `raise` event of
    the target person; plus events that must be left out (the other person's, a posture, one
    outside every window). Returns each sample's bump frame."""
    write_word_model(settings, SHOW)
    wrist = SKELETON.index("right_wrist")
    frames_of = {}
    for v, video in enumerate(SPLIT_OF_VIDEO):
        rng = np.random.default_rng(50 + v)
        rows = make_rows("speaking", "vector", SHOW, video, per_video, 100 * v)
        events = []
        for row in rows:
            n_frames = row["n_steps"] * FRAMES_PER_STEP
            frame = int(rng.integers(2, n_frames - 1))
            target = np.asarray(row["target_steps"], np.float32).reshape(
                MAX_STEPS * FRAMES_PER_STEP, N_KEYPOINTS, 3)
            bump = np.exp(-0.5 * ((np.arange(n_frames) - frame) / 3.0) ** 2)
            target[:n_frames, wrist, 2] += 1.5 * bump
            row["target_steps"] = target.ravel().tolist()
            frames_of[row["sample_id"]] = frame
            mid = row["start_s"] + frame / FPS
            other = "guest" if row["target_role"] == "host" else "host"
            events += [
                {"role": row["target_role"], "rule": "raise", "start_s": mid - 0.3,
                 "end_s": mid + 0.3},
                {"role": other, "rule": "raise", "start_s": mid - 0.3, "end_s": mid + 0.3},
                {"role": row["target_role"], "rule": "lean_in", "start_s": row["start_s"],
                 "end_s": row["start_s"] + 0.1},
            ]
        events.append({"role": "host", "rule": "raise", "start_s": 9000.0, "end_s": 9000.5})
        io.write_partition("samples", rows, settings, method="vector", kind="speaking",
                           show=SHOW, video_id=video)
        folder = Path(layout.synth_dir(settings, SHOW)) / video
        folder.mkdir(parents=True)
        (folder / gesture_events.TRUTH_FILE).write_text(json.dumps({"events": events}))
    return frames_of


def test_each_window_gets_its_target_persons_moments_at_their_frames(settings):
    frames_of = write_show_with_events(settings, per_video=4)
    test = load_samples(settings, SHOW, "speaking", "vector", "both")["test"]
    found = gesture_events.window_events(settings, SHOW, "speaking", "vector", None, test)
    # one event per window: the other person's raise, the posture and the far one left out
    assert found == [[("raise", frames_of[sample_id])] for sample_id in test.sample_ids]


def test_a_show_without_recorded_events_gets_no_event_scores(settings):
    write_show_with_events(settings, per_video=2)
    (Path(layout.synth_dir(settings, SHOW)) / "v5" / gesture_events.TRUTH_FILE).unlink()
    test = load_samples(settings, SHOW, "speaking", "vector", "both")["test"]
    assert gesture_events.window_events(settings, SHOW, "speaking", "vector", None, test) is None


@pytest.fixture(scope="module")
def evaluated_with_events(tmp_path_factory):
    settings = Settings(data_root=str(tmp_path_factory.mktemp("events") / "data"))
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    write_show_with_events(settings)
    trained = train(settings, SHOW, "speaking", "vector", "both", FAST)
    result = evaluate(settings, trained)
    torch.set_num_threads(previous)
    return settings, trained, result


def test_the_detector_finds_true_gestures_and_none_in_the_still_mean_pose(
        evaluated_with_events):
    _, _, result = evaluated_with_events
    assert set(result.events) == {MODEL, MEAN_POSE, NEAREST_NEIGHBOUR, TRUTH}
    truth, still = result.events[TRUTH].overall, result.events[MEAN_POSE].overall
    assert truth.true == 16  # one raise per test window
    assert truth.recall >= 0.8 and truth.precision >= 0.8
    assert truth.timing_s <= 0.12  # within 3 frames
    assert still.found == 0 and still.recall == 0.0
    # the nearest neighbour moves, but at its own window's time: later or spurious
    neighbour = result.events[NEAREST_NEIGHBOUR].overall
    assert neighbour.timing_s > truth.timing_s and neighbour.precision < truth.precision
    assert result.event_detector["event_detector_rules"] == "raise"


def test_event_scores_are_logged_beside_the_other_test_metrics(evaluated_with_events):
    settings, trained, result = evaluated_with_events
    client = mlflow_store.client(settings)
    run = client.get_run(trained.run_id)
    metrics = run.data.metrics
    assert metrics["test_event_recall"] == pytest.approx(result.events[MODEL].overall.recall)
    assert metrics["test_event_recall_ground_truth"] == pytest.approx(
        result.events[TRUTH].overall.recall)
    assert metrics["test_event_recall_mean_pose"] == 0.0
    assert "test_event_timing_s_ground_truth" in metrics
    assert "test_event_precision_mean_pose" not in metrics  # no detections: undefined
    assert run.data.params["event_detector_threshold"] == result.event_detector[
        "event_detector_threshold"]
    tables = {a.path for a in client.list_artifacts(trained.run_id, "tables")}
    assert {"tables/gesture_events.md", "tables/gesture_events.csv"} <= tables
    again = evaluate(settings, trained)  # the cached detector: the same scores
    assert again.events[MODEL] == result.events[MODEL]
    cached = list(Path(layout.models_dir(settings, layout.EVENTS_DIR)).iterdir())
    assert len(cached) == 1 and (cached[0] / gesture_events.DETECTOR_WEIGHTS).is_file()


def test_a_fresh_fit_of_the_detector_is_the_cached_one_to_the_bit(evaluated_with_events):
    settings, _, _ = evaluated_with_events
    splits = load_samples(settings, SHOW, "speaking", "vector", "both")
    events = {split: gesture_events.window_events(settings, SHOW, "speaking", "vector", None,
                                                  splits[split]) for split in splits}
    fresh = gesture_events.fit_detector(splits["train"], events["train"], splits["val"],
                                        events["val"])
    cached = gesture_events.load_or_fit_detector(settings, splits["train"], events["train"],
                                                 splits["val"], events["val"])
    assert (fresh.rules, fresh.threshold, fresh.history) == \
        (cached.rules, cached.threshold, cached.history)
    for name, value in fresh.model.state_dict().items():
        assert torch.equal(value, cached.model.state_dict()[name]), name


def test_a_lower_threshold_finds_faint_gestures_the_detectors_own_misses(
        evaluated_with_events):
    settings, _, _ = evaluated_with_events
    splits = load_samples(settings, SHOW, "speaking", "vector", "both")
    events = {split: gesture_events.window_events(settings, SHOW, "speaking", "vector", None,
                                                  splits[split]) for split in splits}
    config = gesture_events.EventConfig()
    detector = gesture_events.load_or_fit_detector(settings, splits["train"], events["train"],
                                                   splits["val"], events["val"], config)
    test = splits["test"]
    still = test.target_steps.mean(dim=0, keepdim=True)
    recalls = {}
    for height in (0.1, 0.2, 0.3):  # every raise at a fraction of its height
        faint = still + height * (test.target_steps - still)
        recalls[height] = [gesture_events.event_scores(
            detector, faint, test, events["test"], config, threshold).overall.recall
            for threshold in (None, detector.threshold / 4)]
    assert any(low > scored for scored, low in recalls.values())
    assert all(low >= scored for scored, low in recalls.values())
    assert gesture_events.event_scores(detector, test.target_steps, test, events["test"],
                                       config, threshold=detector.threshold) == \
        gesture_events.event_scores(detector, test.target_steps, test, events["test"], config)


def test_the_report_has_a_gesture_event_table_only_for_shows_that_record_events(
        evaluated_with_events):
    _, _, result = evaluated_with_events
    rows = build_tables([result])["table_vi_gesture_events"][1]
    truth = next(r for r in rows if r["predictor"] == "ground truth" and r["rule"] == "all")
    assert truth["recall"] == result.events[TRUTH].overall.recall and truth["true"] == 16
    without = dataclasses.replace(result, events={})
    assert "table_vi_gesture_events" not in build_tables([without])
