"""Word vectors: gensim Word2Vec CBOW, 360-D, trained on the training split's transcripts (paper V).

The paper embeds every word with a CBOW Word2Vec model of 360 dimensions, so that a sentence and
a gesture (10 frames x 36 = 360) are sequences of vectors of the same size; it fine-tuned a
pretrained model. Here:

* **Corpus**: the words of the show's TRAINING videos only (`tasks.core.splits.split_of`, by video),
  one sentence per clip in `word_index` order. Words of val/test videos never shape a vector, so
  an evaluation number is never helped by the test transcripts.
* **Deterministic**: one worker thread and a fixed seed; the same corpus and config give the
  same vectors bit for bit (tested across processes with different hash seeds).
* **Pretrained initialisation** (optional, `pretrained_path`): word2vec text (`.txt`, `.vec`),
  word2vec binary (`.bin`) or gensim KeyedVectors (`.kv`), 360-D. Corpus words found there start
  from the pretrained vector and are fine-tuned (`pretrained_lockf=1`) or kept frozen
  (`pretrained_lockf=0`); pretrained words absent from the corpus are added to the lookup table
  unchanged (`extend_with_pretrained`), so held-out words they cover are not out of vocabulary.
* **Out of vocabulary**: a word the lookup table lacks (below `min_count` in the training
  transcripts, or only spoken in val/test videos) gets `oov_policy`: ``"mean"`` (default, the
  mean of all vectors: "some word was said here", distinct from the zero padding after the last
  word) or ``"zero"``. The samples table flags such words in `oov_mask` either way.

The model lives in ``<data root>/models/word2vec/<model_id>/`` (`word2vec.model`: the full
gensim model, for inspection or further training; `vectors.kv`: the lookup table; `meta.json`).
`model_id` is a content hash of the corpus, the config, the pretrained file and this module, so
a changed input or changed code gives a new model beside the old one, and an unchanged one is
reused. `log_word_model` records it in MLflow with its corpus fingerprint.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import importlib.metadata
import json
import logging
import os
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import polars as pl
from prefect import get_run_logger, task

from storage_schemas import files, io, layout
from storage_schemas.core.errors import ConfigError, InputError
from storage_schemas.core.settings import Settings
from storage_schemas.core.skeleton import WORD_DIM
from storage_schemas.core.vocab import TRAIN
from tasks.core.caching import CACHE_KEY_FIELD, code_version, file_sha256, stage_cache
from tasks.core.retries import transient_only
from tasks.core.splits import SplitConfig, split_of

GENSIM_VERSION = importlib.metadata.version("gensim")  # in model ids, without importing it
if TYPE_CHECKING:  # gensim (with scipy) costs ~1.5 s to import: only where a model is made
    from gensim.models import KeyedVectors, Word2Vec

log = logging.getLogger(__name__)

OOV_POLICIES = ("mean", "zero")
MODEL_FILE = "word2vec.model"
VECTORS_FILE = "vectors.kv"
META_FILE = "meta.json"
_PRETRAINED_FORMATS = {".txt": "text", ".vec": "text", ".bin": "binary", ".kv": "keyedvectors"}


@dataclass(frozen=True)
class WordVectorConfig:
    """How the CBOW model is trained; every field is part of the model id."""

    # gensim's default context; the paper gives none. Captions are short turns, so 5 covers most.
    window: int = 5
    # 2 drops one-off tokens (caption typos, names) whose vectors would stay near their random
    # initialisation; they fall under `oov_policy` instead. Set 1 for tiny corpora.
    min_count: int = 2
    # talk-show transcripts are small corpora (~1e5 tokens per show): more passes than gensim's
    # default 5 are needed for stable vectors, and cost seconds.
    epochs: int = 20
    negative: int = 5
    # gensim's default frequent-word downsampling threshold.
    sample: float = 1e-3
    seed: int = 13
    pretrained_path: str | None = None
    # 1.0: fine-tune pretrained vectors on the corpus (the paper); 0.0: keep them frozen.
    pretrained_lockf: float = 1.0
    extend_with_pretrained: bool = True
    oov_policy: str = "mean"
    # The split MUST be the one the samples use: build_samples refuses a model trained on
    # another split (val/test words would otherwise have shaped the vectors).
    split: SplitConfig = field(default_factory=SplitConfig)

    def __post_init__(self) -> None:
        problems = []
        if self.window < 1:
            problems.append(f"window={self.window} must be >= 1")
        if self.min_count < 1:
            problems.append(f"min_count={self.min_count} must be >= 1")
        if self.epochs < 1:
            problems.append(f"epochs={self.epochs} must be >= 1")
        if self.negative < 1:
            problems.append(f"negative={self.negative} must be >= 1 (negative sampling)")
        if not 0.0 <= self.pretrained_lockf <= 1.0:
            problems.append(f"pretrained_lockf={self.pretrained_lockf} must lie in [0, 1]")
        if self.oov_policy not in OOV_POLICIES:
            problems.append(f"oov_policy={self.oov_policy!r} must be one of {OOV_POLICIES}")
        if self.pretrained_path is not None:
            suffix = Path(self.pretrained_path).suffix.lower()
            if suffix not in _PRETRAINED_FORMATS:
                problems.append(
                    f"pretrained_path {self.pretrained_path!r} must end in one of "
                    f"{sorted(_PRETRAINED_FORMATS)} (word2vec text/binary or gensim .kv)"
                )
        if problems:
            raise ConfigError("WordVectorConfig: " + "; ".join(problems))


@dataclass(frozen=True)
class WordModel:
    """A trained, saved word model: where it is and what it was trained on."""

    model_id: str
    show: str
    # Where the folder is (absolute): not part of a cache key, the id names the content, and a
    # record made in a data root copied or moved since names the old folder (`located`).
    path: str = field(metadata={CACHE_KEY_FIELD: False})
    corpus_fingerprint: str
    vocab_size: int  # words the CBOW model trained
    lookup_size: int  # words the lookup table holds (vocab + pretrained extension)
    n_sentences: int
    n_tokens: int
    train_videos: tuple[str, ...]
    n_pretrained_overlap: int
    config: WordVectorConfig

    def stale_reason(self, settings: Settings) -> str | None:
        """Why this model is no longer under the data root (the cache record's output)."""
        folder = files.local(settings, layout.models_dir(settings, layout.WORD_VECTORS_DIR,
                                                      self.model_id))
        if not (folder / META_FILE).is_file() or not (folder / VECTORS_FILE).is_file():
            return f"word model {self.model_id} is missing from {layout.WORD_VECTORS_DIR}/"
        return None


@dataclass(frozen=True, eq=False)
class WordLookup:
    """Word -> 360-D vector with the model's out-of-vocabulary policy applied."""

    vectors: KeyedVectors
    oov_vector: np.ndarray  # (360,) float32

    def embed(self, words: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
        """(vectors (n, 360) float32, oov (n,) bool) for `words` in order."""
        out = np.empty((len(words), WORD_DIM), dtype=np.float32)
        oov = np.zeros(len(words), dtype=bool)
        for i, word in enumerate(words):
            index = self.vectors.key_to_index.get(word)
            if index is None:
                out[i] = self.oov_vector
                oov[i] = True
            else:
                out[i] = self.vectors.vectors[index]
        return out, oov


def training_sentences(
    words: pl.DataFrame, split: SplitConfig
) -> tuple[list[list[str]], tuple[str, ...]]:
    """One sentence per clip from the training videos' words; and those videos, sorted."""
    if words.is_empty():
        return [], ()
    train_videos = sorted(v for v in words.get_column("video_id").unique().to_list()
                          if split_of(v, split) == TRAIN)
    ordered = (
        words.filter(pl.col("video_id").is_in(train_videos))
        .sort("video_id", "clip_id", "word_index")
        .group_by("video_id", "clip_id", maintain_order=True)
        .agg(pl.col("word"))
    )
    sentences = [s for s in ordered.get_column("word").to_list() if s]
    return sentences, tuple(train_videos)


def corpus_fingerprint(sentences: Sequence[Sequence[str]]) -> str:
    """Content hash of the corpus (sentence boundaries and word order included)."""
    digest = hashlib.sha256()
    for sentence in sentences:
        digest.update(json.dumps(list(sentence), ensure_ascii=False).encode())
        digest.update(b"\n")
    return digest.hexdigest()


def load_pretrained(path: str | Path) -> KeyedVectors:
    """User-supplied vectors (word2vec text/binary or gensim .kv); they must be 360-D."""
    from gensim.models import KeyedVectors

    source = Path(path)
    if not source.is_file():
        raise InputError(
            f"pretrained word vectors {str(source)!r} not found: give an existing word2vec "
            "text/binary or gensim .kv file, or leave pretrained_path unset"
        )
    kind = _PRETRAINED_FORMATS.get(source.suffix.lower())
    try:
        if kind == "keyedvectors":
            vectors = KeyedVectors.load(str(source))
        else:
            vectors = KeyedVectors.load_word2vec_format(str(source), binary=kind == "binary")
    except (ValueError, EOFError, OSError, UnicodeDecodeError) as exc:
        raise InputError(
            f"pretrained word vectors {str(source)!r} could not be read as {kind} "
            f"({type(exc).__name__}: {exc}); check the file's format and extension"
        ) from None
    if vectors.vector_size != WORD_DIM:
        raise ConfigError(
            f"pretrained word vectors {str(source)!r} have {vectors.vector_size} dimensions; "
            f"the models need {WORD_DIM} (paper V: words and 10-frame steps are both 360-D)"
        )
    return vectors


def fit_word2vec(
    sentences: Sequence[Sequence[str]],
    config: WordVectorConfig,
    pretrained: KeyedVectors | None = None,
) -> tuple[Word2Vec, KeyedVectors, int]:
    """Train CBOW on `sentences`: (model, lookup table, words initialised from `pretrained`)."""
    from gensim.models import KeyedVectors, Word2Vec

    if not sentences:
        raise InputError(
            "no words in the training split to train word vectors on: check that the show's "
            "training videos have captions (words table) and that the split leaves some videos "
            "in 'train'"
        )
    model = Word2Vec(
        vector_size=WORD_DIM,
        sg=0,  # CBOW (paper V)
        window=config.window,
        min_count=config.min_count,
        negative=config.negative,
        sample=config.sample,
        seed=config.seed,
        workers=1,  # several threads interleave updates nondeterministically
    )
    model.build_vocab(sentences)
    if not len(model.wv):
        raise InputError(
            f"no word of the training split occurs at least min_count={config.min_count} "
            "times: lower min_count or add training videos"
        )
    overlap = 0
    if pretrained is not None:
        lockf = np.ones(len(model.wv), dtype=np.float32)
        for word, index in model.wv.key_to_index.items():
            source = pretrained.key_to_index.get(word)
            if source is not None:
                model.wv.vectors[index] = pretrained.vectors[source]
                lockf[index] = config.pretrained_lockf
                overlap += 1
        # gensim's per-word lock factor (0 freezes a vector, 1 trains it; gensim's lockf
        # feature, also what KeyedVectors.intersect_word2vec_format sets).
        model.wv.vectors_lockf = lockf
    model.train(sentences, total_examples=len(sentences), epochs=config.epochs)
    lookup = KeyedVectors(WORD_DIM, count=0, dtype=np.float32)
    lookup.add_vectors(list(model.wv.index_to_key), model.wv.vectors.copy())
    if pretrained is not None and config.extend_with_pretrained:
        extra = [w for w in pretrained.index_to_key if w not in model.wv.key_to_index]
        if extra:
            lookup.add_vectors(extra, np.stack([pretrained[w] for w in extra]))
    return model, lookup, overlap


def model_id_for(corpus: str, config: WordVectorConfig, pretrained_sha: str | None) -> str:
    """Content id of a word model: corpus, config, pretrained file, gensim and this code."""
    payload = json.dumps(
        {"corpus": corpus, "config": asdict(config) | {"pretrained_path": None},
         "pretrained_sha256": pretrained_sha, "gensim": GENSIM_VERSION,
         "code": code_version(__name__)},
        sort_keys=True,
    )
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


def _config_from_json(data: dict[str, Any]) -> WordVectorConfig:
    return WordVectorConfig(**(data | {"split": SplitConfig(**data["split"])}))


def read_word_model(path: str | Path) -> WordModel:
    """The WordModel saved in a model folder (its meta.json)."""
    meta_path = Path(path) / META_FILE
    if not meta_path.is_file():
        raise InputError(
            f"{str(path)!r} holds no saved word model ({META_FILE} missing): run "
            "train_word_vectors first"
        )
    meta = json.loads(meta_path.read_text())
    return WordModel(
        model_id=meta["model_id"], show=meta["show"], path=str(Path(path)),
        corpus_fingerprint=meta["corpus_fingerprint"], vocab_size=meta["vocab_size"],
        lookup_size=meta["lookup_size"], n_sentences=meta["n_sentences"],
        n_tokens=meta["n_tokens"], train_videos=tuple(meta["train_videos"]),
        n_pretrained_overlap=meta["n_pretrained_overlap"],
        config=_config_from_json(meta["config"]),
    )


def save_word_model(
    folder: Path, model: Word2Vec, lookup: KeyedVectors, meta: dict[str, Any]
) -> None:
    """Write the model folder atomically: build it beside the target, then rename it in place."""
    folder.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=layout.TEMP_PREFIX, dir=folder.parent))
    try:
        model.save(str(staging / MODEL_FILE))
        lookup.save(str(staging / VECTORS_FILE))
        (staging / META_FILE).write_text(json.dumps(meta, indent=2, sort_keys=True))
        try:
            os.replace(staging, folder)
        except OSError:
            # Another run saved the same model id first (same content by construction).
            if not (folder / META_FILE).is_file():
                raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def train_word_vectors(
    settings: Settings, show: str, config: WordVectorConfig = WordVectorConfig()
) -> WordModel:
    """Train (or reuse) the show's word model from its training-split words; return it."""
    words = io.read("words", settings, show=show)
    sentences, train_videos = training_sentences(words, config.split)
    corpus = corpus_fingerprint(sentences)
    pretrained_sha = file_sha256(config.pretrained_path) if config.pretrained_path and \
        Path(config.pretrained_path).is_file() else None
    model_id = model_id_for(corpus, config, pretrained_sha)
    # files.local / publish: an object-store root keeps the model on the store for every worker
    folder = files.local(settings, layout.models_dir(settings, layout.WORD_VECTORS_DIR, model_id))
    if (folder / META_FILE).is_file():
        log.info("word model %s already saved at %s: reusing it", model_id, folder)
        return read_word_model(folder)
    pretrained = load_pretrained(config.pretrained_path) if config.pretrained_path else None
    model, lookup, overlap = fit_word2vec(sentences, config, pretrained)
    meta = {
        "model_id": model_id, "show": show, "corpus_fingerprint": corpus,
        "vocab_size": len(model.wv), "lookup_size": len(lookup),
        "n_sentences": len(sentences), "n_tokens": sum(len(s) for s in sentences),
        "train_videos": list(train_videos), "n_pretrained_overlap": overlap,
        "pretrained_sha256": pretrained_sha, "config": asdict(config),
        "gensim": GENSIM_VERSION, "code_version": code_version(__name__),
        "created_at": dt.datetime.now(dt.UTC).isoformat(),
    }
    save_word_model(folder, model, lookup, meta)
    files.publish(settings, folder)
    log.info("trained word model %s on %d sentences (%d words) from %d training videos",
             model_id, len(sentences), len(model.wv), len(train_videos))
    return read_word_model(folder)


