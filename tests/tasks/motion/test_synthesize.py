"""Synthesis stage: steps <-> vectors, scenes from real tables, files written, registered models."""

from __future__ import annotations

import datetime as dt
import json

import av
import numpy as np
import pytest

from models.seq2seq import Seq2SeqConfig
from storage_schemas import io, layout, views
from storage_schemas.core.errors import ConfigError, InputError, InvalidIdError
from storage_schemas.core.settings import Settings
from storage_schemas.core.skeleton import FRAME_DIM, MAX_STEPS, SKELETON, STEP_DIM, WORD_DIM
from tasks import pepper
from tasks.gesture.normalize import GlobalStats, normalize_global, normalize_vector, rotate
from tasks.gesture.packing import pack_steps
from tasks.learning.served_model import (
    ModelCard,
    MotionGenerator,
    Vocabulary,
    frames_to_vectors,
    text_words,
)
from tasks.motion import scenes as SC
from tasks.motion import synthesize as S
from tasks.motion.avatar import Word
from tasks.motion.champion import RegisteredModel, load_registered_model
from tasks.motion.scene import Motion, Scene, steps_to_vectors

SHOW, VIDEO, CLIP = "demo", "ep0001", "ep0001-c0001"


def person_coordinates(n: int, phase: float = 0.0) -> np.ndarray:
    """(n, 12, 3) metres, paper frame: a body whose left forearm waves (built in the test)."""
    base = {
        "belly": (0, 0, 0), "chest": (0, 0, 0.25), "neck": (0, 0, 0.36), "head_top": (0, 0, 0.56),
        "left_shoulder": (0.17, 0, 0.27), "right_shoulder": (-0.17, 0, 0.27),
        "left_elbow": (0.25, -0.1, 0.1), "right_elbow": (-0.19, 0, 0.05),
        "left_wrist": (0.3, -0.3, 0.2), "right_wrist": (-0.2, -0.15, -0.1),
        "left_hip": (0.12, 0, -0.22), "right_hip": (-0.12, 0, -0.22),
    }
    k = np.tile(np.array([base[n] for n in SKELETON.names], dtype=float), (n, 1, 1))
    t = np.arange(n) / 25.0
    k[:, SKELETON.index("left_wrist"), 0] += 0.1 * np.sin(2 * np.pi * t + phase)
    return k


def vector_frames(k: np.ndarray) -> np.ndarray:
    vectors, flags = normalize_vector(rotate(k)[0])
    assert not flags.any()
    return vectors.reshape(len(k), FRAME_DIM)


def test_steps_to_vectors_drops_padding_and_inverts_packing():
    frames = vector_frames(person_coordinates(34))
    steps, mask = pack_steps(frames)
    vectors = steps_to_vectors(steps.reshape(-1), mask, "vector")
    assert vectors.shape == (34, 12, 3)  # 4 steps = 40 frames, 6 of them zero padding
    assert np.allclose(vectors.reshape(34, FRAME_DIM), frames, atol=1e-6)
    with pytest.raises(ConfigError, match="individual"):
        steps_to_vectors(steps, mask, "individual")
    with pytest.raises(InputError, match="no motion"):
        steps_to_vectors(np.zeros((MAX_STEPS, STEP_DIM)), mask, "vector")


def test_global_motion_is_denormalised_before_it_becomes_vectors():
    k = rotate(person_coordinates(20))[0]
    stats = GlobalStats(k_min=(-0.5, -0.5, -0.3), k_max=(0.6, 0.4, 0.8))
    normalized, _ = normalize_global(k, stats)
    vectors = frames_to_vectors(normalized.reshape(20, FRAME_DIM), "global", stats)
    assert np.allclose(vectors, normalize_vector(k)[0], atol=1e-6)
    with pytest.raises(InputError, match="statistics"):
        frames_to_vectors(normalized.reshape(20, FRAME_DIM), "global", None)


