"""Training stage: samples -> tensors, Adam + early stopping, checkpoints and resume, MLflow."""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import mlflow
import mlflow.models
import polars as pl
import pytest
import torch

from models import SpeakingModel
from storage_schemas import io
from storage_schemas.core.errors import ConfigError, InputError
from tasks.core import mlflow_store
from tasks.learning.sample_sets import load_samples, mirrored, predict_all, to_sample_set
from tasks.learning.served_model import load_network
from tasks.learning.train import (
    CHECKPOINT_FILE,
    TrainConfig,
    fit,
    load_checkpoint,
    model_config,
    seeded_model,
    train,
)
from tests.helpers import REPO_ROOT
from tests.models.factories import make_rows, write_samples, write_words

SMALL = TrainConfig(model=model_config(hidden_size=16), max_epochs=4, patience=50,
                    batch_size=16, progress=False)


def test_load_samples_splits_by_video_and_filters_the_learning_target(settings):
    write_samples(settings, kinds=("speaking",))
    both = load_samples(settings, "tiny", "speaking", "vector", "both")
    assert {k: len(v) for k, v in both.items()} == {"train": 64, "val": 16, "test": 16}
    assert both["train"].word_vectors.shape == (64, 7, 360)
    assert both["train"].input_steps is None
    assert list(both["train"].sample_ids) == sorted(both["train"].sample_ids)
    hosts = load_samples(settings, "tiny", "speaking", "vector", "host")
    expected = io.read("samples", settings, kind="speaking", split="train", target_role="host")
    assert set(hosts["train"].sample_ids) == set(expected.get_column("sample_id"))
    assert len(hosts["train"]) == 32


def test_load_samples_explains_missing_data_and_bad_masks(settings):
    with pytest.raises(InputError, match="run build_samples"):
        load_samples(settings, "tiny", "speaking", "vector", "both")
    with pytest.raises(ConfigError, match="learning_target"):
        load_samples(settings, "tiny", "speaking", "vector", "jimmy")
    rows = make_rows("speaking", "vector", "tiny", "v0", 2, seed=0)
    io.write_partition("samples", rows, settings, method="vector", kind="speaking",
                       show="tiny", video_id="v0")
    frame = io.read("samples", settings)
    gap = [True, False, True] + [False] * 4  # padding must be a tail (paper VI-A)
    masks = [gap] + frame.get_column("word_mask").to_list()[1:]
    frame = frame.with_columns(pl.Series("word_mask", masks, dtype=pl.Array(pl.Boolean, 7)))
    with pytest.raises(InputError, match="gap"):
        to_sample_set(frame, "speaking")


def test_train_config_is_validated():
    with pytest.raises(ConfigError, match="learning_rate"):
        TrainConfig(learning_rate=0)
    with pytest.raises(ConfigError, match="batch_size"):
        TrainConfig(batch_size=0)
    assert TrainConfig().learning_rate == 0.01 and TrainConfig().batch_size == 64  # paper


def test_fit_overfits_a_tiny_dataset_to_near_zero_loss(settings):
    write_samples(settings, kinds=("listening",), per_video=4)
    data = load_samples(settings, "tiny", "listening", "vector", "both")
    config = TrainConfig(model=model_config(hidden_size=32), max_epochs=150, patience=150,
                         batch_size=16, progress=False)
    model = seeded_model("listening", config)
    result = fit(model, data["train"], None, config)
    first, last = result.history[0].train_loss, result.history[-1].train_loss
    assert last < 0.05 * first, (first, last)


def test_early_stopping_keeps_the_best_epoch(settings):
    write_samples(settings, kinds=("speaking",), per_video=4)
    data = load_samples(settings, "tiny", "speaking", "vector", "both")
    config = TrainConfig(model=model_config(hidden_size=16), max_epochs=200, patience=2,
                         min_delta=10.0, batch_size=16, progress=False)
    result = fit(seeded_model("speaking", config), data["train"], data["val"], config)
    # min_delta 10 is never met after epoch 1: stop after `patience` more epochs
    assert result.stopped_early and len(result.history) == 3 and result.best_epoch == 1