def located(word_model: WordModel, settings: Settings) -> WordModel:
    """The same model as saved under `settings`' data root (a cached WordModel may name the
    folder of a data root that was copied or moved here since)."""
    folder = files.local(settings, layout.models_dir(settings, layout.WORD_VECTORS_DIR,
                                                     word_model.model_id))
    return read_word_model(folder) if (folder / META_FILE).is_file() else word_model


def load_word_lookup(word_model: WordModel) -> WordLookup:
    """The model's lookup table with its out-of-vocabulary vector."""
    from gensim.models import KeyedVectors

    path = Path(word_model.path) / VECTORS_FILE
    if not path.is_file():
        raise InputError(
            f"word model {word_model.model_id}: {str(path)!r} is missing; rerun "
            "train_word_vectors (the model folder was moved or deleted)"
        )
    vectors = KeyedVectors.load(str(path))
    if word_model.config.oov_policy == "mean":
        oov = vectors.vectors.mean(axis=0, dtype=np.float64).astype(np.float32)
    else:
        oov = np.zeros(WORD_DIM, dtype=np.float32)
    return WordLookup(vectors=vectors, oov_vector=oov)


def log_word_model(settings: Settings, word_model: WordModel) -> str:
    """Record the word model in the show's MLflow experiment; returns the run id.

    Params are the config, tags carry the model id and the corpus fingerprint, the model folder
    is the run's `word2vec/` artifact. Idempotent: the run already tagged with this model id is
    returned instead of logging a second one.
    """
    from tasks.core import mlflow_store  # imports mlflow (~3 s): only the logging path pays

    mlflow_client = mlflow_store.client(settings)
    experiment_id = mlflow_store.ensure_experiment(settings, word_model.show)
    existing = mlflow_client.search_runs(
        [experiment_id], filter_string=f"tags.word_model_id = '{word_model.model_id}'",
        max_results=1)
    if existing:
        return existing[0].info.run_id
    run = mlflow_client.create_run(
        experiment_id, run_name=f"word2vec-{word_model.model_id}",
        tags={"stage": "embed_words", "word_model_id": word_model.model_id,
              "corpus_fingerprint": word_model.corpus_fingerprint,
              "gesturebot.show": word_model.show})
    run_id = run.info.run_id
    params = mlflow_store.flatten_params(word_model.config) | {
        "vector_size": str(WORD_DIM), "sg": "0",
        "train_videos": ",".join(word_model.train_videos)[:mlflow_store.PARAM_VALUE_LIMIT]}
    for key, value in params.items():
        mlflow_client.log_param(run_id, key, value)
    for key in ("vocab_size", "lookup_size", "n_sentences", "n_tokens", "n_pretrained_overlap"):
        mlflow_client.log_metric(run_id, key, getattr(word_model, key))
    mlflow_client.log_metric(run_id, "n_train_videos", len(word_model.train_videos))
    mlflow_client.log_artifacts(run_id, word_model.path, artifact_path=layout.WORD_VECTORS_DIR)
    mlflow_client.set_terminated(run_id)
    return run_id


def pretrained_sha256(inputs: Mapping[str, Any]) -> str | None:
    """sha256 of the config's pretrained file: replacing it in place must retrain."""
    config: WordVectorConfig = inputs.get("config") or WordVectorConfig()
    path = config.pretrained_path
    return file_sha256(path) if path and Path(path).is_file() else None


@task(name="train_word_vectors", retry_condition_fn=transient_only,
      retries=2, retry_delay_seconds=[1, 10],
      **stage_cache(tables={"words": ("show",)}, reads=(pretrained_sha256,)))
def train_word_vectors_task(
    settings: Settings, show: str, config: WordVectorConfig = WordVectorConfig()
) -> WordModel:
    """Train (or reuse) the show's CBOW word model and log it to MLflow."""
    logger = get_run_logger()
    word_model = train_word_vectors(settings, show, config)
    run_id = log_word_model(settings, word_model)
    logger.info("word model %s: %d words from %d training videos (MLflow run %s)",
                word_model.model_id, word_model.lookup_size, len(word_model.train_videos),
                run_id)
    return word_model
