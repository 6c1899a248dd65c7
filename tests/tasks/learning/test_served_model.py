"""The served model: text (+ speaker keypoints) -> motion + a Pepper timeline, as MLflow pyfunc."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from models.seq2seq import build_model
from storage_schemas.core.errors import ConfigError, InputError
from storage_schemas.core.skeleton import FRAME_DIM, N_KEYPOINTS, WORD_DIM
from tasks import pepper
from tasks.gesture.normalize import GlobalStats, normalize_vector, rotate
from tasks.learning import served_model as M
from tasks.learning.train import model_config
from tests.models.factories import VOCAB, write_samples

HIDDEN = 16


def _generator(kind: str, method: str = "vector", stats: GlobalStats | None = None,
               seed: int = 0, **variant: bool) -> M.MotionGenerator:
    import torch

    torch.manual_seed(seed)
    network = build_model(kind, model_config(hidden_size=HIDDEN, **variant))
    rng = np.random.default_rng(seed)
    vocabulary = M.Vocabulary(VOCAB, rng.normal(0, 0.5, (len(VOCAB), WORD_DIM)).astype(
        np.float32), np.full(WORD_DIM, 0.25, np.float32))
    card = M.ModelCard(kind=kind, method=method, show="tiny", network=network.config,
                       stats=stats, word_model_id="w", dataset_fingerprint="f" * 64)
    return M.MotionGenerator(network, vocabulary, card)


def _person(n_frames: int, seed: int = 1) -> np.ndarray:
    """(T, 12, 3) a plausible moving upper body in the paper's frame (metres)."""
    from tasks.gesture.normalize import vectors_to_coordinates

    rest = np.zeros((N_KEYPOINTS, 3))
    rest[1:, 2] = 1.0
    rng = np.random.default_rng(seed)
    wobble = rng.normal(0, 0.2, (n_frames, N_KEYPOINTS, 3)).cumsum(axis=0) * 0.05
    vectors = rest[None] + wobble
    return vectors_to_coordinates(vectors)


def test_vocabulary_embeds_known_words_and_marks_the_others():
    vocabulary = _generator("speaking").vocabulary
    vectors, oov = vocabulary.embed(["you", "zebra"])
    assert oov.tolist() == [False, True]
    np.testing.assert_array_equal(vectors[0], vocabulary.vectors[VOCAB.index("you")])
    np.testing.assert_array_equal(vectors[1], vocabulary.oov_vector)
    window, mask = vocabulary.window(["hello", "you"])
    assert window.shape == (7, WORD_DIM) and mask.tolist() == [True, True] + [False] * 5
    assert not window[2:].any()
    with pytest.raises(InputError, match="at most 7"):
        vocabulary.window(["you"] * 8)


def test_card_round_trips_and_refuses_what_cannot_drive_a_body():
    stats = GlobalStats((-1, -1, -1), (1, 1, 2))
    card = _generator("listening", "global", stats).card
    assert M.ModelCard.from_json(card.to_json()) == card
    with pytest.raises(ConfigError, match="cannot drive a body"):
        M.ModelCard("speaking", "individual", "s", card.network)
    with pytest.raises(ConfigError, match="training stats"):
        M.ModelCard("speaking", "global", "s", card.network)
    with pytest.raises(InputError, match="format"):
        M.ModelCard.from_json(card.to_json() | {"format_version": 99})


def test_speaking_gives_one_step_per_word_across_windows():
    generator = _generator("speaking")
    words = M.text_words("Hello you, big big me! What yes you hello, you?")
    motion = generator.speak(words)
    assert len(words) == 10 and motion.features.shape == (100, FRAME_DIM)
    assert motion.vectors.shape == (100, N_KEYPOINTS, 3)
    assert motion.words[-1] == ("you", pytest.approx(3.6), pytest.approx(4.0))
    with pytest.raises(InputError, match="no words"):
        generator.speak([])
    with pytest.raises(ConfigError, match="listening model"):
        generator.listen(np.zeros((10, FRAME_DIM)), ["you"])


