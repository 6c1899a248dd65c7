"""Flow `retrain` (scheduled): incremental build + train + evaluate + promote when better.

The build is incremental by caching: only new or changed videos are processed. Every trained
model is registered as a new version; `promote_champion` moves the `champion` alias to it only
when it beats the current champion on the same test set (tasks/learning/registry.py).
"""

from __future__ import annotations

from prefect import flow

from flows.build_dataset import build_dataset
from flows.evaluate import DEFAULT_EVAL, evaluate_models
from flows.reporting import outcomes, publish_summary, raise_if_failed
from flows.runtime import default_task_runner, resolve_settings, results_under_data_root
from flows.train import DEFAULT_METHODS, train_models
from storage_schemas.core.vocab import BOTH, KINDS
from tasks.core.naming import flow_run_name
from tasks.learning.evaluate import EvalConfig
from tasks.learning.registry import PromotionResult, promote_champion
from tasks.sources.plan import load_manifest


@flow(name="retrain", flow_run_name=flow_run_name, task_runner=default_task_runner())
def retrain(manifest: str, data_root: str | None = None, overrides: list[str] | None = None,
            kinds: tuple[str, ...] = KINDS, methods: tuple[str, ...] = DEFAULT_METHODS,
            learning_target: str = BOTH,
            eval_config: EvalConfig = DEFAULT_EVAL) -> list[PromotionResult]:
    """Build the show incrementally, train, evaluate, and promote only the models that win.

    The training settings are the manifest's `[train]` (the README's recommended ones where
    it says nothing), with `overrides` applied, as for the build.
    """
    settings = resolve_settings(data_root)
    with results_under_data_root(settings):
        config = load_manifest(manifest, overrides or []).config.train
        # A failed video must not stop the retraining: its branch is in the build's summary.
        built = build_dataset(manifest, data_root, overrides, fail_on_branch_error=False)
        trained, records = train_models(settings, built.show, kinds, methods, learning_target,
                                        config)
        models = [t for t in trained if t]
        evaluated, more = evaluate_models(settings, built.show, models, eval_config)
        # Only evaluated models have a test score to compare with the champion.
        promotions = [promote_champion.submit(settings, e.model_name, e.model_version)
                      for e in evaluated]
        records += [*more, *outcomes("promote_champion",
                                     [f"{e.model_name}/v{e.model_version}" for e in evaluated],
                                     promotions)]
        publish_summary("retrain", [*built.outcomes, *records], settings, show=built.show)
        # Failed when any branch failed (a video, a training, an evaluation): promotions that
        # happened are kept, and the summary lists every branch.
        raise_if_failed("retrain", [*built.outcomes, *records])
        return [f.result() for f in promotions if f.state.is_completed()]