def test_synthesize_writes_a_video_a_valid_timeline_and_the_report(tmp_path):
    truth = vector_frames(person_coordinates(60)).reshape(60, 12, 3)
    other = vector_frames(person_coordinates(60, phase=1.0)).reshape(60, 12, 3)
    scene = Scene("unit", (Motion("ground truth", truth),
                             Motion("prediction", other, drives_robot=True)),
                    words=(Word("hello", 0.0, 0.4),))
    result = S.synthesize(scene, tmp_path / "out")
    with av.open(str(result.video)) as container:
        assert sum(1 for _ in container.decode(video=0)) == 60
    timeline = pepper.Timeline.from_json(json.loads(result.timeline.read_text()))
    pepper.validate_timeline(timeline)
    assert len(timeline.time_lists[0]) == len(pepper.key_frame_indices(60, 10))
    report = json.loads(result.report.read_text())
    assert report["robot_motion"] == "prediction" and report["n_frames"] == 60
    assert [e["key_every"] for e in report["key_rate_error_deg"]] == [10, 5, 3]
    assert len(report["per_frame"]) == 60
    assert report["deviation_deg"]["left_upper_arm_max_deg"] >= 0.0
    # the robot follows the prediction: its timeline equals retargeting that motion alone
    alone = pepper.build_timeline(pepper.retarget(other).angles)
    assert timeline.angle_lists == alone.angle_lists


class _Recorder:
    """Test double for a Robot: records what it was asked to play."""

    def __init__(self) -> None:
        self.played: list[pepper.Timeline] = []

    def play(self, timeline: pepper.Timeline) -> None:
        self.played.append(timeline)


def test_synthesize_plays_the_timeline_on_the_robot_it_is_given(tmp_path):
    robot = _Recorder()
    motion = Motion("m", vector_frames(person_coordinates(12)).reshape(12, 12, 3))
    S.synthesize(Scene("r", (motion,)), tmp_path, S.SynthesisConfig(video_format="gif"), robot)
    assert len(robot.played) == 1 and (tmp_path / "avatar.gif").is_file()


# --- scenes from real tables ------------------------------------------------------------------


def write_words(settings, texts=("so", "big", "right")) -> None:
    rows = [{"show": SHOW, "video_id": VIDEO, "clip_id": CLIP, "word_index": i, "word": w,
             "raw": w, "start_s": 10.0 + 0.5 * i, "end_s": 10.4 + 0.5 * i, "speaker": "host",
             "source": "ground_truth", "approximate": False} for i, w in enumerate(texts)]
    io.write_partition("words", rows, settings, show=SHOW, video_id=VIDEO)


def write_listening_sample(settings) -> np.ndarray:
    speaker = vector_frames(person_coordinates(50))
    listener = vector_frames(person_coordinates(50, phase=2.0))
    input_steps, mask = pack_steps(speaker)
    target_steps, _ = pack_steps(listener)
    row = {
        "method": "vector", "kind": "listening", "show": SHOW, "video_id": VIDEO,
        "sample_id": f"{CLIP}-f000250", "clip_id": CLIP, "start_frame": 250,
        "start_s": 10.0, "end_s": 12.0, "split": "test", "speaker_role": "host",
        "target_role": "guest", "words": ["so", "big", "right"], "n_words": 3,
        "n_words_spoken": 3, "n_steps": int(mask.sum()),
        "word_vectors": np.zeros(MAX_STEPS * WORD_DIM, np.float32).tolist(),
        "word_mask": [True, True, True] + [False] * 4, "oov_mask": [False] * MAX_STEPS,
        "input_steps": input_steps.reshape(-1).tolist(),
        "target_steps": target_steps.reshape(-1).tolist(),
        "step_mask": mask.tolist(), "word_model_id": "w2v-test",
    }
    io.write_partition("samples", [row], settings, method="vector", kind="listening", show=SHOW,
                       video_id=VIDEO)
    return listener.reshape(50, 12, 3)