def test_listening_follows_the_speakers_frames_and_word_times():
    generator = _generator("listening")
    keypoints = _person(95)
    features = M.keypoints_to_features(keypoints, "vector")
    # the features are the rotated, vector-normalised body (paper IV-D, IV-E)
    expected, _ = normalize_vector(rotate(keypoints)[0])
    np.testing.assert_allclose(features.reshape(-1, 12, 3), expected, atol=1e-5)
    motion = generator.listen(features, ["you", "big"], [0.2, 3.1])
    assert motion.features.shape == (95, FRAME_DIM)
    # a word's window is the one holding its midpoint: 'big' (3.1-3.5 s) is in the second
    # window (frames 70-94); moved to 0.6 s it joins the first, and both windows change
    moved = generator.listen(features, ["you", "big"], [0.2, 0.6])
    assert not np.allclose(motion.features[:70], moved.features[:70])
    assert not np.allclose(motion.features[70:], moved.features[70:])
    assert motion.words[1] == ("big", 3.1, pytest.approx(3.5))
    with pytest.raises(InputError, match="one finite time per word"):
        generator.listen(features, ["you"], [0.1, 0.2])
    with pytest.raises(InputError, match="must not decrease"):
        generator.listen(features, ["you", "big"], [1.0, 0.5])
    with pytest.raises(InputError, match=r"\(T, 12, 3\)"):
        M.keypoints_to_features(np.zeros((4, 11, 3)), "vector")


def test_global_models_turn_features_back_into_a_body_with_their_stats():
    stats = GlobalStats((-0.5, -0.5, -0.2), (0.5, 0.5, 0.9))
    generator = _generator("speaking", "global", stats)
    motion = generator.speak(["hello", "you"])
    norms = np.linalg.norm(motion.vectors[:, 1:], axis=-1)
    assert np.allclose(norms[norms > 0], 1.0, atol=1e-5)


def test_artifacts_round_trip_to_the_same_motion(tmp_path):
    generator = _generator("listening", seed=3)
    loaded = M.MotionGenerator.load(generator.save(tmp_path / "artifacts"))
    features = M.keypoints_to_features(_person(30), "vector")
    np.testing.assert_array_equal(generator.listen(features, ["you"]).features,
                                  loaded.listen(features, ["you"]).features)
    assert loaded.card == generator.card and loaded.vocabulary.words == VOCAB


@pytest.mark.parametrize("kind", ["speaking", "listening"])
def test_pyfunc_model_loads_alone_and_predicts_motion_and_a_valid_timeline(settings, kind,
                                                                           monkeypatch):
    import mlflow
    import mlflow.pyfunc

    from tasks.core import mlflow_store

    monkeypatch.setenv("MLFLOW_TRACKING_URI", settings.mlflow_tracking_uri)
    generator = _generator(kind)
    with mlflow_store.start_run(settings, "tiny", run_name=f"served-{kind}"):
        info = M.log_served_model(generator, f"gesturebot-{kind}")
    assert info.signature is not None and info.saved_input_example_info is not None
    assert "gesturebot" in " ".join(M._requirements())
    model = mlflow.pyfunc.load_model(info.model_uri)
    row = {"text": "you know this is big"}
    if kind == "listening":
        row |= {"speaker_keypoints": _person(50).tolist(), "word_starts_s": [0.0, 0.4, 0.8,
                                                                            1.0, 1.5]}
    [out] = model.predict(pd.DataFrame([row]), params={"key_every": 5})
    n = 50  # speaking: 5 words x 10 frames; listening: the speaker's 50 frames
    assert out["n_frames"] == n and np.asarray(out["keypoints"]).shape == (n, 12, 3)
    assert [w["word"] for w in out["words"]] == ["you", "know", "this", "is", "big"]
    timeline = pepper.Timeline.from_json(out["pepper_timeline"])
    pepper.validate_timeline(timeline)
    assert len(timeline.time_lists[0]) == len(pepper.key_frame_indices(n, 5))
    network = M.load_network(info.model_uri)
    assert kind == network.KIND
    if kind == "listening":
        with pytest.raises(Exception, match="speaker_keypoints"):
            model.predict(pd.DataFrame([{"text": "hi"}]))


