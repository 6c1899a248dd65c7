"""Stage `train_model`: fit a listening or speaking model on the `samples` table (paper VI-A).

Paper values as defaults: Adam, learning rate 0.01, batch size 64, the eq. (3) loss. Instead
of the paper's fixed 40000 epochs, training stops early when the validation L (eq. 4) has not
improved by `min_delta` for `patience` epochs, and the best epoch's weights are kept.

Reproducible: the model is initialised from `seed`, batches are shuffled by a generator seeded
from it, and deterministic algorithms are switched on for the duration of the fit (CPU).

Crash-safe: after every epoch the whole training state (weights, optimizer, shuffling
generator, early-stopping counters, history, the MLflow run id) is written atomically to
``<data root>/checkpoints/<run key>/last.pt``. Calling `train` again with the same inputs
finds it and continues from the next epoch in the same MLflow run; the run key is a hash of the
data fingerprint, the config and the code, so changed inputs never resume a stale state. The
resumed fit is bit-identical to an uninterrupted one.

Tracked in MLflow (tasks/core/mlflow_store.py): every config field as a param, the samples
fingerprint,
per-epoch train loss / validation L and S_c, the loss curve, and the best model logged with
a self-contained MLflow pyfunc model (text -> motion + Pepper timeline, with its word vectors,
statistics, signature and input example; tasks/learning/served_model.py), registered with a
description (tasks/learning/registry.py). The train/val/test samples are the run's datasets
(`mlflow.log_input`), and inside a Prefect run the MLflow run is tagged with the flow and task
run (and the task publishes a link to the MLflow run).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mlflow
import numpy as np
import torch
from prefect import task
from torch import Tensor, nn

from models.losses import seq2seq_loss
from models.metrics import score
from models.seq2seq import build_model
from storage_schemas import files, io, layout
from storage_schemas.core.settings import Settings
from storage_schemas.core.skeleton import N_KEYPOINTS
from storage_schemas.core.vocab import KINDS
from tasks.core import mlflow_store
from tasks.core.caching import code_version, stage_cache
from tasks.core.progress import Progress
from tasks.core.retries import transient_only
from tasks.learning import lineage, registry, served_model
from tasks.learning.determinism import deterministic, seeded_global_rng
from tasks.learning.sample_sets import (
    SampleSet,
    check_choices,
    concatenated,
    load_samples,
    mirrored,
    predict,
    predict_all,
)
from tasks.learning.train_config import TrainConfig
from tasks.learning.train_config import model_config as model_config  # re-exported

log = logging.getLogger(__name__)

CHECKPOINT_FILE = "last.pt"


@dataclass(frozen=True)
class TrainResult:
    """What `train` produced: the MLflow run, the registered model version and its metrics."""

    run_id: str
    experiment_id: str
    model_uri: str  # models:/<name>/<version>
    model_name: str
    model_version: str
    show: str
    kind: str
    method: str
    learning_target: str
    dataset_fingerprint: str
    metrics: dict[str, float]
    checkpoint_dir: str
    config: TrainConfig
    lineage: lineage.Lineage | None = None  # what it was trained with (tasks/learning/lineage)

    def stale_reason(self, settings: Settings) -> str | None:
        """Why this result no longer names a registered model (the cache record's output)."""
        from mlflow.exceptions import MlflowException

        try:
            mlflow_store.client(settings).get_model_version(self.model_name, self.model_version)
        except MlflowException:
            return f"registered model {self.model_uri} is gone"
        return None


@dataclass(frozen=True)
class EpochRecord:
    epoch: int  # 1-based
    train_loss: float
    val_L: float
    val_S_c: float
    monitored: float  # the value early stopping watches (val_L, or train_loss without val)
    improved: bool
    seconds: float
    samples_per_s: float


@dataclass
class FitResult:
    history: list[EpochRecord]
    best_epoch: int
    best_state: dict[str, Tensor]
    stopped_early: bool
    resumed_from: int  # epochs already done when this call started (0: fresh)


def seeded_model(kind: str, config: TrainConfig) -> nn.Module:
    """A fresh model initialised from `config.seed`; the global RNG is left as it was."""
    with seeded_global_rng(config.seed):
        return build_model(kind, config.model)


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """Write `state` atomically: a kill mid-write leaves the previous checkpoint intact."""
    path.parent.mkdir(parents=True, exist_ok=True)
    temp = path.with_name(f"{layout.TEMP_PREFIX}{path.name}")
    torch.save(state, temp)
    os.replace(temp, path)


def load_checkpoint(path: Path) -> dict[str, Any] | None:
    if not path.exists():
        return None
    return torch.load(path, weights_only=True)


def fit(
    model: nn.Module,
    train_set: SampleSet,
    val_set: SampleSet | None,
    config: TrainConfig,
    checkpoint_path: Path | None = None,
    *,
    on_epoch: Callable[[EpochRecord], None] | None = None,
    meta: dict[str, Any] | None = None,
    on_checkpoint: Callable[[Path], None] | None = None,
) -> FitResult:
    """Train `model` in place with Adam and early stopping; checkpoint after every epoch.

    A checkpoint at `checkpoint_path` whose `meta` equals `meta` is resumed. `on_epoch` runs
    after each epoch, before that epoch's checkpoint is written (an exception there leaves
    the previous epoch's checkpoint as the resume point); `on_checkpoint(path)` after it is
    written (train() hands it to the object store from there).
    """
    optimizer = torch.optim.Adam(model.parameters(), lr=config.learning_rate)
    generator = torch.Generator().manual_seed(config.seed)
    monitor_val = val_set is not None and len(val_set) > 0
    if not monitor_val:
        log.warning("no validation samples: early stopping watches the training loss instead")
    history: list[EpochRecord] = []
    best_value, best_epoch, bad_epochs = float("inf"), 0, 0
    best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}

    saved = load_checkpoint(checkpoint_path) if checkpoint_path and config.resume else None
    if saved is not None and saved["meta"] == (meta or {}):
        model.load_state_dict(saved["model"])
        optimizer.load_state_dict(saved["optimizer"])
        generator.set_state(saved["generator"])
        history = [EpochRecord(**r) for r in saved["history"]]
        best_value, best_epoch = saved["best_value"], saved["best_epoch"]
        bad_epochs, best_state = saved["bad_epochs"], saved["best_state"]
        log.info("resuming %s after epoch %d", checkpoint_path, len(history))
    resumed_from = len(history)
    stopped = bool(history) and bad_epochs >= config.patience

    # Epochs in the run log and a progress artifact (tasks/core/progress.py), not a terminal
    # bar: two trainings on one worker stay readable, and the UI shows how far each is.
    progress = Progress(f"train {model.KIND}", total=config.max_epochs, unit="epochs",
                        done=resumed_from) if config.progress else None
    with deterministic(config.num_threads):
        for epoch in range(resumed_from + 1, config.max_epochs + 1):
            if stopped:
                break
            started = time.perf_counter()
            model.train()
            total = 0.0
            teaching = config.teacher_probability(epoch)
            # Seeded per epoch: a resumed fit draws the same teacher masks.
            coin = torch.Generator().manual_seed(config.seed * 100_003 + epoch)
            for index in torch.randperm(len(train_set), generator=generator).split(
                    config.batch_size):
                batch = train_set.take(index)
                teacher = (torch.rand(batch.step_mask.shape, generator=coin) < teaching
                           if teaching > 0 else None)
                loss = seq2seq_loss(predict(model, batch, teacher), batch.target_steps,
                                    batch.step_mask)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                loss = loss.detach()
                if config.grad_clip_norm is not None:
                    nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip_norm)
                optimizer.step()
                total += loss.item() * len(index)
            train_loss = total / len(train_set)
            seconds = time.perf_counter() - started
            if monitor_val:
                val_scores = score(predict_all(model, val_set, config.eval_batch_size),
                                   val_set.target_steps, val_set.step_mask, N_KEYPOINTS)
                val_L, val_S_c = val_scores.L, val_scores.S_c
            else:
                val_L = val_S_c = float("nan")
            monitored = val_L if monitor_val else train_loss
            improved = monitored < best_value - config.min_delta
            if improved:
                best_value, best_epoch, bad_epochs = monitored, epoch, 0
                best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
            else:
                bad_epochs += 1
            record = EpochRecord(epoch, train_loss, val_L, val_S_c, monitored, improved,
                                 seconds, len(train_set) / seconds)
            history.append(record)
            stopped = bad_epochs >= config.patience
            if on_epoch is not None:
                on_epoch(record)
            if checkpoint_path is not None:
                save_checkpoint(checkpoint_path, {
                    "meta": meta or {}, "model": model.state_dict(),
                    "optimizer": optimizer.state_dict(), "generator": generator.get_state(),
                    "history": [dataclasses.asdict(r) for r in history], "best_value": best_value,
                    "best_epoch": best_epoch, "bad_epochs": bad_epochs,
                    "best_state": best_state,
                })
                if on_checkpoint is not None:
                    on_checkpoint(checkpoint_path)
            if progress is not None:
                progress.advance(1, f"epoch {epoch}: train_loss {train_loss:.4f}, val_L "
                                    f"{val_L:.4f}, best {best_value:.4f} at epoch {best_epoch}"
                                    + ("; early stop" if stopped else ""))
    if progress is not None:
        progress.close()
    return FitResult(history, best_epoch, best_state, stopped, resumed_from)


