"""Stage `evaluate_model`: the paper's L and S_c on the test split, beside baselines (paper VI-B).

Every model number is reported next to baselines computed on the SAME test samples:

- `mean_pose`: the training-set mean pose of the target (the mean 36-D frame over every valid,
  non-empty training target frame), held still for all steps;
- `nearest_neighbour`: the target steps of the training sample whose input words are closest
  (Euclidean distance between the zero-padded 7 x 360 word-vector matrices; ties -> first
  sample in sample_id order);
- `mimicry` (listening only): the speaker's own steps, mirrored. Both people are in their own
  rotated body frame (paper IV-D: shoulders level, x_l > x_r), so a mirror image swaps every
  left_*/right_* keypoint (SKELETON.mirror_indices) AND reflects x: x -> -x for vector
  normalisation (unit bone vectors), x -> 1 - x for individual/global normalisation (coordinates
  in [0, 1]; for global this reflects about the middle of the training x range). y and z are
  kept. All-zero frames (padding) stay zero.

Metric definitions (which vectors the cosine is over) are in models/metrics.py.

`report` builds the paper's tables across runs: Table I (L) and II (S_c) by normalisation
method x model x show, III by learning target, IV per keypoint vector; each is logged to MLflow
as Markdown + CSV and, in the task, as a Prefect table artifact.
"""

from __future__ import annotations

import dataclasses
import logging
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import mlflow
import torch
from prefect import task
from torch import Tensor

from models.distribution import DistributionScores, distribution_scores
from models.fgd import features
from models.metrics import Scores, keypoint_view, score
from storage_schemas.core.errors import ConfigError, InputError
from storage_schemas.core.settings import Settings
from storage_schemas.core.skeleton import FPS, MAX_STEPS, N_KEYPOINTS, SKELETON
from storage_schemas.core.vocab import (
    BOTH,
    GLOBAL,
    GUEST,
    HOST,
    INDIVIDUAL,
    KINDS,
    LEARNING_TARGETS,
    METHODS,
    VECTOR,
)
from tasks.core import mlflow_store
from tasks.core.caching import stage_cache
from tasks.core.retries import transient_only
from tasks.learning import gesture_events, lineage, registry, served_model
from tasks.learning.determinism import deterministic
from tasks.learning.fgd import FgdAutoencoder, FgdConfig, load_or_fit_autoencoder
from tasks.learning.gesture_events import EventConfig, EventScores
from tasks.learning.sample_sets import SampleSet, load_samples, mirror_steps, predict_all
from tasks.learning.train import TrainResult

log = logging.getLogger(__name__)

MODEL = "seq2seq"
MEAN_POSE = "mean_pose"
NEAREST_NEIGHBOUR = "nearest_neighbour"
MIMICRY = "mimicry"
TRUTH = "ground_truth"
PREDICTOR_LABELS = {MODEL: "seq2seq (ours)", MEAN_POSE: "mean pose",
                    NEAREST_NEIGHBOUR: "nearest neighbour", MIMICRY: "mimicry (mirrored)",
                    TRUTH: "ground truth"}
# The distribution metrics (models/distribution.py) in table order: name -> column label.
DISTRIBUTION_COLUMNS = {"fgd": "FGD", "diversity": "diversity", "speed_mean": "speed",
                        "speed_w1": "speed W1", "acceleration_mean": "accel",
                        "acceleration_w1": "accel W1"}
