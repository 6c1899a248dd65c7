"""Where scenes come from (paper VI-A): the tables, and the registered models.

Each a pure function of explicit inputs:

* `sample_scene`: a row of the `samples` table: its target (ground truth), and the registered
  model's prediction from the row's own word vectors (and speaker steps, listening);
* `clip_scene`: a clip's two people from `poses_normalized` (ground truth only);
* `listen_scene`: a clip's speaker (ground truth) and what the listening model does in reply;
* `text_scene`: any sentence through the speaking model (one step per word, paper V).

Only vector-normalised motion (or global, denormalised with its training statistics) can drive a
body: individual normalisation rescales every frame's axes separately and loses the proportions.
"""

from __future__ import annotations

import numpy as np
import polars as pl
from prefect import task
from prefect.cache_policies import NO_CACHE

from storage_schemas import io
from storage_schemas.core.errors import ConfigError, InputError
from storage_schemas.core.settings import Settings
from storage_schemas.core.skeleton import FPS
from storage_schemas.core.vocab import GLOBAL, LISTENING, SPEAKING, VECTOR
from tasks.learning.served_model import frames_to_vectors, global_stats, text_words
from tasks.motion.avatar import Word
from tasks.motion.champion import RegisteredModel, load_registered_model
from tasks.motion.scene import Motion, Scene, steps_to_vectors

NO_MODEL = "none"


def _clip_words(settings: Settings, clip_id: str, start_s: float, end_s: float
                ) -> tuple[Word, ...]:
    words = io.scan("words", settings).filter(
        (pl.col("clip_id") == clip_id) & (pl.col("end_s") > start_s) & (pl.col("start_s") < end_s)
    ).sort("word_index").collect()
    return tuple(Word(r["word"], max(0.0, r["start_s"] - start_s), r["end_s"] - start_s)
                 for r in words.iter_rows(named=True))


def sample_scene(settings: Settings, sample_id: str, model: RegisteredModel | None = None,
                 method: str = VECTOR) -> Scene:
    """A `samples` row: ground truth, and the model's prediction from the row's own inputs."""
    method = model.method if model else method
    rows = io.scan("samples", settings).filter(
        (pl.col("sample_id") == sample_id) & (pl.col("method") == method)
        & (pl.lit(model is None) | (pl.col("kind") == (model.kind if model else "")))
    ).collect()
    if rows.height == 0:
        raise InputError(f"no {method} sample {sample_id!r} in the samples table"
                         + (f" for a {model.kind} model" if model else "") +
                         "; list them with `gesturebot query \"select sample_id, kind from "
                         "samples\"`")
    row = rows.row(0, named=True)
    stats = global_stats(settings, row["show"]) if method == GLOBAL else None
    mask = np.asarray(row["step_mask"], bool)
    motions = []
    if row["kind"] == LISTENING:
        motions.append(Motion(f"speaker ({row['speaker_role']})",
                              steps_to_vectors(row["input_steps"], mask, method, stats)))
    truth = steps_to_vectors(row["target_steps"], mask, method, stats)
    motions.append(Motion(f"ground truth ({row['target_role']})", truth))
    if model is not None:
        listening = row["kind"] == LISTENING
        if listening:
            require_training_statistics(settings, model, row["show"])
        steps = _predict_sample(model, row)
        predicted = steps_to_vectors(steps, mask, method,
                                     model.generator.card.stats or stats)[: truth.shape[0]]
        motions.append(Motion(f"prediction ({model.label})", predicted, drives_robot=True))
    words = _clip_words(settings, row["clip_id"], row["start_s"], row["end_s"])
    return Scene(name=sample_id, motions=tuple(motions), words=words)


def _predict_sample(model: RegisteredModel, row: dict) -> np.ndarray:
    """The model's (7, 360) steps from a samples row's own inputs, in the model's lineage.

    The row's word vectors are used as they are when the word model that embedded them is the
    one the model was trained with; otherwise the row's words are embedded again with the
    model's own vocabulary (the word vectors it was trained with travel with it), never fed
    through another word model's space.
    """
    card = model.generator.card
    listening = row["kind"] == LISTENING
    if card.word_model_id and row["word_model_id"] != card.word_model_id:
        words = [w for w, real in zip(row["words"], row["word_mask"], strict=False) if real]
        return model.generator.window(words, row["input_steps"] if listening else None,
                                      row["step_mask"] if listening else None)
    return model.generator.generate(row["word_vectors"], row["word_mask"],
                                    row["input_steps"] if listening else None,
                                    row["step_mask"] if listening else None)


def require_training_statistics(settings: Settings, model: RegisteredModel, show: str) -> None:
    """Refuse (InputError) to feed a global-method model motion normalised with statistics
    other than those it was trained with (its card's), or when the show has none any more."""
    card = model.generator.card
    if card.method != GLOBAL or card.stats is None:
        return
    now = global_stats(settings, show)
    if now is None:
        raise InputError(f"{model.label}: show {show} has no normalisation statistics any more "
                         "(table normalization_stats); rebuild the show (`gesturebot build`)")
    if not (np.allclose(now.k_min, card.stats.k_min) and np.allclose(now.k_max, card.stats.k_max)):
        raise InputError(f"{model.label}: show {show}'s poses are now normalised with other "
                         "global statistics than the model was trained with; retrain it on "
                         "the current data (`gesturebot retrain`) or use a vector-method model")


def _clip_poses(settings: Settings, clip_id: str, method: str) -> pl.DataFrame:
    rows = io.scan("poses_normalized", settings).filter(
        (pl.col("clip_id") == clip_id) & (pl.col("method") == method)
    ).sort("role", "frame").collect()
    if rows.height == 0:
        raise InputError(f"clip {clip_id!r} has no {method} rows in poses_normalized: run the "
                         "dataset flow (`gesturebot build`) for its show first")
    return rows