def test_scheduled_sampling_decays_and_is_reproducible(settings):
    write_samples(settings, kinds=("speaking",), per_video=4)
    data = load_samples(settings, "tiny", "speaking", "vector", "both")
    taught = dataclasses.replace(SMALL, teacher_forcing=1.0, teacher_forcing_epochs=2)
    assert [taught.teacher_probability(e) for e in (1, 2, 3, 9)] == [1.0, 0.5, 0.0, 0.0]
    runs = [fit(seeded_model("speaking", c), data["train"], data["val"], c).history
            for c in (taught, taught, SMALL)]
    assert [r.train_loss for r in runs[0]] == [r.train_loss for r in runs[1]]
    assert runs[0][0].train_loss != runs[2][0].train_loss  # the teacher changed epoch 1
    with pytest.raises(ConfigError, match="teacher_forcing"):
        TrainConfig(teacher_forcing=1.5)


def test_mirror_augmentation_doubles_the_training_samples(settings):
    write_samples(settings, kinds=("listening",), per_video=4)
    config = dataclasses.replace(SMALL, mirror_augment=True, max_epochs=2)
    result = train(settings, "tiny", "listening", "vector", "both", config)
    params = mlflow_store.client(settings).get_run(result.run_id).data.params
    assert params["train_samples"] == "16" and params["train_samples_fitted"] == "32"
    data = load_samples(settings, "tiny", "listening", "vector", "both")
    mirrored_set = mirrored(data["train"], "vector")
    assert mirrored_set.sample_ids[0].endswith("~mirror")
    torch.testing.assert_close(mirrored(mirrored_set, "vector").target_steps,
                               data["train"].target_steps)


def test_a_word_timing_model_reads_each_words_step_from_the_words_table(settings):
    write_samples(settings, kinds=("speaking",), per_video=4)
    timed = dataclasses.replace(SMALL, model=model_config(hidden_size=16, word_timing=True),
                                max_epochs=2)
    # without the words' times a word-timing model is refused, a plain one is not
    assert load_samples(settings, "tiny", "speaking", "vector", "both")["train"].word_steps \
        is None
    with pytest.raises(InputError, match="word timing needs each word's time"):
        train(settings, "tiny", "speaking", "vector", "both", timed)
    write_words(settings, per_video=4, late=1)
    data = load_samples(settings, "tiny", "speaking", "vector", "both")
    steps, mask = data["train"].word_steps, data["train"].word_mask
    n = mask.sum(dim=1)
    for row in range(len(steps)):  # word j in step j + 1, the last word in the last step
        k = int(n[row])
        want = [min(j + 1, k - 1) if k > 1 else 0 for j in range(k)] + [-1] * (7 - k)
        assert steps[row].tolist() == want
    result = train(settings, "tiny", "speaking", "vector", "both", timed)
    assert load_network(result.model_uri).config.word_timing
    params = mlflow_store.client(settings).get_run(result.run_id).data.params
    assert params["model.word_timing"] == "True"


def test_a_word_onset_model_reads_where_in_its_step_each_word_starts_and_ends(settings):
    write_samples(settings, kinds=("speaking",), per_video=4)
    onsets = dataclasses.replace(SMALL, model=model_config(hidden_size=16, word_onsets=True),
                                 max_epochs=2)
    with pytest.raises(InputError, match="word onsets needs each word's time"):
        train(settings, "tiny", "speaking", "vector", "both", onsets)
    write_words(settings, per_video=4, late=1)
    data = load_samples(settings, "tiny", "speaking", "vector", "both")["train"]
    mask = data.word_mask
    # each word lasts 0.2 s around its step's middle: frames 2.5 to 7.5 of its step
    torch.testing.assert_close(data.word_times[..., 0][mask],
                               10.0 * data.word_steps[mask].float() + 2.5)
    torch.testing.assert_close(data.word_times[..., 1][mask],
                               10.0 * data.word_steps[mask].float() + 7.5)
    assert (data.word_times[~mask] == -1).all()
    result = train(settings, "tiny", "speaking", "vector", "both", onsets)
    network = load_network(result.model_uri)
    assert network.config.word_onsets
    batch = data.take(torch.arange(4))
    shifted = dataclasses.replace(batch, word_times=batch.word_times + 3.0)
    assert not torch.allclose(predict_all(network, batch), predict_all(network, shifted))