# Which run fills a table cell when several could: the paper's main setting first.
TARGET_PREFERENCE = (HOST, BOTH, GUEST)
METHOD_PREFERENCE = (VECTOR, GLOBAL, INDIVIDUAL)


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation options."""

    examples: int = 3  # test samples drawn in the predicted-vs-true plot
    batch_size: int = 1024
    neighbour_chunk: int = 512  # test rows per distance matrix (bounds memory)
    fgd: FgdConfig = field(default_factory=FgdConfig)  # the FGD autoencoder (tasks/learning/fgd.py)
    # the gesture-event detector (tasks/learning/gesture_events.py; shows with recorded events)
    events: EventConfig = field(default_factory=EventConfig)

    def __post_init__(self) -> None:
        if self.examples < 0 or self.batch_size < 1 or self.neighbour_chunk < 1:
            raise ConfigError("EvalConfig: examples >= 0, batch_size >= 1 and "
                              f"neighbour_chunk >= 1 needed, got {self}")


@dataclass(frozen=True)
class EvaluationResult:
    """Scores of the model and of each baseline on one test set."""

    run_id: str
    show: str
    kind: str
    method: str
    learning_target: str
    model_name: str
    model_version: str
    test_fingerprint: str
    test_samples: int
    scores: dict[str, Scores] = field(default_factory=dict)  # predictor -> scores
    # predictor -> FGD, diversity, motion statistics; TRUTH holds the test truth's own values
    distribution: dict[str, DistributionScores] = field(default_factory=dict)
    fgd_key: str = ""  # which FGD autoencoder measured `distribution`
    # predictor -> gesture-event recall / precision / timing (TRUTH: the detector's ceiling);
    # empty when the show records no gesture events (tasks/learning/gesture_events.py)
    events: dict[str, EventScores] = field(default_factory=dict)
    event_detector: dict[str, str] = field(default_factory=dict)  # its rules and threshold

    @property
    def beats_mean_pose(self) -> bool:
        return self.scores[MODEL].L < self.scores[MEAN_POSE].L


def mean_pose_baseline(train_set: SampleSet, count: int) -> Tensor:
    """The training mean target frame, repeated: (count, T, S)."""
    frames = keypoint_view(train_set.target_steps, N_KEYPOINTS).flatten(3)  # (N, T, 10, 36)
    valid = train_set.step_mask.unsqueeze(-1) & (frames.abs().sum(-1) > 0)  # (N, T, 10)
    mean = frames[valid].double().mean(dim=0).float()  # (36,)
    steps = mean.repeat(train_set.target_steps.shape[-1] // mean.numel())  # (S,)
    return steps.expand(count, MAX_STEPS, -1).clone()


def nearest_neighbour_baseline(train_set: SampleSet, test_set: SampleSet,
                               chunk: int = 512) -> Tensor:
    """Target steps of the training sample with the closest word vectors: (N_test, T, S)."""
    reference = train_set.word_vectors.flatten(1).double()  # (N_train, T*W)
    picks = []
    for start in range(0, len(test_set), chunk):
        query = test_set.word_vectors[start:start + chunk].flatten(1).double()  # (n, T*W)
        picks.append(torch.cdist(query, reference).argmin(dim=1))  # (n,)
    return train_set.target_steps[torch.cat(picks)]


def mimicry_baseline(test_set: SampleSet, method: str) -> Tensor:
    """The speaker's own steps mirrored (listening only): (N, T, S)."""
    if test_set.input_steps is None:
        raise InputError("mimicry needs the speaker's input_steps (listening samples)")
    return mirror_steps(test_set.input_steps, method)


def score_predictors(model: torch.nn.Module, train_set: SampleSet, test_set: SampleSet,
                     method: str, config: EvalConfig = EvalConfig()) -> dict[str, Tensor]:
    """Predictions (N_test, T, S) of the model and every applicable baseline, by predictor."""
    predictions = {
        MODEL: predict_all(model, test_set, config.batch_size),
        MEAN_POSE: mean_pose_baseline(train_set, len(test_set)),
        NEAREST_NEIGHBOUR: nearest_neighbour_baseline(train_set, test_set,
                                                      config.neighbour_chunk),
    }
    if test_set.input_steps is not None:
        predictions[MIMICRY] = mimicry_baseline(test_set, method)
    return predictions


def _distribution_cells(result: EvaluationResult, predictor: str) -> dict[str, float]:
    found = result.distribution.get(predictor)
    values = found.as_dict() if found else {}
    return {label: values.get(name, float("nan")) for name, label in DISTRIBUTION_COLUMNS.items()}


def summary_rows(result: EvaluationResult) -> list[dict[str, Any]]:
    """One row per predictor: L, S_c and the distribution metrics; last the truth's own
    diversity and motion statistics (L 0, S_c 1, FGD 0 by definition) as the reference."""
    rows = [{"predictor": PREDICTOR_LABELS[name], "L": s.L, "S_c": s.S_c,
             **_distribution_cells(result, name), "samples": s.samples,
             "undefined_S_c": s.undefined_cosines}
            for name, s in result.scores.items()]
    if TRUTH in result.distribution:
        rows.append({"predictor": PREDICTOR_LABELS[TRUTH], "L": 0.0, "S_c": 1.0,
                     **_distribution_cells(result, TRUTH), "samples": result.test_samples,
                     "undefined_S_c": 0})
    return rows


