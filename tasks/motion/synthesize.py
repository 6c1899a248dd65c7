"""Stage `synthesize` (paper VI-A): keypoint motion -> avatar video + Pepper timeline + report.

A scene is one or more motions shown side by side (ground truth | prediction; speaker |
listener) with the words being said. One motion drives the robot: the prediction when there is
one, else the first. What is written to the output folder:

* ``avatar.mp4`` (or ``.gif``): the panels, titled, with captions (tasks/motion/avatar.py),
  and a last
  panel drawing Pepper as the timeline moves it (joint limits and key-frame interpolation
  included), so the robot's version can be judged beside the motion it was asked to follow;
* ``pepper_timeline.json``: ALMotion.angleInterpolation arguments, validated against Pepper's
  limits and speed limits (tasks/pepper/);
* ``report.json``: how far the (clamped) robot is from the requested directions, per chain and
  per frame, and the error the key-frame rate causes at each measured rate (paper: 1 in 10).

Where motions come from (each a pure function of explicit inputs):

* `sample_scene`: a row of the `samples` table: its target (ground truth), and the registered
  model's prediction from the row's own word vectors (and speaker steps, listening);
* `clip_scene`: a clip's two people from `poses_normalized` (ground truth only);
* `listen_scene`: a clip's speaker (ground truth) and what the listening model does in reply;
* `text_scene`: any sentence through the speaking model (one step per word, paper V).

Only vector-normalised motion (or global, denormalised with its training statistics) can drive a
body: individual normalisation rescales every frame's axes separately and loses the proportions.
"""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
from prefect import get_run_logger, task
from prefect.cache_policies import NO_CACHE

from storage_schemas import io
from storage_schemas.core.errors import ConfigError, InputError
from storage_schemas.core.settings import Settings
from storage_schemas.core.skeleton import (
    FPS,
    FRAME_DIM,
    FRAMES_PER_STEP,
    MAX_STEPS,
    N_KEYPOINTS,
    STEP_DIM,
    WORD_DIM,
)
from storage_schemas.core.vocab import GLOBAL, VECTOR
from tasks.gesture.normalize import (
    GlobalStats,
    denormalize_global,
    normalize_vector,
    vectors_to_coordinates,
)
from tasks.gesture.packing import pack_steps, unpack_steps
from tasks.motion.avatar import ROBOT_STYLE, Panel, RenderConfig, Word, render_video
from tasks.pepper import (
    KeyRateError,
    NaoqiRobot,
    RetargetConfig,
    Robot,
    TimelineConfig,
    build_timeline,
    key_rate_error,
    pepper_keypoints,
    retarget,
    timeline_angles,
)

log = logging.getLogger(__name__)

DRIVABLE_METHODS = (VECTOR, GLOBAL)
VIDEO_FORMATS = ("mp4", "gif")
VIDEO_NAME, TIMELINE_NAME, REPORT_NAME = "avatar", "pepper_timeline.json", "report.json"
SECONDS_PER_STEP = FRAMES_PER_STEP / FPS  # 0.4 s: one step of 10 frames ~ one word (paper V)


