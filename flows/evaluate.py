"""Flow `evaluate`: test-split L / S_c of every trained model beside the baselines, then the
paper's Tables I-IV (MLflow + Prefect table artifacts).

The models come from `train_models`, which is cached: on a show that was trained already it
returns the existing models without fitting, so `evaluate` can run on its own.
"""

from __future__ import annotations

from prefect import flow

from flows.reporting import Outcome, outcomes, publish_summary, raise_if_failed
from flows.runtime import default_task_runner, resolve_settings, results_under_data_root
from flows.train import DEFAULT_CONFIG, DEFAULT_METHODS, train_models
from storage_schemas.core.settings import Settings
from storage_schemas.core.vocab import BOTH, KINDS
from tasks.core.naming import flow_run_name
from tasks.learning.evaluate import EvalConfig, EvaluationResult, evaluate_model, report_evaluation
from tasks.learning.train import TrainConfig, TrainResult
from tasks.sources.plan import training_settings

DEFAULT_EVAL = EvalConfig()


def evaluate_models(settings: Settings, show: str, trained: list[TrainResult],
                    config: EvalConfig) -> tuple[list[EvaluationResult], list[Outcome]]:
    """Map `evaluate_model` over the trained models, then report the paper's tables."""
    futures = [evaluate_model.submit(settings, t, config) for t in trained]
    records = outcomes("evaluate_model", [f"{t.kind}/{t.method}/{t.learning_target}"
                                          for t in trained], futures)
    results = [f.result() for f, r in zip(futures, records, strict=True) if r.ok]
    if results:
        report = report_evaluation.submit(settings, show, results)
        records += outcomes("report_evaluation", [show], [report])
    return results, records


@flow(name="evaluate", flow_run_name=flow_run_name, task_runner=default_task_runner())
def evaluate(show: str | None = None, data_root: str | None = None,
             kinds: tuple[str, ...] = KINDS, methods: tuple[str, ...] = DEFAULT_METHODS,
             learning_target: str = BOTH, config: TrainConfig = DEFAULT_CONFIG,
             eval_config: EvalConfig = DEFAULT_EVAL, manifest: str | None = None,
             overrides: list[str] | None = None) -> list[EvaluationResult]:
    """Evaluate the show's models (training any that are missing) on the test split.

    The models are those trained with the manifest's `[train]` settings when `manifest` is
    given (as `train` and `retrain` read them), else with `config`.
    """
    settings = resolve_settings(data_root)
    with results_under_data_root(settings):
        plan = training_settings(show, manifest, overrides or [], config)
        trained, records = train_models(settings, plan.show, kinds, methods, learning_target,
                                        plan.config)
        results, more = evaluate_models(settings, plan.show, [t for t in trained if t],
                                        eval_config)
        publish_summary("evaluate", [*records, *more], settings, show=plan.show)
        raise_if_failed("evaluate", [*records, *more])
        return results