def keypoint_rows(result: EvaluationResult) -> list[dict[str, Any]]:
    """Table IV for one run: per keypoint vector, L and S_c of every predictor."""
    rows = []
    for j, name in enumerate(SKELETON.names):
        row: dict[str, Any] = {"keypoint vector": SKELETON.vector_label(name)}
        for predictor, s in result.scores.items():
            row[f"L {PREDICTOR_LABELS[predictor]}"] = s.keypoint_L[j]
        for predictor, s in result.scores.items():
            row[f"S_c {PREDICTOR_LABELS[predictor]}"] = s.keypoint_S_c[j]
        rows.append(row)
    return rows


def _plot_keypoint_bars(result: EvaluationResult):
    from matplotlib import pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4))
    labels = [SKELETON.vector_label(n) for n in SKELETON.names]
    width = 0.8 / len(result.scores)
    for k, (predictor, s) in enumerate(result.scores.items()):
        ax.bar([i + k * width for i in range(len(labels))], s.keypoint_L, width,
               label=PREDICTOR_LABELS[predictor])
    ax.set_xticks([i + 0.4 - width / 2 for i in range(len(labels))], labels, rotation=60,
                  ha="right", fontsize=7)
    ax.set_ylabel("L per keypoint vector")
    ax.set_title(f"{result.show} {result.kind} ({result.method}): test L per keypoint vector")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def _plot_examples(pred: Tensor, test_set: SampleSet, result: EvaluationResult, count: int):
    """Predicted vs true x/y/z of both wrists over the valid frames of a few test samples."""
    from matplotlib import pyplot as plt

    count = min(count, len(test_set))
    joints = ("left_wrist", "right_wrist")
    fig, axes = plt.subplots(count, len(joints), figsize=(9, 2.4 * count), squeeze=False)
    for row in range(count):
        n_frames = int(test_set.step_mask[row].sum()) * keypoint_view(pred, N_KEYPOINTS).shape[2]
        truth = keypoint_view(test_set.target_steps[row:row + 1],
                              N_KEYPOINTS).flatten(1, 2)[0]  # (70, 12, 3)
        guess = keypoint_view(pred[row:row + 1], N_KEYPOINTS).flatten(1, 2)[0]  # (70, 12, 3)
        for col, joint in enumerate(joints):
            ax = axes[row][col]
            j = SKELETON.index(joint)
            for axis, colour in zip("xyz", ("tab:red", "tab:green", "tab:blue"), strict=True):
                c = "xyz".index(axis)
                ax.plot(truth[:n_frames, j, c], color=colour, label=f"{axis} true")
                ax.plot(guess[:n_frames, j, c], color=colour, linestyle="--",
                        label=f"{axis} predicted")
            ax.set_title(f"{test_set.sample_ids[row]}: {joint}", fontsize=8)
            ax.set_xlabel("frame")
    axes[0][0].legend(fontsize=6, ncol=2)
    fig.suptitle(f"{result.show} {result.kind} ({result.method}): predicted vs true")
    fig.tight_layout()
    return fig


def _log_figure(figure, path: str) -> None:
    mlflow.log_figure(figure, path)
    from matplotlib import pyplot as plt

    plt.close(figure)