def test_generator_for_takes_the_vocabulary_the_samples_were_built_with(settings):
    write_samples(settings, kinds=("speaking",))
    network = build_model("speaking", model_config(hidden_size=HIDDEN))
    generator = M.generator_for(settings, network, "tiny", "speaking", "vector", "fp")
    assert generator.card.word_model_id == "synthetic"
    assert set(generator.vocabulary.words) == set(VOCAB)
    with pytest.raises(InputError, match="expected one word model"):
        M.generator_for(settings, network, "other-show", "speaking", "vector")


@pytest.mark.slow
def test_mlflow_models_serve_answers_a_json_request_for_the_champion(settings, tmp_path):
    """`mlflow models serve -m models:/gesturebot-speaking@champion` on 127.0.0.1, over HTTP."""
    import json
    import os
    import subprocess
    import sys
    import time
    import urllib.request
    from pathlib import Path

    from tasks.core import mlflow_store
    from tasks.learning import registry
    from tasks.learning.train import TrainConfig, train
    from tests.flows.conftest import free_port, stop

    write_samples(settings, kinds=("speaking",))
    trained = train(settings, "tiny", "speaking", "vector", "both",
                    TrainConfig(model=model_config(hidden_size=HIDDEN), max_epochs=2,
                                batch_size=16, progress=False))
    mlflow_store.client(settings).set_registered_model_alias(
        trained.model_name, registry.CHAMPION, trained.model_version)
    port = free_port()
    # mlflow runs `uvicorn` from PATH: the environment's bin folder must be on it
    bin_dir = str(Path(sys.executable).parent)
    env = {**os.environ, "MLFLOW_TRACKING_URI": settings.mlflow_tracking_uri,
           "PATH": f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}"}
    log = tmp_path / "serve.log"
    with log.open("wb") as out:
        process = subprocess.Popen(
            [str(Path(bin_dir) / "mlflow"), "models", "serve", "-m",
             "models:/gesturebot-speaking@champion", "--env-manager", "local",
             "-h", "127.0.0.1", "-p", str(port)],
            cwd=tmp_path, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 180
        while True:
            assert process.poll() is None, log.read_text()[-3000:]
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/ping", timeout=2):
                    break
            except OSError:
                assert time.monotonic() < deadline, log.read_text()[-3000:]
                time.sleep(0.5)
        body = json.dumps({"dataframe_records": [{"text": "hello you"}, {"text": "big"}],
                           "params": {"key_every": 5}}).encode()
        request = urllib.request.Request(f"http://127.0.0.1:{port}/invocations", body,
                                         {"Content-Type": "application/json"})
        with urllib.request.urlopen(request, timeout=60) as response:
            answer = json.loads(response.read())
    finally:
        stop(process)
    first, second = answer["predictions"]
    assert first["n_frames"] == 20 and second["n_frames"] == 10
    assert np.asarray(first["keypoints"]).shape == (20, 12, 3)
    timeline = pepper.Timeline.from_json(first["pepper_timeline"])
    pepper.validate_timeline(timeline)
    assert len(timeline.time_lists[0]) == len(pepper.key_frame_indices(20, 5))


VARIANTS = [{}, {"role_input": True}, {"word_timing": True}, {"word_onsets": True},
            {"prosody": True}]
VARIANT_IDS = ["paper", "role", "timing", "onsets", "prosody"]


@pytest.mark.parametrize("variant", VARIANTS, ids=VARIANT_IDS)
@pytest.mark.parametrize("kind", ["speaking", "listening"])
def test_first_steps_equal_the_full_window_computed_only_that_far(kind, variant):
    generator = _generator(kind, seed=4, **variant)
    words = ["hello", "you", "big", "zebra"]
    speaker, mask = None, None
    if kind == "listening":
        from tasks.gesture.packing import pack_steps

        speaker, mask = pack_steps(M.keypoints_to_features(_person(40), "vector"))
    full = generator.window(words, speaker, mask)
    for n in (1, 3, 4):
        np.testing.assert_allclose(generator.first_steps(words, n, speaker, mask), full[:n],
                                   rtol=1e-5, atol=1e-6)
    if kind == "listening":  # a window without words (listeners react to pauses)
        np.testing.assert_allclose(generator.first_steps([], 2, speaker, mask),
                                   generator.window([], speaker, mask)[:2], rtol=1e-5, atol=1e-6)


def test_importing_the_pyfunc_model_warns_nothing_in_a_fresh_process():
    # MLflow checks a PythonModel's `predict` hints when the class is defined: without a hint it
    # printed a yellow warning in every worker process (69 times in one demo).
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-W", "always", "-c",
                           "import tasks.learning.served_model"],
                          capture_output=True, text=True, timeout=300, check=True)
    assert "type hints" not in done.stderr, done.stderr


