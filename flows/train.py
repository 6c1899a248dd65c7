"""Flow `train`: samples -> one model per (kind, normalisation method) for a learning target.

Each model is its own mapped branch (a failed fit fails only that model); `train_model` is
cached on the samples partitions it reads, its config and its code, and resumes from its last
checkpoint when retried (tasks/learning/train.py).
"""

from __future__ import annotations

from itertools import product

from prefect import flow

from flows.reporting import Outcome, outcomes, publish_summary, raise_if_failed
from flows.runtime import default_task_runner, resolve_settings, results_under_data_root
from storage_schemas.core.settings import Settings
from storage_schemas.core.vocab import BOTH, KINDS
from tasks.core.naming import flow_run_name
from tasks.learning.train import TrainConfig, TrainResult, train_model
from tasks.sources.build_config import RECOMMENDED_TRAIN
from tasks.sources.plan import training_settings

DEFAULT_METHODS = ("vector",)  # the paper's best method (Table II); pass all three to compare
# The README's recommended settings (tasks/sources/build_config.py), as in every build.
DEFAULT_CONFIG = RECOMMENDED_TRAIN


def train_models(settings: Settings, show: str, kinds: tuple[str, ...], methods: tuple[str, ...],
                 learning_target: str, config: TrainConfig
                 ) -> tuple[list[TrainResult | None], list[Outcome]]:
    """Map `train_model` over kinds x methods; failed branches give None."""
    combos = list(product(kinds, methods))
    # Each kind gets its own settings ([train.speaking] / [train.listening]): a change to one
    # kind's settings re-keys that kind's training only.
    futures = [train_model.submit(settings, show, kind, method, learning_target,
                                  config.for_kind(kind))
               for kind, method in combos]
    records = outcomes("train_model", [f"{k}/{m}/{learning_target}" for k, m in combos], futures)
    results = [f.result() if r.ok else None for f, r in zip(futures, records, strict=True)]
    return results, records


@flow(name="train", flow_run_name=flow_run_name, task_runner=default_task_runner())
def train(show: str | None = None, data_root: str | None = None,
          kinds: tuple[str, ...] = KINDS, methods: tuple[str, ...] = DEFAULT_METHODS,
          learning_target: str = BOTH, config: TrainConfig = DEFAULT_CONFIG,
          manifest: str | None = None, overrides: list[str] | None = None
          ) -> list[TrainResult]:
    """Train listening and speaking models of one show; returns the models that trained.

    With `manifest`, the show and the training settings are the manifest's `[train]` (with
    `overrides`, as `--set train.max_epochs=50`), the same settings `retrain` uses; without
    one, `show` is trained with `config` (the README's recommended settings).
    """
    settings = resolve_settings(data_root)
    with results_under_data_root(settings):
        plan = training_settings(show, manifest, overrides or [], config)
        results, records = train_models(settings, plan.show, kinds, methods, learning_target,
                                        plan.config)
        publish_summary("train", records, settings, show=plan.show)
        raise_if_failed("train", records)
        return [r for r in results if r is not None]