def evaluate(settings: Settings, trained: TrainResult,
             config: EvalConfig = EvalConfig()) -> EvaluationResult:
    """Score a trained model and the baselines on its test split; log all to its MLflow run."""
    import matplotlib

    matplotlib.use("Agg")
    # Exactly the samples the model was trained on (its lineage), whatever the table holds now.
    if trained.lineage is None:
        raise InputError(f"{trained.model_uri} records no lineage (trained before it was "
                         "recorded): retrain it before evaluating (train_model)")
    lineage.require_available(settings, trained.lineage, trained.model_uri)
    splits = load_samples(settings, trained.show, trained.kind, trained.method,
                          trained.learning_target, version=trained.lineage.samples_version,
                          prosody=getattr(trained.config.model, "prosody", False))
    test_set = splits["test"]
    if not len(test_set):
        raise InputError(f"samples: no test samples for {trained.show}/{trained.kind}/"
                         f"{trained.method}/{trained.learning_target}: the split has too few "
                         "videos; add videos or change SplitConfig")
    mlflow_store.configure(settings)
    model = served_model.load_network(trained.model_uri)
    autoencoder = load_or_fit_autoencoder(settings, trained.show, splits["train"],
                                          splits["val"], config.fgd)
    # The fit's thread count: CPU kernels split their float sums by thread count, so the
    # same model scored with other threads differs in the last bits (tasks/learning/determinism.py).
    with deterministic(trained.config.num_threads):
        predictions = score_predictors(model, splits["train"], test_set, trained.method, config)
        result = EvaluationResult(
            run_id=trained.run_id, show=trained.show, kind=trained.kind, method=trained.method,
            learning_target=trained.learning_target, model_name=trained.model_name,
            model_version=trained.model_version, test_fingerprint=test_set.fingerprint(),
            test_samples=len(test_set),
            scores={name: score(p, test_set.target_steps, test_set.step_mask, N_KEYPOINTS)
                    for name, p in predictions.items()},
            distribution=score_distributions(predictions, test_set, autoencoder),
            fgd_key=autoencoder.key,
        )
    found = gesture_events.evaluate_events(
        settings, trained.show, trained.kind, trained.method,
        trained.lineage.samples_version, splits, {**predictions, TRUTH: test_set.target_steps},
        config.events)
    if found is not None:
        result = dataclasses.replace(result, events=found.scores,
                                     event_detector=found.params())
    with mlflow_store.start_run(settings, trained.show, run_id=trained.run_id):
        mlflow.log_metrics(test_metrics(result))
        if result.events:
            mlflow.log_params(result.event_detector)
            mlflow_store.log_table(event_rows(result), "gesture_events",
                                   "Gesture events: per rule, true / detected / paired events, "
                                   "recall, precision, timing error (s)")
        mlflow.log_param("test_fingerprint", result.test_fingerprint)
        mlflow.log_params({"fgd_autoencoder_key": autoencoder.key,
                           "fgd_autoencoder_path": autoencoder.path})
        mlflow_store.log_table(summary_rows(result), "test_summary",
                           f"Test L and S_c beside baselines ({result.test_samples} samples)")
        mlflow_store.log_table(keypoint_rows(result), "table_iv_per_keypoint_vector",
                           "Table IV: evaluation per keypoint vector")
        _log_figure(_plot_keypoint_bars(result), "plots/keypoint_vectors.png")
        if config.examples:
            _log_figure(_plot_examples(predictions[MODEL], test_set, result, config.examples),
                        "plots/predicted_vs_true.png")
    model_fgd, mean_fgd = result.distribution[MODEL].fgd, result.distribution[MEAN_POSE].fgd
    events = result.events.get(MODEL)
    registry.record_test_scores(settings, trained.model_name, trained.model_version,
                                result.test_fingerprint, result.scores[MODEL].L,
                                result.scores[MEAN_POSE].L, model_fgd, mean_fgd, result.fgd_key,
                                test_event_recall=None if events is None
                                else events.overall.recall,
                                event_detector_key=result.event_detector.get(
                                    "event_detector_key"))
    return result


def score_distributions(predictions: Mapping[str, Tensor], test_set: SampleSet,
                        autoencoder: FgdAutoencoder) -> dict[str, DistributionScores]:
    """FGD, diversity and motion statistics of every predictor, and of the truth itself."""
    mask, truth = test_set.step_mask, test_set.target_steps
    true_features = features(autoencoder.model, truth, mask)
    scored = {**predictions, TRUTH: truth}
    return {name: distribution_scores(p, truth, mask, features(autoencoder.model, p, mask),
                                      true_features, N_KEYPOINTS, FPS)
            for name, p in scored.items()}


def event_rows(result: EvaluationResult) -> list[dict[str, Any]]:
    """The gesture-event table of one evaluation: per predictor and rule (empty without)."""
    return gesture_events.event_rows(result.events, PREDICTOR_LABELS)


def test_metrics(result: EvaluationResult) -> dict[str, float]:
    """The MLflow metrics of an evaluation: test_<metric> for the model, test_<metric>_<predictor>
    for each baseline and the truth (test_L, test_S_c, test_fgd, test_diversity,
    test_event_recall, ...)."""
    metrics = {}
    for name in dict.fromkeys([*result.scores, *result.distribution, *result.events]):
        suffix = "" if name == MODEL else f"_{name}"
        if name in result.scores:
            metrics[f"test_L{suffix}"] = result.scores[name].L
            metrics[f"test_S_c{suffix}"] = result.scores[name].S_c
        if name in result.distribution:
            for metric, value in result.distribution[name].as_dict().items():
                metrics[f"test_{metric}{suffix}"] = value
        if name in result.events:
            for metric, value in result.events[name].as_dict().items():
                metrics[f"test_{metric}{suffix}"] = value
    return {k: v for k, v in metrics.items() if v == v}  # NaN (undefined) is not logged


# --------------------------------------------------------------------------------------------
# The paper's tables across runs