@dataclass(frozen=True)
class SynthesisConfig:
    """How a scene becomes files. key_rates: key-frame rates whose error is measured."""

    retarget: RetargetConfig = field(default_factory=RetargetConfig)
    timeline: TimelineConfig = field(default_factory=TimelineConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    video_format: str = "mp4"
    key_rates: tuple[int, ...] = (10, 5, 3)
    interpolation: str = "linear"
    # A last panel drawing Pepper as the timeline moves it (limits and key frames included).
    show_robot: bool = True

    def __post_init__(self) -> None:
        if self.video_format not in VIDEO_FORMATS:
            raise ConfigError(f"video_format {self.video_format!r}: use one of {VIDEO_FORMATS}")
        if any(k < 1 for k in self.key_rates):
            raise ConfigError(f"key_rates {self.key_rates} must all be >= 1")


@dataclass(frozen=True)
class Motion:
    """One body's motion: vector-normalised keypoints (T, 12, 3) in the paper's frame."""

    title: str
    vectors: np.ndarray
    lengths: np.ndarray | None = None  # (12,) bone lengths (m); None: DEFAULT_BONE_LENGTHS
    drives_robot: bool = False

    def __post_init__(self) -> None:
        v = np.asarray(self.vectors)
        if v.ndim != 3 or v.shape[1:] != (N_KEYPOINTS, 3) or v.shape[0] == 0:
            raise InputError(f"motion {self.title!r}: vectors must be (T, 12, 3) with T >= 1, "
                             f"got {v.shape}")


@dataclass(frozen=True)
class Scene:
    """What one synthesis shows: motions side by side and the words said (times from 0)."""

    name: str
    motions: tuple[Motion, ...]
    words: tuple[Word, ...] = ()

    @property
    def robot_motion(self) -> Motion:
        return next((m for m in self.motions if m.drives_robot), self.motions[0])


@dataclass(frozen=True)
class SynthesisResult:
    """What `synthesize` wrote, and the headline numbers of its report."""

    video: Path
    timeline: Path
    report: Path
    n_frames: int
    render_fps: float
    key_rate_errors: tuple[KeyRateError, ...]


# ---------------------------------------------------------------------------------------------
# Steps <-> vectors


def frames_to_vectors(frames: np.ndarray, method: str,
                      stats: GlobalStats | None = None) -> np.ndarray:
    """Model/table features (T, 36) of `method` -> unit vectors (T, 12, 3) from parents."""
    k = np.asarray(frames, dtype=np.float64).reshape(-1, N_KEYPOINTS, 3)
    if method == "vector":
        return k
    if method == "global":
        if stats is None:
            raise InputError("global-normalised motion needs its training statistics "
                             "(normalization_stats) to be turned back into a body")
        vectors, _ = normalize_vector(denormalize_global(k, stats))
        return vectors
    raise ConfigError(
        f"method {method!r} cannot drive a body: individual normalisation rescales each frame's "
        f"axes separately; use a model trained with one of {DRIVABLE_METHODS}"
    )


def steps_to_vectors(steps: np.ndarray, mask: np.ndarray, method: str,
                     stats: GlobalStats | None = None) -> np.ndarray:
    """(7, 360) steps + mask -> (T, 12, 3) vectors, without the all-zero padding frames."""
    frames = unpack_steps(np.asarray(steps).reshape(MAX_STEPS, STEP_DIM), mask)
    present = np.abs(frames).sum(axis=1) > 0
    last = int(np.flatnonzero(present)[-1]) + 1 if present.any() else 0
    if last == 0:
        raise InputError("the steps hold no motion (every frame is zero padding)")
    return frames_to_vectors(frames[:last], method, stats)


# ---------------------------------------------------------------------------------------------
# The stage: scene -> files


def synthesize(scene: Scene, out_dir: str | Path, config: SynthesisConfig | None = None,
               robot: Robot | None = None) -> SynthesisResult:
    """Render the scene, retarget its robot motion to Pepper, write timeline and report."""
    config = config or SynthesisConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    driver = scene.robot_motion
    result = retarget(driver.vectors, config.retarget)
    timeline_config = config.timeline
    timeline = build_timeline(result.angles, timeline_config)
    timeline_path = timeline.write(out / TIMELINE_NAME)

    panels = [Panel(m.title, vectors_to_coordinates(m.vectors, m.lengths)) for m in scene.motions]
    if config.show_robot:
        robot_angles = timeline_angles(timeline, driver.vectors.shape[0], timeline_config.fps,
                                       config.interpolation)
        panels.append(Panel(f"Pepper (1/{timeline_config.key_every} keys)",
                            pepper_keypoints(robot_angles), ROBOT_STYLE))
    video = render_video(panels, out / f"{VIDEO_NAME}.{config.video_format}", config.render,
                         scene.words)
    errors = tuple(key_rate_error(result, k, timeline_config.fps, config.interpolation)
                   for k in config.key_rates)
    report = {
        "scene": scene.name,
        "panels": [p.title for p in panels],
        "robot_motion": driver.title,
        "n_frames": int(driver.vectors.shape[0]),
        "fps": timeline_config.fps,
        "timeline": {"key_every": timeline_config.key_every,
                     "speed_fraction": timeline_config.speed_fraction,
                     "first_key_s": timeline_config.first_key_s,
                     "speed_limited": list(timeline.speed_limited), "valid": True},
        "deviation_deg": result.summary(),
        "key_rate_error_deg": [asdict(e) for e in errors],
        "avatar": {"path": video.path.name, "frames": video.n_frames,
                   "render_fps": round(video.render_fps, 1)},
        "words": [asdict(w) for w in scene.words],
        "per_frame": result.report(),
    }
    report_path = out / REPORT_NAME
    report_path.write_text(json.dumps(report, indent=1))
    if robot is not None:
        robot.play(timeline)
    return SynthesisResult(video=video.path, timeline=timeline_path, report=report_path,
                           n_frames=video.n_frames, render_fps=video.render_fps,
                           key_rate_errors=errors)


# No cache on this task: its outputs are files in a folder the caller names, and a cache hit
# would hand back paths that may since have been deleted; a scene renders in about a second.
@task(name="synthesize", retries=1, retry_delay_seconds=2, cache_policy=NO_CACHE)
def synthesize_task(scene: Scene, out_dir: str, config: SynthesisConfig | None = None,
                    robot_url: str | None = None) -> SynthesisResult:
    """Avatar video + validated Pepper timeline + deviation report for one scene."""
    logger = get_run_logger()
    result = synthesize(scene, out_dir, config, NaoqiRobot(robot_url) if robot_url else None)
    worst = max((e.mean_vs_full_rate for e in result.key_rate_errors), default=0.0)
    logger.info("synthesized %s: %d frames at %.0f frames/s drawn; key-rate error up to %.2f deg",
                scene.name, result.n_frames, result.render_fps, worst)
    return result


# ---------------------------------------------------------------------------------------------
# Registered models (tasks/learning/registry.py names them; tasks/learning/train.py logs them
# with mlflow.pytorch)


@dataclass(frozen=True, eq=False)
class LoadedModel:
    """A registered listening/speaking model with what it was trained on."""

    model: Any  # models.seq2seq.SpeakingModel | ListeningModel
    kind: str
    method: str
    show: str
    name: str
    version: str

    def generate(self, word_vectors: np.ndarray, word_mask: np.ndarray,
                 input_steps: np.ndarray | None = None,
                 step_mask: np.ndarray | None = None) -> np.ndarray:
        """One window: (7, 360) word vectors + (7,) mask [+ speaker steps] -> (7, 360) steps."""
        import torch

        words = torch.as_tensor(np.asarray(word_vectors, np.float32).reshape(1, MAX_STEPS,
                                                                             WORD_DIM))
        wmask = torch.as_tensor(np.asarray(word_mask, bool).reshape(1, MAX_STEPS))
        if self.kind == "listening":
            if input_steps is None or step_mask is None:
                raise InputError("the listening model needs the speaker's steps and step mask")
            steps = torch.as_tensor(np.asarray(input_steps, np.float32).reshape(
                1, MAX_STEPS, STEP_DIM))
            smask = torch.as_tensor(np.asarray(step_mask, bool).reshape(1, MAX_STEPS))
            out = self.model.generate(words, wmask, steps, smask)
        else:
            out = self.model.generate(words, wmask)
        return out[0].numpy()  # (7, 360)


def load_registered_model(settings: Settings, kind: str, alias: str = "champion") -> LoadedModel:
    """The registry's `kind` model at `alias` (e.g. champion) or version number."""
    from mlflow.exceptions import MlflowException

    from tasks.core import mlflow_store
    from tasks.learning import registry, served_model

    client = mlflow_store.configure(settings)
    name = registry.model_name(kind)
    try:
        version = client.get_model_version(name, alias) if alias.isdigit() else \
            client.get_model_version_by_alias(name, alias)
    except MlflowException as exc:
        raise InputError(
            f"no registered model {name}@{alias} in {settings.mlflow_tracking_uri}: train one "
            f"(`gesturebot train`) or name an existing alias/version ({exc.message[:120]})"
        ) from None
    method = version.tags.get("gesturebot.method", "vector")
    model = served_model.load_network(f"models:/{name}/{version.version}")
    log.info("loaded %s version %s (%s, method %s)", name, version.version, kind, method)
    return LoadedModel(model=model, kind=kind, method=method,
                       show=version.tags.get("gesturebot.show", ""), name=name,
                       version=str(version.version))


def word_lookup_for(settings: Settings, loaded: LoadedModel):
    """The word vectors the model was trained with (the show's samples name the word model)."""
    from storage_schemas import layout
    from tasks.learning.word_vectors import load_word_lookup, read_word_model

    ids = io.scan("samples", settings).filter(
        (pl.col("show") == loaded.show) & (pl.col("method") == loaded.method)
        & (pl.col("kind") == loaded.kind)
    ).select("word_model_id").unique().collect().get_column("word_model_id").to_list()
    if len(ids) != 1:
        raise InputError(
            f"model {loaded.name} v{loaded.version}: expected one word model among the "
            f"{loaded.show!r} {loaded.kind} samples, found {ids}; rebuild the samples"
        )
    folder = layout.models_dir(settings, layout.WORD_VECTORS_DIR, ids[0])
    return load_word_lookup(read_word_model(folder))


def global_stats(settings: Settings, show: str) -> GlobalStats | None:
    """The show's newest global-normalisation statistics, or None when there are none."""
    rows = io.read("normalization_stats", settings, show=show)
    if rows.height == 0:
        return None
    row = rows.sort("created_at").row(-1, named=True)
    return GlobalStats(k_min=tuple(row["k_min"]), k_max=tuple(row["k_max"]))


# ---------------------------------------------------------------------------------------------
# Scenes from the tables and from text


def _clip_words(settings: Settings, clip_id: str, start_s: float, end_s: float) -> tuple[Word,
                                                                                          ...]:
    words = io.scan("words", settings).filter(
        (pl.col("clip_id") == clip_id) & (pl.col("end_s") > start_s) & (pl.col("start_s") < end_s)
    ).sort("word_index").collect()
    return tuple(Word(r["word"], max(0.0, r["start_s"] - start_s), r["end_s"] - start_s)
                 for r in words.iter_rows(named=True))


def sample_scene(settings: Settings, sample_id: str, model: LoadedModel | None = None,
                 method: str = "vector") -> Scene:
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
    stats = global_stats(settings, row["show"]) if method == "global" else None
    mask = np.asarray(row["step_mask"], bool)
    motions = []
    if row["kind"] == "listening":
        motions.append(Motion(f"speaker ({row['speaker_role']})",
                              steps_to_vectors(row["input_steps"], mask, method, stats)))
    truth = steps_to_vectors(row["target_steps"], mask, method, stats)
    motions.append(Motion(f"ground truth ({row['target_role']})", truth))
    if model is not None:
        steps = model.generate(row["word_vectors"], row["word_mask"], row["input_steps"],
                               row["step_mask"])
        predicted = steps_to_vectors(steps, mask, method, stats)[: truth.shape[0]]
        motions.append(Motion(f"prediction ({model.name} v{model.version})", predicted,
                              drives_robot=True))
    words = _clip_words(settings, row["clip_id"], row["start_s"], row["end_s"])
    return Scene(name=sample_id, motions=tuple(motions), words=words)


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


def clip_scene(settings: Settings, clip_id: str, method: str = "vector") -> Scene:
    """A clip's speaker and listener as the pose stage saw them (ground truth)."""
    rows = _clip_poses(settings, clip_id, method)
    stats = global_stats(settings, rows["show"][0]) if method == "global" else None
    motions = []
    for speaking, label in ((True, "speaker"), (False, "listener")):
        person = _person(rows, speaking)
        motions.append(Motion(f"{label} ({person['role'][0]})",
                              frames_to_vectors(_features(person), method, stats)))
    start = float(rows["time_s"].min())
    end = float(rows["time_s"].max()) + 1 / FPS
    return Scene(name=clip_id, motions=tuple(motions),
                 words=_clip_words(settings, clip_id, start, end))


def _windows(n_frames: int) -> list[tuple[int, int]]:
    """(start, stop) frame ranges of consecutive 70-frame model windows covering n frames."""
    size = MAX_STEPS * FRAMES_PER_STEP
    return [(s, min(s + size, n_frames)) for s in range(0, n_frames, size)]


def listen_scene(settings: Settings, clip_id: str, model: LoadedModel, lookup) -> Scene:
    """The clip's speaker (ground truth) and the listening model's reply, window by window.

    Windows of 70 frames from the clip's first frame; each takes the (at most 7) words whose
    midpoint falls inside it, as the samples stage does. The listener's ground truth, when the
    clip has one, is shown beside the prediction.
    """
    if model.kind != "listening":
        raise ConfigError(f"--listen-to needs a listening model, got {model.name}")
    rows = _clip_poses(settings, clip_id, model.method)
    stats = global_stats(settings, rows["show"][0]) if model.method == "global" else None
    speaker = _person(rows, True)
    frames = _features(speaker)
    start_s = float(speaker["time_s"][0])
    words = _clip_words(settings, clip_id, start_s, start_s + len(frames) / FPS)
    predicted = []
    for lo, hi in _windows(len(frames)):
        chosen = [w.text for w in words
                  if lo / FPS <= (w.start_s + w.end_s) / 2 < hi / FPS][:MAX_STEPS]
        vectors, mask = _word_window(lookup, chosen)
        steps, step_mask = pack_steps(frames[lo:hi].astype(np.float32))
        out = model.generate(vectors, mask, steps, step_mask)
        predicted.append(unpack_steps(out, step_mask)[: hi - lo])
    motions = [Motion(f"speaker ({speaker['role'][0]})", frames_to_vectors(frames, model.method,
                                                                           stats))]
    listener = rows.filter(~pl.col("speaking"))
    if listener.height:
        motions.append(Motion(f"listener ground truth ({listener['role'][0]})",
                              frames_to_vectors(_features(listener), model.method, stats)))
    motions.append(Motion(f"listener ({model.name} v{model.version})",
                          frames_to_vectors(np.concatenate(predicted), model.method, stats),
                          drives_robot=True))
    return Scene(name=f"listen-{clip_id}", motions=tuple(motions), words=words)


_WORD = re.compile(r"[\w']+")


def text_words(text: str) -> list[str]:
    """Lower-case word tokens as the words table stores them ("Hello, you!" -> hello, you)."""
    return [w.strip("'") for w in _WORD.findall(text.lower()) if w.strip("'")]


def _word_window(lookup, words: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    vectors = np.zeros((MAX_STEPS, WORD_DIM), dtype=np.float32)
    mask = np.zeros(MAX_STEPS, dtype=bool)
    if words:
        embedded, _ = lookup.embed(list(words))
        vectors[: len(words)] = embedded
        mask[: len(words)] = True
    return vectors, mask


def text_scene(text: str, model: LoadedModel, lookup,
               stats: GlobalStats | None = None) -> Scene:
    """A sentence through the speaking model, 7 words per window, one 0.4 s step per word."""
    if model.kind != "speaking":
        raise ConfigError(f"--text needs a speaking model, got {model.name}")
    words = text_words(text)
    if not words:
        raise InputError(f"--text {text!r} holds no words")
    chunks = []
    for i in range(0, len(words), MAX_STEPS):
        window = words[i:i + MAX_STEPS]
        vectors, mask = _word_window(lookup, window)
        steps = model.generate(vectors, mask)
        chunks.append(unpack_steps(steps, mask))  # one step per word
    frames = np.concatenate(chunks).reshape(-1, FRAME_DIM)
    timed = tuple(Word(w, i * SECONDS_PER_STEP, (i + 1) * SECONDS_PER_STEP)
                  for i, w in enumerate(words))
    motion = Motion(f"speaking ({model.name} v{model.version})",
                    frames_to_vectors(frames, model.method, stats), drives_robot=True)
    return Scene(name="text", motions=(motion,), words=timed)


NO_MODEL = "none"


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
                method: str = "vector") -> Scene:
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
        loaded = load_registered_model(settings, "speaking", model)
        stats = global_stats(settings, loaded.show) if loaded.method == "global" else None
        return text_scene(text, loaded, word_lookup_for(settings, loaded), stats)
    loaded = load_registered_model(settings, "listening", model)
    return listen_scene(settings, str(listen_to), loaded, word_lookup_for(settings, loaded))