def run_key(show: str, kind: str, method: str, learning_target: str, config: TrainConfig,
            dataset_fingerprint: str) -> str:
    """12 hex digits naming one training (inputs + config + code): its checkpoint folder."""
    payload = {"show": show, "kind": kind, "method": method, "target": learning_target,
               "config": config.run_key_fields(), "data": dataset_fingerprint,
               "code": code_version(__name__)}
    digest = hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()
    return digest[:layout.RUN_KEY_CHARS]


def pip_requirements() -> list[str]:
    """What a logged model needs besides gesturebot itself (explicit: inference costs ~17 s)."""
    return [f"torch=={torch.__version__.split('+')[0]}", f"numpy=={np.__version__}"]


def _plot_loss_curve(history: list[EpochRecord], title: str):
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    epochs = [r.epoch for r in history]
    ax.plot(epochs, [r.train_loss for r in history], label="train loss (eq. 3)")
    ax.plot(epochs, [r.val_L for r in history], label="validation L (eq. 4)")
    ax.set_xlabel("epoch")
    ax.set_ylabel("mean step error norm")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    return fig


def _close_figure(figure) -> None:
    """Release a figure from pyplot's registry (`clear()` keeps it there: a worker that trains
    on a schedule would hold every loss curve it ever drew)."""
    from matplotlib import pyplot as plt

    plt.close(figure)