def _pick(results: Sequence[EvaluationResult], preference: Sequence[str],
          attribute: str) -> EvaluationResult | None:
    for wanted in preference:
        for result in results:
            if getattr(result, attribute) == wanted:
                return result
    return None


def _predictors(results: Sequence[EvaluationResult]) -> list[str]:
    names = dict.fromkeys(name for r in results for name in r.scores)
    return [n for n in PREDICTOR_LABELS if n in names]


def table_methods(results: Sequence[EvaluationResult], metric: str) -> list[dict[str, Any]]:
    """Table I (metric "L") / II ("S_c"): show x model x predictor rows, method columns."""
    rows = []
    for show in dict.fromkeys(r.show for r in results):
        for kind in KINDS:
            runs = [r for r in results if r.show == show and r.kind == kind]
            if not runs:
                continue
            by_method = {m: _pick([r for r in runs if r.method == m], TARGET_PREFERENCE,
                                  "learning_target") for m in METHODS}
            for predictor in _predictors(runs):
                row: dict[str, Any] = {"dataset": show, "model": kind,
                                       "predictor": PREDICTOR_LABELS[predictor]}
                rows.append(row | _score_columns(by_method, predictor, metric))
    return rows


def _score_columns(runs: dict[str, EvaluationResult | None], predictor: str,
                   metric: str) -> dict[str, float]:
    """One table row's cells: `metric` of `predictor` in each column's run (NaN when absent)."""
    cells = {}
    for column, run in runs.items():
        scores = run.scores.get(predictor) if run else None
        cells[column] = getattr(scores, metric) if scores else float("nan")
    return cells


def table_learning_targets(results: Sequence[EvaluationResult]) -> list[dict[str, Any]]:
    """Table III: metric x model x predictor rows, learning-target columns (per show)."""
    rows = []
    for show in dict.fromkeys(r.show for r in results):
        for metric in ("L", "S_c"):
            for kind in KINDS:
                runs = [r for r in results if r.show == show and r.kind == kind]
                if not runs:
                    continue
                by_target = {t: _pick([r for r in runs if r.learning_target == t],
                                      METHOD_PREFERENCE, "method") for t in LEARNING_TARGETS}
                for predictor in _predictors(runs):
                    row: dict[str, Any] = {"dataset": show, "metric": metric, "model": kind,
                                           "predictor": PREDICTOR_LABELS[predictor]}
                    rows.append(row | _score_columns(by_target, predictor, metric))
    return rows


def _preferred_runs(results: Sequence[EvaluationResult]) -> Iterator[EvaluationResult]:
    """Per show and model, the run of the paper's setting (learning target, then method)."""
    for show in dict.fromkeys(r.show for r in results):
        for kind in KINDS:
            runs = [r for r in results if r.show == show and r.kind == kind]
            by_target = _pick(runs, TARGET_PREFERENCE, "learning_target")
            if by_target is not None:
                yield _pick([r for r in runs if r.learning_target == by_target.learning_target],
                            METHOD_PREFERENCE, "method")


def table_keypoint_vectors(results: Sequence[EvaluationResult]) -> list[dict[str, Any]]:
    """Table IV: per keypoint vector L and S_c of each model (paper's setting preferred)."""
    return [{"dataset": run.show, "model": run.kind, "method": run.method,
             "learning target": run.learning_target, **row}
            for run in _preferred_runs(results) for row in keypoint_rows(run)]


def table_distribution(results: Sequence[EvaluationResult]) -> list[dict[str, Any]]:
    """Beyond the paper: L, S_c, FGD, diversity and motion statistics of every predictor and
    the truth, per show and model (the paper's setting preferred, as in Table IV)."""
    return [{"dataset": run.show, "model": run.kind, "method": run.method, **row}
            for run in _preferred_runs(results) for row in summary_rows(run)]


def table_gesture_events(results: Sequence[EvaluationResult]) -> list[dict[str, Any]]:
    """Beyond the paper: gesture-event recall, precision and timing per rule of every predictor
    and the truth, per show and model (the paper's setting preferred; runs with events only)."""
    return [{"dataset": run.show, "model": run.kind, "method": run.method, **row}
            for run in _preferred_runs(results) for row in event_rows(run)]