def test_a_role_input_model_reads_whose_motion_each_sample_is(settings):
    write_samples(settings, kinds=("speaking",), per_video=4)
    data = load_samples(settings, "tiny", "speaking", "vector", "both")["train"]
    assert set(data.roles.tolist()) == {0, 1}  # host 0, guest 1 (vocab.ROLES)
    hosts = load_samples(settings, "tiny", "speaking", "vector", "host")["train"]
    assert set(hosts.roles.tolist()) == {0}
    config = dataclasses.replace(SMALL, model=model_config(hidden_size=16, role_input=True),
                                 max_epochs=2)
    result = train(settings, "tiny", "speaking", "vector", "both", config)
    network = load_network(result.model_uri)
    batch = data.take(torch.arange(4))
    as_guest = dataclasses.replace(batch, roles=torch.ones(4, dtype=torch.int64))
    assert not torch.allclose(predict_all(network, batch), predict_all(network, as_guest))


def test_each_kind_trains_with_its_own_settings(settings):
    write_samples(settings, kinds=("speaking",), per_video=4)
    config = SMALL.with_kind("speaking", max_epochs=1, model=model_config(hidden_size=8))
    assert config.for_kind("listening") == SMALL  # listening keeps [train]
    result = train(settings, "tiny", "speaking", "vector", "both", config)
    params = mlflow_store.client(settings).get_run(result.run_id).data.params
    assert params["max_epochs"] == "1" and params["model.hidden_size"] == "8"
    assert "speaking" not in params and "listening" not in params
    with pytest.raises(ConfigError, match="kind 'talking' is unknown"):
        config.for_kind("talking")


def test_fit_resumes_after_a_crash_bit_identical_to_an_uninterrupted_run(settings, tmp_path):
    write_samples(settings, kinds=("speaking",), per_video=4)
    data = load_samples(settings, "tiny", "speaking", "vector", "both")
    reference = seeded_model("speaking", SMALL)
    expected = fit(reference, data["train"], data["val"], SMALL)

    def crash(record):
        if record.epoch == 3:
            raise RuntimeError("power cut")

    checkpoint = tmp_path / "run" / CHECKPOINT_FILE
    with pytest.raises(RuntimeError, match="power cut"):
        fit(seeded_model("speaking", SMALL), data["train"], data["val"], SMALL, checkpoint,
            on_epoch=crash, meta={"key": "k"})
    assert len(load_checkpoint(checkpoint)["history"]) == 2  # epoch 3 never checkpointed

    resumed_model = seeded_model("speaking", SMALL)
    resumed = fit(resumed_model, data["train"], data["val"], SMALL, checkpoint,
                  meta={"key": "k"})
    assert resumed.resumed_from == 2
    assert [r.epoch for r in resumed.history] == [1, 2, 3, 4]
    assert [r.train_loss for r in resumed.history] == [r.train_loss for r in expected.history]
    for name, value in reference.state_dict().items():
        assert torch.equal(value, resumed_model.state_dict()[name]), name

    other = fit(seeded_model("speaking", SMALL), data["train"], data["val"], SMALL, checkpoint,
                meta={"key": "another run"})
    assert other.resumed_from == 0  # a checkpoint of other inputs is never resumed


