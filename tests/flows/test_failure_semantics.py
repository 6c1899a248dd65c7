"""Failure semantics of the flows (real Prefect, real tables, real training and MLflow): a flow
with a failed branch ends Failed with every branch in its summary; deterministic errors are
not retried, transient ones are; empty validation/test splits are refused before training."""

from __future__ import annotations

from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass

import pytest
from prefect import flow

import flows.retrain as retrain_module
import tasks.learning.evaluate as evaluate_module
from flows.build_dataset import BuildSummary
from flows.runtime import run_flow
from storage_schemas import io
from storage_schemas.core.errors import ConfigError, InputError, StorageError
from storage_schemas.core.settings import Settings
from tasks.core.retries import is_transient
from tasks.learning.sample_sets import load_samples
from tasks.learning.train import TrainConfig, model_config
from tasks.sources.build_config import BuildConfig
from tests.flows.conftest import tiny_manifest
from tests.models.factories import write_samples

TINY = TrainConfig(model=model_config(hidden_size=8), max_epochs=2, patience=50, batch_size=16,
                   progress=False)


@dataclass(frozen=True)
class _Flaky(Exception):
    transient: bool


def test_only_transient_errors_are_retried() -> None:
    for transient in (ConnectionResetError(), TimeoutError(), BrokenProcessPool(),
                      StorageError("commit lost"), OSError(5, "I/O error"), _Flaky(True)):
        assert is_transient(transient), transient
    for permanent in (InputError("bad video"), ConfigError("bad field"), ValueError("bug"),
                      FileNotFoundError("gone"), KeyError("x"), _Flaky(False)):
        assert not is_transient(permanent), permanent


def test_empty_validation_or_test_split_is_refused_before_training(settings: Settings) -> None:
    write_samples(settings, kinds=("speaking",), per_video=2)
    io.delete_partition("samples", settings, method="vector", kind="speaking", show="tiny",
                        video_id="v5")  # the only test video
    with pytest.raises(InputError, match=r"the test split\(s\) are empty.*about 29 usable videos"):
        load_samples(settings, "tiny", "speaking", "vector", "both")


@pytest.mark.slow
def test_retrain_with_a_failed_evaluation_is_failed(prefect_harness, settings: Settings,
                                                    monkeypatch: pytest.MonkeyPatch,
                                                    tmp_path) -> None:
    write_samples(settings, kinds=("speaking",), per_video=4)

    @flow(name="build-dataset")
    def built(manifest: str, data_root: str | None = None, overrides=None,
              fail_on_branch_error: bool = True) -> BuildSummary:
        return BuildSummary("tiny", (), {})  # the samples above stand for the build

    def broken(*args, **kwargs):
        raise InputError("evaluation broke (the test's doing)")

    monkeypatch.setattr(retrain_module, "build_dataset", built)
    monkeypatch.setattr(evaluate_module, "evaluate", broken)
    # The training settings come from the manifest's [train], as for every retrain.
    manifest = tiny_manifest(tmp_path / "tiny.toml", episodes=1)
    printed = BuildConfig(train=TINY).to_toml()
    manifest.write_text(manifest.read_text() + printed[printed.index("[train]"):])
    state = run_flow(retrain_module.retrain, settings, manifest=str(manifest),
                     kinds=("speaking",), methods=("vector",))
    assert state.is_failed(), state
    assert "evaluate_model[speaking/vector/both]" in state.message
    # trained and registered before the evaluation failed; nothing was promoted
    from tasks.core import mlflow_store
    versions = mlflow_store.client(settings).search_model_versions("")
    assert len(versions) == 1
