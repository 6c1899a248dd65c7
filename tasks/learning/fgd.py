"""The FGD motion autoencoder of one training split: fitted once, cached, logged to MLflow.

Fréchet Gesture Distance (Yoon et al. 2020; models/distribution.py) compares generated and
real windows in the feature space of an autoencoder trained on real motion. Here that is the
target motion of the training split the evaluated model was trained on (never the test split),
so every model and baseline scored on one test set is measured with the same features.

The fit is deterministic (seeded, deterministic torch algorithms, a fixed thread count), and
the autoencoder is cached in ``<data root>/models/fgd/<key>/`` where the key hashes the
training targets, the config and this code: the listening and speaking variants of one show
share nothing, but every variant of the speaking model trained on the same split is scored by
the same autoencoder. A fresh fit is logged as its own MLflow run (`fgd-autoencoder`) in the
show's experiment: the config, per-epoch reconstruction losses and the weights.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
from dataclasses import dataclass

import mlflow
import torch

from models.fgd import AutoencoderConfig, MotionAutoencoder, reconstruction_loss, windows_as_frames
from storage_schemas import files, layout
from storage_schemas.core.errors import ConfigError, InputError
from storage_schemas.core.settings import Settings
from storage_schemas.core.skeleton import FRAME_DIM, FRAMES_PER_STEP, MAX_STEPS
from tasks.core import mlflow_store
from tasks.core.caching import canonical, code_version
from tasks.learning.determinism import deterministic, seeded_global_rng
from tasks.learning.sample_sets import SampleSet

log = logging.getLogger(__name__)

WEIGHTS_FILE = "autoencoder.pt"
RECORD_FILE = "autoencoder.json"


@dataclass(frozen=True)
class FgdConfig:
    """How the FGD autoencoder is trained (a fixed number of epochs: no early stopping, so the
    same split always gives the same features)."""

    latent_dim: int = 32
    channels: int = 64
    epochs: int = 40
    batch_size: int = 64
    learning_rate: float = 1e-3
    seed: int = 0
    num_threads: int = 1

    def __post_init__(self) -> None:
        for name in ("latent_dim", "channels", "epochs", "batch_size", "num_threads"):
            if getattr(self, name) < 1:
                raise ConfigError(f"FgdConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not self.learning_rate > 0:
            raise ConfigError(f"FgdConfig.learning_rate must be > 0, got {self.learning_rate}")

    def autoencoder(self) -> AutoencoderConfig:
        return AutoencoderConfig(frame_dim=FRAME_DIM, frames=MAX_STEPS * FRAMES_PER_STEP,
                                 latent_dim=self.latent_dim, channels=self.channels)


@dataclass(frozen=True)
class FgdAutoencoder:
    """A fitted autoencoder and where it came from."""

    model: MotionAutoencoder
    key: str  # content hash of training targets + config + code
    path: str  # the cached weights
    train_loss: float  # final epoch's reconstruction MSE on the training windows
    val_loss: float  # on the validation split's windows (NaN without one)
    mlflow_run_id: str | None  # the run that logged the fit (None when found in the cache)


def autoencoder_key(train_set: SampleSet, config: FgdConfig) -> str:
    digest = hashlib.sha256(train_set.target_steps.contiguous().numpy().tobytes())
    digest.update(train_set.step_mask.contiguous().numpy().tobytes())
    digest.update(json.dumps(canonical(config), sort_keys=True).encode())
    digest.update(code_version(__name__).encode())  # this module's import closure (models.fgd)
    return digest.hexdigest()[:16]


def _loss(model: MotionAutoencoder, samples: SampleSet) -> float:
    frames, frame_mask = windows_as_frames(samples.target_steps, samples.step_mask, FRAME_DIM)
    model.eval()
    with torch.inference_mode():
        return float(reconstruction_loss(model, frames, frame_mask))


def fit_autoencoder(train_set: SampleSet, val_set: SampleSet | None,
                    config: FgdConfig = FgdConfig()) -> tuple[MotionAutoencoder, list[dict]]:
    """Train the autoencoder on the training targets; returns it and per-epoch losses."""
    with deterministic(config.num_threads):
        with seeded_global_rng(config.seed):
            model = MotionAutoencoder(config.autoencoder())
        optimizer = torch.optim.Adam(model.parameters(), lr=config.learning_rate)
        generator = torch.Generator().manual_seed(config.seed)
        frames, frame_mask = windows_as_frames(train_set.target_steps, train_set.step_mask,
                                               FRAME_DIM)
        history = []
        for epoch in range(1, config.epochs + 1):
            model.train()
            total = 0.0
            for index in torch.randperm(len(frames), generator=generator).split(
                    config.batch_size):
                loss = reconstruction_loss(model, frames[index], frame_mask[index])
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
                total += float(loss.detach()) * len(index)
            record = {"epoch": epoch, "train_loss": total / len(frames)}
            if val_set is not None and len(val_set):
                record["val_loss"] = _loss(model, val_set)
            history.append(record)
    return model.eval(), history


def load_autoencoder(settings: Settings, key: str) -> MotionAutoencoder:
    """The cached autoencoder with this key (as recorded on registered model versions)."""
    folder = files.local(settings, layout.models_dir(settings, layout.FGD_DIR, key))
    record_path = folder / RECORD_FILE
    if not record_path.exists():
        raise InputError(f"FGD autoencoder {key} is not in {folder}: evaluate the model again "
                         "(evaluate_model) to fit it")
    config = FgdConfig(**json.loads(record_path.read_text())["config"])
    model = MotionAutoencoder(config.autoencoder())
    model.load_state_dict(torch.load(folder / WEIGHTS_FILE, weights_only=True))
    return model.eval()


def load_or_fit_autoencoder(settings: Settings, show: str, train_set: SampleSet,
                            val_set: SampleSet | None,
                            config: FgdConfig = FgdConfig()) -> FgdAutoencoder:
    """The cached autoencoder of this training split, or a fresh fit (cached and logged)."""
    key = autoencoder_key(train_set, config)
    folder = files.local(settings, layout.models_dir(settings, layout.FGD_DIR, key))
    weights, record_path = folder / WEIGHTS_FILE, folder / RECORD_FILE
    model = MotionAutoencoder(config.autoencoder())
    if weights.exists() and record_path.exists():
        model.load_state_dict(torch.load(weights, weights_only=True))
        record = json.loads(record_path.read_text())
        return FgdAutoencoder(model.eval(), key, str(weights), record["train_loss"],
                              record["val_loss"], None)
    model, history = fit_autoencoder(train_set, val_set, config)
    last = history[-1]
    val_loss = last.get("val_loss", float("nan"))
    folder.mkdir(parents=True, exist_ok=True)
    temp = folder / f"{layout.TEMP_PREFIX}{WEIGHTS_FILE}"
    torch.save(model.state_dict(), temp)
    os.replace(temp, weights)
    with mlflow_store.start_run(settings, show, run_name="fgd-autoencoder",
                                tags={"gesturebot.fgd_key": key}) as run:
        mlflow.log_params({**mlflow_store.flatten_params(config), "fgd_key": key,
                           "train_windows": len(train_set)})
        for record in history:
            mlflow.log_metrics({k: v for k, v in record.items() if k != "epoch"},
                               step=record["epoch"])
        mlflow.log_artifact(str(weights), layout.FGD_DIR)
        mlflow.log_dict(dataclasses.asdict(config.autoencoder()), "fgd/config.json")
    record = {"train_loss": last["train_loss"], "val_loss": val_loss, "run_id": run.info.run_id,
              "config": canonical(config), "history": history}
    temp = folder / f"{layout.TEMP_PREFIX}{RECORD_FILE}"
    temp.write_text(json.dumps(record, indent=1))
    os.replace(temp, record_path)
    files.publish(settings, folder)  # an object-store root: the encoder is on the store
    log.info("FGD autoencoder %s: train MSE %.5f, val MSE %.5f (run %s)", key,
             last["train_loss"], val_loss, run.info.run_id)
    return FgdAutoencoder(model, key, str(weights), last["train_loss"], val_loss,
                          run.info.run_id)