def test_train_tracks_registers_and_logs_a_model_that_loads_as_its_class(settings):
    from matplotlib import pyplot as plt

    write_samples(settings, kinds=("speaking",))
    open_before = set(plt.get_fignums())
    result = train(settings, "tiny", "speaking", "vector", "both", SMALL)
    assert set(plt.get_fignums()) <= open_before  # the loss curve is logged, then released
    client = mlflow_store.client(settings)
    run = client.get_run(result.run_id)
    assert run.info.status == "FINISHED"
    assert client.get_experiment(run.info.experiment_id).name == "gesturebot/tiny"
    params = run.data.params
    assert params["learning_rate"] == "0.01" and params["model.hidden_size"] == "16"
    assert params["dataset_fingerprint"] == io.fingerprint(
        "samples", settings, method="vector", kind="speaking", show="tiny")
    assert [m.step for m in client.get_metric_history(result.run_id, "val_L")] == [1, 2, 3, 4]
    artifacts = {a.path for a in client.list_artifacts(result.run_id, "plots")}
    assert "plots/loss_curve.png" in artifacts
    assert str(settings.data_root) in run.info.artifact_uri  # artifacts under the data root

    assert result.model_uri == "models:/gesturebot-speaking/1"
    version = client.get_model_version("gesturebot-speaking", "1")
    assert version.tags["gesturebot.method"] == "vector" and version.run_id == result.run_id
    mlflow_store.configure(settings)
    model = load_network(result.model_uri)
    assert isinstance(model, SpeakingModel) and model.config.hidden_size == 16
    # a self-contained pyfunc: text in, motion + a Pepper timeline out, no data root needed
    logged = mlflow.models.get_model_info(result.model_uri)
    assert logged.name == "gesturebot-speaking" and logged.signature.inputs.input_names() == \
        ["text"]
    assert version.description.startswith("gesturebot speaking model")
    run = client.get_run(result.run_id)
    inputs = {next(t.value for t in d.tags if t.key == "mlflow.data.context"): d.dataset.name
              for d in run.inputs.dataset_inputs}
    assert inputs["train"] == "samples/tiny/speaking/vector/train" and set(inputs) == {
        "train", "val", "test"}
    assert {d.dataset.source_type for d in run.inputs.dataset_inputs} == {"delta_table"}
    data = load_samples(settings, "tiny", "speaking", "vector", "both")
    assert predict_all(model, data["test"]).shape == (16, 7, 360)

    # Whether to train at all is the cache contract's decision (train_model); called again
    # directly, train resumes the finished checkpoint: no epoch reruns, the same MLflow run.
    again = train(settings, "tiny", "speaking", "vector", "both", SMALL)
    assert again.run_id == result.run_id and again.metrics == result.metrics
    assert [m.step for m in client.get_metric_history(result.run_id, "val_L")] == [1, 2, 3, 4]
    assert version.tags["gesturebot.lineage.samples_fingerprint"] == params[
        "dataset_fingerprint"]


_TRAIN_SCRIPT = """
import sys
import torch
torch.set_num_threads(1)
from storage_schemas.core.settings import Settings
from tests.tasks.learning.test_train import KILL_CONFIG
from tasks.learning.train import train
train(Settings(data_root=sys.argv[1]), "tiny", "speaking", "vector", "both", KILL_CONFIG)
"""
KILL_CONFIG = TrainConfig(model=model_config(hidden_size=16), max_epochs=120, patience=500,
                          batch_size=16, progress=False)


@pytest.mark.slow
def test_a_killed_training_resumes_from_its_last_epoch_in_the_same_run(settings):
    write_samples(settings, kinds=("speaking",), per_video=4)
    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT)}
    process = subprocess.Popen([sys.executable, "-c", _TRAIN_SCRIPT, settings.data_root],
                               cwd=REPO_ROOT, env=env)
    checkpoints = Path(settings.data_root) / "checkpoints"
    deadline = time.monotonic() + 120
    saved = None
    try:
        while time.monotonic() < deadline and process.poll() is None:
            found = list(checkpoints.glob(f"*/{CHECKPOINT_FILE}"))
            saved = load_checkpoint(found[0]) if found else None
            if saved is not None and len(saved["history"]) >= 2:
                process.send_signal(signal.SIGKILL)
                break
            time.sleep(0.05)
    finally:
        process.kill()
        process.wait()
    assert saved is not None and process.returncode == -signal.SIGKILL, "not killed mid-run"
    done_before = len(saved["history"])
    assert 2 <= done_before < KILL_CONFIG.max_epochs

    result = train(settings, "tiny", "speaking", "vector", "both", KILL_CONFIG)
    assert result.run_id == saved["meta"]["run_id"]  # the same MLflow run continues
    assert result.metrics["epochs"] == KILL_CONFIG.max_epochs
    client = mlflow_store.client(settings)
    steps = {m.step for m in client.get_metric_history(result.run_id, "train_loss")}
    assert steps == set(range(1, KILL_CONFIG.max_epochs + 1))
    assert client.get_run(result.run_id).info.status == "FINISHED"