def _person(rows: pl.DataFrame, speaking: bool) -> pl.DataFrame:
    person = rows.filter(pl.col("speaking") == speaking)
    if person.height == 0:
        raise InputError(f"clip {rows['clip_id'][0]!r} has no "
                         f"{'speaker' if speaking else 'listener'} poses")
    return person


def _features(person: pl.DataFrame) -> np.ndarray:
    return np.asarray(person.get_column("features").to_list(), dtype=np.float64)  # (T, 36)


def clip_scene(settings: Settings, clip_id: str, method: str = VECTOR) -> Scene:
    """A clip's speaker and listener as the pose stage saw them (ground truth)."""
    rows = _clip_poses(settings, clip_id, method)
    stats = global_stats(settings, rows["show"][0]) if method == GLOBAL else None
    motions = []
    for speaking, label in ((True, "speaker"), (False, "listener")):
        person = _person(rows, speaking)
        motions.append(Motion(f"{label} ({person['role'][0]})",
                              frames_to_vectors(_features(person), method, stats)))
    start = float(rows["time_s"].min())
    end = float(rows["time_s"].max()) + 1 / FPS
    return Scene(name=clip_id, motions=tuple(motions),
                 words=_clip_words(settings, clip_id, start, end))


def listen_scene(settings: Settings, clip_id: str, model: RegisteredModel) -> Scene:
    """The clip's speaker (ground truth) and the listening model's reply, window by window.

    The listener's ground truth, when the clip has one, is shown beside the prediction.
    """
    if model.kind != LISTENING:
        raise ConfigError(f"--listen-to needs a listening model, got {model.name}")
    generator = model.generator
    rows = _clip_poses(settings, clip_id, model.method)
    require_training_statistics(settings, model, str(rows["show"][0]))
    speaker = _person(rows, True)
    frames = _features(speaker)
    start_s = float(speaker["time_s"][0])
    words = _clip_words(settings, clip_id, start_s, start_s + len(frames) / FPS)
    reply = generator.listen(frames, [w.text for w in words], [w.start_s for w in words],
                             [w.end_s for w in words])
    motions = [Motion(f"speaker ({speaker['role'][0]})", generator.vectors(frames))]
    listener = rows.filter(~pl.col("speaking"))
    if listener.height:
        motions.append(Motion(f"listener ground truth ({listener['role'][0]})",
                              generator.vectors(_features(listener))))
    motions.append(Motion(f"listener ({model.label})", reply.vectors, drives_robot=True))
    return Scene(name=f"listen-{clip_id}", motions=tuple(motions), words=words)


def text_scene(text: str, model: RegisteredModel) -> Scene:
    """A sentence through the speaking model, 7 words per window, one 0.4 s step per word."""
    if model.kind != SPEAKING:
        raise ConfigError(f"--text needs a speaking model, got {model.name}")
    words = text_words(text)
    if not words:
        raise InputError(f"--text {text!r} holds no words")
    spoken = model.generator.speak(words)
    motion = Motion(f"speaking ({model.label})", spoken.vectors, drives_robot=True)
    return Scene(name="text", motions=(motion,),
                 words=tuple(Word(w, s, e) for w, s, e in spoken.words))


def sample_kind(settings: Settings, sample_id: str, method: str) -> str:
    """'listening' or 'speaking': the kind of a samples row (to pick the model that predicts it)."""
    kinds = io.scan("samples", settings).filter(
        (pl.col("sample_id") == sample_id) & (pl.col("method") == method)
    ).select("kind").unique().collect().get_column("kind").to_list()
    if not kinds:
        raise InputError(f"no {method} sample {sample_id!r} in the samples table")
    return sorted(kinds)[0]


def build_scene(settings: Settings, *, text: str | None = None, listen_to: str | None = None,
                sample: str | None = None, clip: str | None = None, model: str = "champion",
                method: str = VECTOR) -> Scene:
    """The scene one of the CLI's sources asks for (exactly one of text/listen_to/sample/clip).

    `model` is a registry alias or version of the kind the source needs, or "none" (sample and
    clip only) for ground truth alone; `method` picks the rows when there is no model.
    """
    given = {k: v for k, v in {"--text": text, "--listen-to": listen_to, "--sample": sample,
                               "--clip": clip}.items() if v is not None}
    if len(given) != 1:
        raise ConfigError(f"give exactly one of --text, --listen-to, --sample, --clip "
                          f"(got {sorted(given) or 'none'})")
    use_model = model.lower() != NO_MODEL
    if clip is not None:
        return clip_scene(settings, clip, method)
    if sample is not None:
        if not use_model:
            return sample_scene(settings, sample, None, method)
        loaded = load_registered_model(settings, sample_kind(settings, sample, method), model)
        return sample_scene(settings, sample, loaded)
    if not use_model:
        raise ConfigError("--text and --listen-to generate motion: they need a model "
                          "(--model champion or a version number)")
    if text is not None:
        return text_scene(text, load_registered_model(settings, "speaking", model))
    return listen_scene(settings, str(listen_to), load_registered_model(settings, "listening",
                                                                        model))


@task(name="text_scene", cache_policy=NO_CACHE)
def text_scene_task(text: str, model: RegisteredModel) -> Scene:
    """A sentence through the speaking model (one 0.4 s step per word)."""
    return text_scene(text, model)


@task(name="listen_scene", cache_policy=NO_CACHE)
def listen_scene_task(settings: Settings, clip_id: str, model: RegisteredModel) -> Scene:
    """A clip's speaker and the listening model's reply."""
    return listen_scene(settings, clip_id, model)