def train(
    settings: Settings,
    show: str,
    kind: str,
    method: str,
    learning_target: str,
    config: TrainConfig = TrainConfig(),
) -> TrainResult:
    """Train, track and register one model; resumes a crashed run with the same inputs.

    `config` may hold per-kind settings (`TrainConfig.speaking`): `kind` trains with its own.
    """
    check_choices(kind, method, learning_target)
    config = config.for_kind(kind)
    # One snapshot of the samples for the whole run: its version is the model's lineage.
    samples_version = io.table_version("samples", settings)
    splits = load_samples(settings, show, kind, method, learning_target, version=samples_version,
                          prosody=config.model.prosody)
    fingerprint = io.fingerprint("samples", settings, version=samples_version, method=method,
                                 kind=kind, show=show)
    key = run_key(show, kind, method, learning_target, config, fingerprint)
    # On an object-store root the checkpoint lives on the store: it is uploaded after every
    # epoch (in the background) and read from there when a training starts, so a retry on
    # another worker, after this one was killed mid-run, resumes it. The store's copy wins
    # over one this machine kept from an earlier attempt (another node may have gone further).
    folder = Path(layout.checkpoints_dir(
        settings, f"{show}-{kind}-{method}-{learning_target}-{key}"))
    checkpoint = files.refresh(settings, folder / CHECKPOINT_FILE)
    # A checkpoint with this run key is resumed (a crash, a retry, or a cache miss after the
    # registered version went away: a finished run then only logs and registers again).
    saved = load_checkpoint(checkpoint) if config.resume else None
    run_id = saved["meta"]["run_id"] if saved is not None else None

    tags = {"gesturebot.kind": kind, "gesturebot.method": method, "gesturebot.show": show,
            "gesturebot.learning_target": learning_target, "gesturebot.run_key": key,
            **mlflow_store.prefect_run_tags()}
    with mlflow_store.start_run(settings, show, run_name=f"{kind}-{method}-{learning_target}",
                            run_id=run_id, tags=tags) as run:
        run_id = run.info.run_id
        if saved is None:
            mlflow_store.log_sample_splits(splits, show, kind, method, fingerprint,
                                           settings)
            # the kind's own resolved settings: no per-kind sub-configs are left to log
            mlflow.log_params({k: v for k, v in mlflow_store.flatten_params(config).items()
                               if k not in KINDS})
            mlflow.log_params({"show": show, "kind": kind, "method": method,
                               "learning_target": learning_target,
                               "dataset_fingerprint": fingerprint,
                               "train_samples": len(splits["train"]),
                               "val_samples": len(splits["val"]),
                               "test_samples": len(splits["test"])})

        def log_epoch(record: EpochRecord) -> None:
            values = {"train_loss": record.train_loss, "epoch_seconds": record.seconds,
                      "train_samples_per_s": record.samples_per_s}
            if not np.isnan(record.val_L):
                values |= {"val_L": record.val_L, "val_S_c": record.val_S_c}
            mlflow.log_metrics(values, step=record.epoch)

        model = seeded_model(kind, config)
        meta = {"key": key, "run_id": run_id}
        train_set = splits["train"]
        if config.mirror_augment:
            train_set = concatenated(train_set, mirrored(train_set, method))
        if saved is None:
            mlflow.log_param("train_samples_fitted", len(train_set))
        with files.BackgroundPublisher(settings) as uploads:
            fitted = fit(model, train_set, splits["val"], config, checkpoint,
                         on_epoch=log_epoch, meta=meta, on_checkpoint=uploads.offer)
        files.publish(settings, folder)
        model.load_state_dict(fitted.best_state)
        best = fitted.history[fitted.best_epoch - 1]
        metrics = {"best_epoch": float(fitted.best_epoch), "epochs": float(len(fitted.history)),
                   "best_train_loss": best.train_loss, "best_val_L": best.val_L,
                   "best_val_S_c": best.val_S_c}
        mlflow.log_metrics({k: v for k, v in metrics.items() if not np.isnan(v)})
        figure = _plot_loss_curve(fitted.history, f"{show} {kind} ({method})")
        mlflow.log_figure(figure, "plots/loss_curve.png")
        _close_figure(figure)
        # A self-contained pyfunc model (text -> motion + Pepper timeline) carrying its word
        # vectors, statistics and card: tasks/learning/served_model.py.
        generator = served_model.generator_for(settings, model.eval(), show, kind, method,
                                               fingerprint)
        info = served_model.log_served_model(generator, registry.model_name(kind))
        trained_with = lineage.capture(settings, show, kind, method, samples_version)
        mlflow.set_tags(trained_with.tags())
        version = registry.register_model(settings, info.model_uri, kind, tags={
            **tags, "gesturebot.dataset_fingerprint": fingerprint,
            "gesturebot.word_model_id": generator.card.word_model_id, **trained_with.tags()},
            description=served_model.describe(generator.card))
    result = TrainResult(
        run_id=run_id, experiment_id=run.info.experiment_id,
        model_uri=f"models:/{version.name}/{version.version}", model_name=version.name,
        model_version=str(version.version), show=show, kind=kind, method=method,
        learning_target=learning_target, dataset_fingerprint=fingerprint, metrics=metrics,
        checkpoint_dir=str(folder), config=config, lineage=trained_with,
    )
    return result


@task(name="train_model", retry_condition_fn=transient_only,
      retries=1, retry_delay_seconds=5,
      **stage_cache(tables={"samples": ("method", "kind", "show")}))
def train_model(
    settings: Settings,
    show: str,
    kind: str,
    method: str,
    learning_target: str,
    config: TrainConfig = TrainConfig(),
) -> TrainResult:
    """Train one listening/speaking model (a retry resumes from the last epoch's checkpoint)."""
    from prefect import get_run_logger

    result = train(settings, show, kind, method, learning_target, config)
    mlflow_store.publish_run_link(settings, result.run_id, f"{kind}-{method}-{learning_target}",
                                  f"MLflow run of the {show} {kind} model ({method}, "
                                  f"{learning_target}), registered as {result.model_uri}")
    get_run_logger().info("%s %s/%s: best val L %.4f at epoch %d -> %s", show, kind, method,
                          result.metrics["best_val_L"], result.metrics["best_epoch"],
                          result.model_uri)
    return result