@pytest.mark.parametrize("variant", VARIANTS, ids=VARIANT_IDS)
@pytest.mark.parametrize("kind", ["speaking", "listening"])
def test_batched_last_steps_equal_each_windows_first_steps(kind, variant):
    """The live batch path (fused one-layer decoder) gives each request's step of its own
    window, for the paper's model and the variants (a role-input model makes the host's)."""
    from tasks.gesture.packing import pack_steps

    generator = _generator(kind, seed=6, **variant)
    words = ["hello", "you", "big", "zebra", "show", "you", "hello"]
    steps, mask = pack_steps(M.keypoints_to_features(_person(70, seed=3), "vector"))
    if kind == "speaking":
        steps = mask = None
    requests = [M.StepRequest(tuple(words[:n]), n, steps, mask) for n in (7, 2, 5)]
    want = np.stack([generator.first_steps(r.words, r.n_steps, steps, mask)[-1]
                     for r in requests])
    np.testing.assert_allclose(generator.last_steps(requests), want, rtol=1e-4, atol=1e-5)
    if variant:
        import torch

        network = generator.network
        with torch.inference_mode():
            w, m = generator.vocabulary.window(words)
            host = network.generate(torch.from_numpy(w)[None], torch.from_numpy(m)[None],
                                    *([] if kind == "speaking" else
                                      [torch.from_numpy(steps)[None],
                                       torch.from_numpy(mask)[None]]))
        np.testing.assert_allclose(generator.window(words, steps, mask), host[0].numpy(),
                                   rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("kind", ["speaking", "listening"])
def test_a_windows_encoder_cache_gives_the_steps_computed_without_it(kind):
    """Steps 1..7 of a live window with one EncoderCache (each step encodes only what is new)
    equal the uncached steps, also where an earlier speaker step changed in between (its
    frames arrived) or the window's words changed (a cache hit only on an equal prefix)."""
    from tasks.gesture.packing import pack_steps

    generator = _generator(kind, seed=5)
    words = ["hello", "you", "big", "zebra", "show", "you", "hello"]
    body = M.keypoints_to_features(_person(70, seed=2), "vector")
    cache = M.EncoderCache()

    def request(n: int, held: bool, cached: bool, text: list[str] = words) -> M.StepRequest:
        if kind == "speaking":
            return M.StepRequest(tuple(text[:n]), n, cache=cache if cached else None)
        frames = body[: n * 10].copy()
        if held:  # the last step's frames not received yet: the previous frame held
            frames[(n - 1) * 10:] = frames[(n - 1) * 10 - 1] if n > 1 else frames[0]
        steps, mask = pack_steps(frames)
        return M.StepRequest(tuple(text[: n // 2]), n, steps, mask,
                             cache if cached else None)

    owner = id(generator.network)
    for n in range(1, 8):
        r = request(n, True, True)
        if kind == "speaking" and n > 1:  # only the new word is encoded
            assert cache.prefix(owner, "text", generator.vocabulary.embed(r.words)[0]) == n - 1
        if kind == "listening" and n > 2:  # the step whose frames arrived is read again
            valid = r.speaker_steps[r.step_mask]
            assert cache.prefix(owner, "keypoints", valid) == n - 2
        got = generator.last_steps([r])
        want = generator.last_steps([request(n, True, False)])
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    # a batch mixing cached rows (some hits) and a row whose words differ from the cache's
    other = ["zebra"] * 7
    batch = [request(7, False, True), request(4, False, False), request(5, False, True, other)]
    alone = [generator.last_steps([request(7, False, False)]),
             generator.last_steps([request(4, False, False)]),
             generator.last_steps([request(5, False, False, other)])]
    np.testing.assert_allclose(generator.last_steps(batch), np.concatenate(alone),
                               rtol=1e-5, atol=1e-6)
    assert cache.prefix(id(generator.network), "text", np.zeros((1, WORD_DIM), np.float32)) == 0