class _Vocabulary(Vocabulary):
    """A vocabulary that records what it was asked to embed (every word: a vector of ones)."""

    def embed(self, words):
        self.__dict__.setdefault("calls", []).append(list(words))
        return np.ones((len(words), WORD_DIM), np.float32), np.zeros(len(words), bool)


def registered(network, kind: str, version: str = "1") -> RegisteredModel:
    """A RegisteredModel around a test-double network."""
    card = ModelCard(kind=kind, method="vector", show=SHOW,
                     network=Seq2SeqConfig(WORD_DIM, STEP_DIM, MAX_STEPS, 16))
    vocabulary = _Vocabulary((), np.zeros((0, WORD_DIM), np.float32),
                             np.zeros(WORD_DIM, np.float32))
    return RegisteredModel(MotionGenerator(network, vocabulary, card), f"gesturebot-{kind}",
                           version)


class _EchoModel:
    """Test double for a registered listening model: answers with the speaker's own steps."""

    def eval(self):
        return self

    def generate(self, words, word_mask, steps, step_mask):
        assert words.shape == (1, MAX_STEPS, WORD_DIM) and steps.shape == (1, MAX_STEPS, STEP_DIM)
        return steps.clone()


def test_sample_scene_shows_speaker_truth_and_prediction_with_the_words(settings):
    listener = write_listening_sample(settings)
    write_words(settings)
    fake = registered(_EchoModel(), "listening", "3")
    scene = SC.sample_scene(settings, f"{CLIP}-f000250", fake)
    titles = [m.title for m in scene.motions]
    assert titles == ["speaker (host)", "ground truth (guest)",
                      "prediction (gesturebot-listening v3)"]
    assert np.allclose(scene.motions[1].vectors, listener, atol=1e-6)
    assert np.allclose(scene.motions[2].vectors, scene.motions[0].vectors)  # the echo
    assert scene.robot_motion is scene.motions[2]
    assert [w.text for w in scene.words] == ["so", "big", "right"]
    assert scene.words[1].start_s == pytest.approx(0.5)  # times from the window's start
    truth_only = SC.sample_scene(settings, f"{CLIP}-f000250")
    assert len(truth_only.motions) == 2 and truth_only.robot_motion is truth_only.motions[0]
    with pytest.raises(InputError, match="no vector sample"):
        SC.sample_scene(settings, "nope")


def write_poses_normalized(settings, n: int = 30) -> None:
    rows = []
    for role, speaking, phase in (("host", True, 0.0), ("guest", False, 1.5)):
        frames = vector_frames(person_coordinates(n, phase))
        for f in range(n):
            rows.append({"method": "vector", "show": SHOW, "video_id": VIDEO, "clip_id": CLIP,
                         "frame": 250 + f, "time_s": 10.0 + f / 25, "role": role,
                         "speaking": speaking, "features": frames[f].tolist(), "theta": 0.0,
                         "valid": True, "flags": 0, "stats_id": None})
    io.write_partition("poses_normalized", rows, settings, method="vector", show=SHOW,
                       video_id=VIDEO)


def test_clip_scene_is_both_people_from_poses_normalized(settings):
    write_poses_normalized(settings, n=25)  # 10.0 s to 11.0 s
    write_words(settings)
    scene = SC.clip_scene(settings, CLIP)
    assert [m.title for m in scene.motions] == ["speaker (host)", "listener (guest)"]
    assert all(m.vectors.shape == (25, 12, 3) for m in scene.motions)
    assert [w.text for w in scene.words] == ["so", "big"]  # "right" starts as the clip ends
    with pytest.raises(InputError, match="gesturebot build"):
        SC.clip_scene(settings, "ep0001-c9999")


