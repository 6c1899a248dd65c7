"""Lineage of a registered model: exactly what it was trained with (paper V-VI's inputs).

Every registered model version carries, as MLflow tags (`gesturebot.lineage.*`):

- `samples_version` / `samples_fingerprint`: the `samples` table version it was trained on and
  the fingerprint of its (method, kind, show) partitions at that version;
- `word_model_id`: the word-vector model that embedded the samples' words;
- `stats_id`: the show's normalisation statistics (the global method's min/max);
- `code_version`: the code hash of the training stage (tasks/core/caching.py);
- `flow_run_id`: the Prefect flow run that trained it (empty outside a flow).

Evaluation reads the samples at exactly that version (Delta time travel), and synthesis
embeds words with exactly that word model; both refuse with a clear message when an input is
gone (`require_available`) instead of silently using what the data root holds now.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path

import polars as pl

from storage_schemas import files, io, layout
from storage_schemas.core.errors import InputError, StorageError
from storage_schemas.core.settings import Settings
from storage_schemas.core.vocab import GLOBAL
from tasks.core.caching import code_version

TAG_PREFIX = "gesturebot.lineage."
WORD_MODEL_META = "meta.json"  # tasks/learning/word_vectors.py META_FILE


@dataclass(frozen=True)
class Lineage:
    """What one trained model was trained with (module docstring)."""

    show: str
    kind: str
    method: str
    samples_version: int
    samples_fingerprint: str
    word_model_id: str
    stats_id: str
    code_version: str
    flow_run_id: str

    def tags(self) -> dict[str, str]:
        return {f"{TAG_PREFIX}{f.name}": str(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_tags(cls, tags: Mapping[str, str], where: str) -> Lineage:
        missing = [f.name for f in fields(cls) if f"{TAG_PREFIX}{f.name}" not in tags]
        if missing:
            raise InputError(f"{where} has no lineage tags {missing}: it was registered "
                             "before lineage was recorded; retrain it (train_model)")
        values = {f.name: tags[f"{TAG_PREFIX}{f.name}"] for f in fields(cls)}
        return cls(**{**values, "samples_version": int(values["samples_version"])})


def _current_flow_run_id() -> str:
    from prefect.runtime import flow_run

    return str(flow_run.id or "")


def capture(settings: Settings, show: str, kind: str, method: str,
            samples_version: int) -> Lineage:
    """The lineage of a model trained now on `samples` at `samples_version`."""
    rows = (io.scan("samples", settings, version=samples_version)
            .filter((pl.col("show") == show) & (pl.col("kind") == kind)
                    & (pl.col("method") == method))
            .select("word_model_id").unique().collect().get_column("word_model_id").to_list())
    stats = io.read("normalization_stats", settings, show=show).get_column("stats_id").to_list()
    return Lineage(
        show=show, kind=kind, method=method, samples_version=samples_version,
        samples_fingerprint=io.fingerprint("samples", settings, version=samples_version,
                                           method=method, kind=kind, show=show),
        word_model_id=",".join(sorted(rows)), stats_id=",".join(sorted(stats)),
        code_version=code_version("tasks.learning.train"), flow_run_id=_current_flow_run_id())


def word_model_folder(settings: Settings, word_model_id: str) -> Path:
    # fetched from an object-store root when this machine has no copy (storage_schemas.files)
    return files.local(settings, layout.models_dir(settings, layout.WORD_VECTORS_DIR,
                                                   word_model_id))


def require_available(settings: Settings, lineage: Lineage, where: str,
                      statistics: bool = False) -> None:
    """Refuse (InputError) when an input the model was trained with is gone.

    `statistics`: also require the normalisation statistics (what turns the global method's
    output back into keypoints; evaluation scores in the normalised space and needs none).
    """
    try:
        now = io.fingerprint("samples", settings, version=lineage.samples_version,
                             method=lineage.method, kind=lineage.kind, show=lineage.show)
    except StorageError as exc:
        raise InputError(f"{where}: its training samples (table samples, version "
                         f"{lineage.samples_version}) are gone ({exc}); retrain it") from None
    if now != lineage.samples_fingerprint or not io.files_present(
            "samples", settings, version=lineage.samples_version, method=lineage.method,
            kind=lineage.kind, show=lineage.show):
        raise InputError(f"{where}: samples version {lineage.samples_version} no longer holds "
                         "the rows it was trained on (vacuumed or rewritten); retrain it")
    for model_id in filter(None, lineage.word_model_id.split(",")):
        if not (word_model_folder(settings, model_id) / WORD_MODEL_META).is_file():
            raise InputError(f"{where}: its word model {model_id} is gone from "
                             f"{layout.WORD_VECTORS_DIR}/; rebuild the show's word vectors "
                             "with the same words and settings, or retrain it")
    if statistics and lineage.method == GLOBAL and lineage.stats_id:
        known = set(io.read("normalization_stats", settings, show=lineage.show)
                    .get_column("stats_id").to_list())
        missing = set(lineage.stats_id.split(",")) - known
        if missing:
            raise InputError(f"{where}: its normalisation statistics {sorted(missing)} are no "
                             f"longer in table normalization_stats of show {lineage.show}; "
                             "retrain it on the current statistics")


def read(settings: Settings, name: str, version: str) -> Lineage:
    """The lineage recorded on registered model `name` version `version`."""
    from tasks.core import mlflow_store

    model = mlflow_store.client(settings).get_model_version(name, version)
    return Lineage.from_tags(model.tags, f"model {name}/{version}")