def build_tables(results: Sequence[EvaluationResult]) -> dict[str, tuple[str, list[dict]]]:
    """The paper's four tables, the distribution table and, where the shows record their
    gestures, the gesture-event table: name -> (title, rows)."""
    events = table_gesture_events(results)
    extra = {"table_vi_gesture_events": (
        "Table VI (beyond the paper): gesture events per rule, recall / precision / timing "
        "error within the tolerance", events)} if events else {}
    return {
        "table_i_L_by_method": ("Table I: normalisation methods by L (lower is better)",
                                table_methods(results, "L")),
        "table_ii_S_c_by_method": ("Table II: normalisation methods by S_c (higher is better)",
                                   table_methods(results, "S_c")),
        "table_iii_learning_target": ("Table III: fixed and flexible learning targets",
                                      table_learning_targets(results)),
        "table_iv_per_keypoint_vector": ("Table IV: evaluation per keypoint vector",
                                         table_keypoint_vectors(results)),
        "table_v_distribution": ("Table V (beyond the paper): FGD, diversity and motion "
                                 "statistics beside L and S_c", table_distribution(results)),
    } | extra


@dataclass(frozen=True)
class ReportResult:
    run_id: str
    markdown: str
    tables: dict[str, list[dict]]  # name -> rows
    titles: dict[str, str]  # name -> title


def report(settings: Settings, show: str,
           results: Sequence[EvaluationResult]) -> ReportResult:
    """Log Tables I-IV for `results` to an `evaluation-report` run in the show's experiment."""
    if not results:
        raise InputError("report: no evaluation results given: evaluate at least one model")
    tables = build_tables(results)
    markdown = "\n".join(mlflow_store.markdown_table(rows, title)
                         for title, rows in tables.values())
    with mlflow_store.start_run(settings, show, run_name="evaluation-report",
                            tags={"gesturebot.report": "tables"}) as run:
        for name, (title, rows) in tables.items():
            mlflow_store.log_table(rows, name, title)
        mlflow.log_text(markdown, "tables/report.md")
        mlflow.log_dict({"runs": [r.run_id for r in results]}, "tables/runs.json")
    return ReportResult(run.info.run_id, markdown, {k: v for k, (_, v) in tables.items()},
                        {k: title for k, (title, _) in tables.items()})


# --------------------------------------------------------------------------------------------
# Prefect tasks


def artifact_key(*parts: str) -> str:
    """A Prefect artifact key (lowercase letters, digits and dashes)."""
    return re.sub(r"[^a-z0-9-]+", "-", "-".join(parts).lower()).strip("-")


def _prefect_rows(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    return [{k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()}
            for row in rows]


@task(name="evaluate_model", retry_condition_fn=transient_only,
      retries=1, retry_delay_seconds=5,
      **stage_cache())
def evaluate_model(settings: Settings, trained: TrainResult,
                   config: EvalConfig = EvalConfig()) -> EvaluationResult:
    """Test-split L / S_c of one trained model beside the baselines (MLflow + Prefect tables)."""
    from prefect import get_run_logger
    from prefect.artifacts import create_table_artifact

    result = evaluate(settings, trained, config)
    key = artifact_key(trained.show, trained.kind, trained.method, trained.learning_target)
    create_table_artifact(key=f"{key}-test", table=_prefect_rows(summary_rows(result)),
                          description=f"{trained.model_uri}: test L and S_c beside baselines")
    create_table_artifact(key=f"{key}-table-iv", table=_prefect_rows(keypoint_rows(result)),
                          description=f"{trained.model_uri}: Table IV per keypoint vector")
    if result.events:
        rows = [{k: (None if isinstance(v, float) and v != v else v) for k, v in row.items()}
                for row in event_rows(result)]  # NaN (no event, no detection) is not JSON
        create_table_artifact(key=f"{key}-gesture-events", table=_prefect_rows(rows),
                              description=f"{trained.model_uri}: gesture events per rule")
    model, mean = result.scores[MODEL], result.scores[MEAN_POSE]
    get_run_logger().info("%s: test L %.4f (mean pose %.4f), S_c %.4f (mean pose %.4f)",
                          trained.model_uri, model.L, mean.L, model.S_c, mean.S_c)
    return result


@task(name="report_evaluation", retry_condition_fn=transient_only,
      retries=1, retry_delay_seconds=5,
      **stage_cache())
def report_evaluation(settings: Settings, show: str,
                      results: list[EvaluationResult]) -> ReportResult:
    """The paper's Tables I-IV over the given evaluations (MLflow + Prefect table artifacts)."""
    from prefect.artifacts import create_table_artifact

    outcome = report(settings, show, results)
    for name, rows in outcome.tables.items():
        create_table_artifact(key=artifact_key(show, name), table=_prefect_rows(rows),
                              description=outcome.titles[name])
    return outcome