def test_listen_scene_runs_the_model_window_by_window(settings):
    write_poses_normalized(settings, n=90)  # two windows: 70 + 20 frames
    write_words(settings)
    fake = registered(_EchoModel(), "listening")
    scene = SC.listen_scene(settings, CLIP, fake)
    assert [m.title for m in scene.motions][-1] == "listener (gesturebot-listening v1)"
    assert np.allclose(scene.motions[-1].vectors, scene.motions[0].vectors, atol=1e-6)
    # the second window has no words to embed
    assert fake.generator.vocabulary.calls == [["so", "big", "right"]]


def _with_card(model: RegisteredModel, **changes) -> RegisteredModel:
    import dataclasses

    generator = model.generator
    card = dataclasses.replace(generator.card, **changes)
    return dataclasses.replace(model, generator=MotionGenerator(generator.network,
                                                                generator.vocabulary, card))


def test_a_sample_scene_embeds_words_with_the_models_own_word_model(settings):
    """The prediction uses the word model the registered model was trained with: the row's
    stored vectors when the same one embedded them, its own vocabulary otherwise."""
    write_listening_sample(settings)
    write_words(settings)
    same = _with_card(registered(_EchoModel(), "listening"), word_model_id="w2v-test")
    SC.sample_scene(settings, f"{CLIP}-f000250", same)
    assert "calls" not in same.generator.vocabulary.__dict__  # the row's vectors, as stored
    other = _with_card(registered(_EchoModel(), "listening"), word_model_id="w2v-older")
    SC.sample_scene(settings, f"{CLIP}-f000250", other)
    assert other.generator.vocabulary.calls == [["so", "big", "right"]]


def test_a_global_model_refuses_motion_normalised_with_other_statistics(settings):
    trained_with = GlobalStats(k_min=(-1.0, -1.0, -1.0), k_max=(1.0, 1.0, 1.0))
    model = _with_card(registered(_EchoModel(), "listening", "4"), method="global",
                       stats=trained_with)
    with pytest.raises(InputError, match="no normalisation statistics any more"):
        SC.require_training_statistics(settings, model, SHOW)

    def write_stats(k_min, k_max):
        io.write_partition("normalization_stats", [{
            "stats_id": "s1", "show": SHOW, "split": "train", "k_min": list(k_min),
            "k_max": list(k_max), "n_frames": 10, "n_videos": 2,
            "created_at": dt.datetime(2026, 1, 1, tzinfo=dt.UTC)}], settings, show=SHOW)

    write_stats(trained_with.k_min, trained_with.k_max)
    SC.require_training_statistics(settings, model, SHOW)  # the same: accepted
    write_stats((-2.0, -1.0, -1.0), trained_with.k_max)
    with pytest.raises(InputError, match="gesturebot-listening v4.*other global statistics"):
        SC.require_training_statistics(settings, model, SHOW)
    vector = registered(_EchoModel(), "listening")
    SC.require_training_statistics(settings, vector, SHOW)  # vector models need none


def test_listening_synthesis_assigns_words_to_windows_by_the_samples_rule(monkeypatch):
    """One word-assignment implementation (paper V-A): the listening model's windows take
    exactly the words `samples.window_words` gives the same windows in the training data."""
    from tasks.learning import samples, served_model

    calls = []
    real = samples.words_in_window

    def spy(*args):
        calls.append(args)
        return real(*args)

    monkeypatch.setattr(served_model, "words_in_window", spy)
    starts = [0.1 + 0.25 * i for i in range(9)] + [3.0, 4.0, 5.7]  # 9 words in window 1
    words = [f"w{i}" for i in range(len(starts))]
    ends = [t + 0.2 for t in starts]
    model = registered(_EchoModel(), "listening")
    frames = vector_frames(person_coordinates(150)).reshape(150, -1)  # 70 + 70 + 10 frames
    model.generator.listen(frames, words, starts, ends)
    midpoints = (np.array(starts) + np.array(ends)) / 2
    expected = []
    for lo, n_steps in ((0, 7), (70, 7), (140, 1)):
        kept = samples.window_words(np.zeros((len(words), WORD_DIM), np.float32),
                                    np.zeros(len(words), bool), midpoints, lo, n_steps).indices
        expected.append([words[i] for i in kept])
    assert len(calls) == 3, "listen() no longer uses samples.words_in_window"
    assert model.generator.vocabulary.calls == [w for w in expected if w]
    assert expected[0] == words[:7]  # at most 7 words per window, the first in time


class _ConstantSpeaker:
    """Test double for a speaking model: the same step (a fixed pose) for every unit."""

    def __init__(self, step: np.ndarray) -> None:
        import torch

        self.step = torch.as_tensor(step, dtype=torch.float32)

    def eval(self):
        return self

    def generate(self, words, word_mask):
        return self.step.expand(1, MAX_STEPS, STEP_DIM).clone()


def test_text_scene_gives_one_step_per_word_across_windows():
    step = np.tile(vector_frames(person_coordinates(1))[0], 10)
    fake = registered(_ConstantSpeaker(step), "speaking", "2")
    text = "So, I think you know this is really big! Right?"
    assert text_words(text)[:3] == ["so", "i", "think"]
    scene = SC.text_scene(text, fake)
    calls = fake.generator.vocabulary.calls
    assert len(calls) == 2 and len(calls[0]) == 7  # 10 words: 7 + 3
    assert scene.motions[0].vectors.shape == (100, 12, 3)
    assert scene.words[-1].end_s == pytest.approx(4.0)
    with pytest.raises(InputError, match="no words"):
        SC.text_scene("!!", fake)
    with pytest.raises(ConfigError, match="speaking model"):
        SC.text_scene("hi", registered(_EchoModel(), "listening"))


# --- a real registered model (MLflow) and the Prefect task -----------------------------------


@pytest.mark.slow
def test_champions_from_the_real_registry_served_and_legacy(settings, monkeypatch):
    # mlflow.set_tracking_uri exports MLFLOW_TRACKING_URI, which Settings.from_env would read in
    # later tests: pin it here so monkeypatch removes it again afterwards
    monkeypatch.setenv("MLFLOW_TRACKING_URI", settings.mlflow_tracking_uri)
    import mlflow.pytorch

    from models.seq2seq import build_model
    from tasks.core import mlflow_store
    from tasks.learning import registry, served_model
    from tasks.learning.train import model_config
    from tests.models.factories import write_samples

    with pytest.raises(InputError, match="no registered model gesturebot-speaking@champion"):
        load_registered_model(settings, "speaking")
    write_samples(settings, kinds=("speaking",))  # show "tiny", its word model included
    network = build_model("speaking", model_config(hidden_size=16)).eval()
    generator = served_model.generator_for(settings, network, "tiny", "speaking", "vector")
    client = mlflow_store.client(settings)
    for served in (True, False):  # a served model, and one registered before served models
        with mlflow_store.start_run(settings, "tiny", run_name="synth-test") as run:
            info = served_model.log_served_model(generator, "gesturebot-speaking") if served \
                else mlflow.pytorch.log_model(network, name="model", pip_requirements=["torch"],
                                              serialization_format="pickle")
        version = registry.register_model(settings, info.model_uri, "speaking", tags={
            "gesturebot.method": "vector", "gesturebot.show": "tiny"})
        client.set_registered_model_alias(version.name, registry.CHAMPION, version.version)
        loaded = load_registered_model(settings, "speaking")
        assert (loaded.kind, loaded.method, loaded.show) == ("speaking", "vector", "tiny")
        assert loaded.version == str(version.version) and loaded.run_id == run.info.run_id
        mask = np.array([True, True] + [False] * 5)
        steps = loaded.generator.generate(np.zeros((MAX_STEPS, WORD_DIM)), mask)
        assert steps.shape == (MAX_STEPS, STEP_DIM) and np.isfinite(steps).all()
        assert loaded.generator.vocabulary.words == generator.vocabulary.words


@pytest.mark.slow
def test_synthesize_task_runs_under_prefect(prefect_harness, tmp_path):
    motion = Motion("m", vector_frames(person_coordinates(20)).reshape(20, 12, 3))
    settings = Settings(data_root=str(tmp_path))
    result = S.synthesize_task(Scene("p", (motion,)), settings, "p")
    assert result.video.is_file() and result.n_frames == 20
    assert result.video.parent == layout.synthesis_dir(settings, "p")
    with pytest.raises(InvalidIdError, match="synthesis name"):
        S.synthesize_task.fn(Scene("p", (motion,)), settings, "../outside")


# --- the command line -------------------------------------------------------------------------


def test_cli_synthesize_renders_a_sample_and_refuses_unclear_requests(settings, monkeypatch,
                                                                       tmp_path):
    from typer.testing import CliRunner

    from flows.cli import app

    monkeypatch.setenv("GESTUREBOT_DATA", settings.data_root)
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)  # the registry under the data root
    write_listening_sample(settings)
    write_words(settings)
    runner = CliRunner()
    out = tmp_path / "cli"
    result = runner.invoke(app, ["synthesize", "--sample", f"{CLIP}-f000250", "--model", "none",
                                 "--out", str(out), "--key-every", "5"])
    assert result.exit_code == 0, result.output
    assert "key frames 1/10" in result.output and "timeline:" in result.output
    assert (out / "avatar.mp4").is_file() and (out / "report.json").is_file()
    timeline = json.loads((out / "pepper_timeline.json").read_text())
    assert len(timeline["timeLists"][0]) == len(pepper.key_frame_indices(50, 5))

    both = runner.invoke(app, ["synthesize", "--text", "hi", "--clip", CLIP, "--out", str(out)])
    assert isinstance(both.exception, ConfigError) and "exactly one" in str(both.exception)
    no_model = runner.invoke(app, ["synthesize", "--text", "hi", "--model", "none",
                                   "--out", str(out)])
    assert isinstance(no_model.exception, ConfigError)
    unregistered = runner.invoke(app, ["synthesize", "--text", "hi", "--out", str(out)])
    assert isinstance(unregistered.exception, InputError)
    assert "gesturebot-speaking@champion" in str(unregistered.exception)


@pytest.mark.slow
def test_synth_show_episode_ground_truth_renders_and_retargets(settings, tmp_path):
    """Real Synth Show truth -> real tables -> normalize stage -> a clip's video and timeline."""
    from tasks.gesture.normalize import normalize_show
    from tasks.sources.synth_show import SynthShowConfig, generate_truth, write_ground_truth_tables

    config = SynthShowConfig(show="synth", n_episodes=1, min_duration_s=20, max_duration_s=20)
    write_ground_truth_tables([generate_truth(config, 0)], settings)
    normalize_show("synth", settings)
    clip = views.clip_status(settings).sort("clip_index").collect().row(0, named=True)
    scene = SC.clip_scene(settings, clip["clip_id"])
    result = S.synthesize(scene, tmp_path)
    with av.open(str(result.video)) as container:
        assert sum(1 for _ in container.decode(video=0)) == clip["n_frames"]
    pepper.validate_timeline(pepper.Timeline.from_json(json.loads(result.timeline.read_text())))
    report = json.loads(result.report.read_text())
    assert report["n_frames"] == clip["n_frames"] and len(scene.words) > 0
    assert all(np.isfinite(v) for v in report["deviation_deg"].values())
    # the generator's arms stay mostly within Pepper's reach: the upper arms are reproduced
    assert report["deviation_deg"]["left_upper_arm_mean_deg"] < 5.0


@pytest.mark.slow
def test_cli_text_and_listen_to_with_registered_champions_end_to_end(settings, monkeypatch,
                                                                       tmp_path):
    """Real tables, word vectors, samples and registry (untrained weights) behind the CLI."""
    from typer.testing import CliRunner

    from flows.cli import app
    from models.seq2seq import build_model
    from tasks.core import mlflow_store
    from tasks.gesture.normalize import normalize_show
    from tasks.learning import registry, served_model
    from tasks.learning.samples import SampleConfig, build_samples
    from tasks.learning.train import model_config
    from tasks.learning.word_vectors import train_word_vectors
    from tasks.sources.synth_show import SynthShowConfig, generate_truth, write_ground_truth_tables

    monkeypatch.setenv("GESTUREBOT_DATA", settings.data_root)
    monkeypatch.setenv("MLFLOW_TRACKING_URI", settings.mlflow_tracking_uri)
    show = "synth"
    config = SynthShowConfig(show=show, n_episodes=1, min_duration_s=20, max_duration_s=20)
    write_ground_truth_tables([generate_truth(config, 0)], settings)
    normalize_show(show, settings)
    build_samples(settings, show, train_word_vectors(settings, show),
                  SampleConfig(methods=("vector",)))
    for kind in ("speaking", "listening"):
        model = build_model(kind, model_config(hidden_size=16)).eval()
        generator = served_model.generator_for(settings, model, show, kind, "vector")
        with mlflow_store.start_run(settings, show, run_name=f"e2e-{kind}"):
            info = served_model.log_served_model(generator, f"gesturebot-{kind}")
        version = registry.register_model(settings, info.model_uri, kind, tags={
            "gesturebot.method": "vector", "gesturebot.show": show})
        mlflow_store.client(settings).set_registered_model_alias(version.name, registry.CHAMPION,
                                                             version.version)
    runner = CliRunner()
    spoken = runner.invoke(app, ["synthesize", "--text", "I think you know this is big, right?",
                                 "--out", str(tmp_path / "text")])
    assert spoken.exit_code == 0, spoken.output
    report = json.loads((tmp_path / "text" / "report.json").read_text())
    assert report["n_frames"] == 8 * 10 and report["robot_motion"].startswith("speaking")
    clip = views.clip_status(settings).sort("clip_index").collect().row(0, named=True)
    listened = runner.invoke(app, ["synthesize", "--listen-to", clip["clip_id"],
                                   "--out", str(tmp_path / "listen"), "--gif"])
    assert listened.exit_code == 0, listened.output
    report = json.loads((tmp_path / "listen" / "report.json").read_text())
    assert report["panels"][0].startswith("speaker") and len(report["panels"]) == 4
    assert report["panels"][-1] == "Pepper (1/10 keys)"
    assert report["n_frames"] == clip["n_frames"]
    assert (tmp_path / "listen" / "avatar.gif").is_file()


def test_the_mp4_speaks_the_words_at_their_times(tmp_path):
    motion = Motion("m", vector_frames(person_coordinates(50)).reshape(50, 12, 3))
    words = (Word("hello", 0.0, 0.4), Word("big", 1.2, 1.6))
    result = S.synthesize(Scene("s", (motion,), words), tmp_path)
    assert result.has_speech
    with av.open(str(result.video)) as container:
        assert sum(1 for _ in container.decode(video=0)) == 50  # the video is copied untouched
    with av.open(str(result.video)) as container:
        audio = np.concatenate([f.to_ndarray().ravel() for f in container.decode(audio=0)])
        rate = container.streams.audio[0].rate
    loud = np.abs(audio) > 0.02
    assert loud[: int(0.4 * rate)].any() and loud[int(1.2 * rate): int(1.7 * rate)].any()
    assert not loud[int(0.55 * rate): int(1.15 * rate)].any()  # silence between the words
    silent = S.synthesize(Scene("s", (motion,)), tmp_path / "silent")
    assert not silent.has_speech  # no words, no sound track
