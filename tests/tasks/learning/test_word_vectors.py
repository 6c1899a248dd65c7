"""Word vectors: CBOW 360-D on the training split only, deterministic, pretrained init, OOV."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from gensim.models import KeyedVectors, Word2Vec

from storage_schemas import io, layout
from storage_schemas.core.errors import ConfigError, InputError
from storage_schemas.core.settings import Settings
from storage_schemas.core.skeleton import WORD_DIM
from tasks.core.splits import split_of
from tasks.learning.word_vectors import (
    META_FILE,
    MODEL_FILE,
    VECTORS_FILE,
    WordVectorConfig,
    corpus_fingerprint,
    fit_word2vec,
    load_pretrained,
    load_word_lookup,
    log_word_model,
    read_word_model,
    train_word_vectors,
    training_sentences,
)
from tests.helpers import REPO_ROOT

SHOW = "talk"
TINY = WordVectorConfig(min_count=1, epochs=5)


def video_in(split: str, skip: tuple[str, ...] = ()) -> str:
    """The first id ep00, ep01, ... that `split_of` puts in `split` (and is not in `skip`)."""
    return next(v for v in (f"ep{i:02d}" for i in range(1000))
                if split_of(v) == split and v not in skip)


TRAIN, VAL, TEST = video_in("train"), video_in("val"), video_in("test")
TRAIN2 = video_in("train", skip=(TRAIN,))


def word_rows(video_id: str, clips: dict[int, list[str]]) -> list[dict]:
    rows = []
    for clip_index, tokens in clips.items():
        for i, token in enumerate(tokens):
            rows.append({
                "show": SHOW, "video_id": video_id, "clip_id": f"{video_id}-c{clip_index:04d}",
                "word_index": i, "word": token, "raw": token, "start_s": 0.4 * i,
                "end_s": 0.4 * i + 0.3, "speaker": "host", "source": "synth",
                "approximate": False,
            })
    return rows


def write_words(settings: Settings, video_id: str, clips: dict[int, list[str]]) -> None:
    io.write_partition("words", word_rows(video_id, clips), settings, show=SHOW,
                       video_id=video_id)


@pytest.fixture
def corpus(settings: Settings) -> Settings:
    """Two training videos, one val and one test video, with words only they contain."""
    write_words(settings, TRAIN, {0: ["i", "love", "this", "show"], 1: ["you", "are", "great"]})
    write_words(settings, TRAIN2, {0: ["this", "is", "great", "you", "know"]})
    write_words(settings, VAL, {0: ["validation", "only", "words"]})
    write_words(settings, TEST, {0: ["test", "secret", "words"]})
    return settings


def test_training_sentences_come_from_training_videos_only(corpus: Settings) -> None:
    words = io.read("words", corpus, show=SHOW)
    sentences, videos = training_sentences(words, TINY.split)
    assert videos == tuple(sorted((TRAIN, TRAIN2)))
    expected = {TRAIN: [["i", "love", "this", "show"], ["you", "are", "great"]],
                TRAIN2: [["this", "is", "great", "you", "know"]]}
    assert sentences == [s for v in sorted(expected) for s in expected[v]]


def test_training_sentences_follow_word_index_not_row_order(settings: Settings) -> None:
    rows = word_rows(TRAIN, {0: ["a", "b", "c"]})
    shuffled = pl.DataFrame(rows[::-1])
    sentences, _ = training_sentences(shuffled, TINY.split)
    assert sentences == [["a", "b", "c"]]


def test_saved_model_is_cbow_with_360_dimensions(corpus: Settings) -> None:
    word_model = train_word_vectors(corpus, SHOW, TINY)
    folder = Path(word_model.path)
    assert folder == Path(layout.models_dir(corpus, "word2vec", word_model.model_id))
    saved = Word2Vec.load(str(folder / MODEL_FILE))
    assert saved.sg == 0  # CBOW
    assert saved.vector_size == WORD_DIM == 360
    assert saved.wv.vectors.shape[1] == 360
    vocabulary = set(saved.wv.key_to_index)
    assert vocabulary == {"i", "love", "this", "show", "you", "are", "great", "is", "know"}
    assert not vocabulary & {"validation", "only", "test", "secret", "words"}
    lookup = KeyedVectors.load(str(folder / VECTORS_FILE))
    assert set(lookup.key_to_index) == vocabulary
    meta = json.loads((folder / META_FILE).read_text())
    sentences, _ = training_sentences(io.read("words", corpus, show=SHOW), TINY.split)
    assert meta["corpus_fingerprint"] == corpus_fingerprint(sentences)
    assert word_model.corpus_fingerprint == meta["corpus_fingerprint"]
    assert word_model.n_tokens == 12 and word_model.n_sentences == 3
    assert read_word_model(folder) == word_model


def test_rerun_reuses_the_model_and_a_new_training_word_gives_a_new_one(
        corpus: Settings) -> None:
    first = train_word_vectors(corpus, SHOW, TINY)
    stamp = (Path(first.path) / MODEL_FILE).stat().st_mtime_ns
    again = train_word_vectors(corpus, SHOW, TINY)
    assert again == first
    assert (Path(first.path) / MODEL_FILE).stat().st_mtime_ns == stamp

    write_words(corpus, VAL, {0: ["more", "validation", "words"]})  # val: same corpus
    assert train_word_vectors(corpus, SHOW, TINY).model_id == first.model_id

    write_words(corpus, TRAIN2, {0: ["this", "is", "new"]})
    changed = train_word_vectors(corpus, SHOW, TINY)
    assert changed.model_id != first.model_id
    assert Path(first.path).is_dir() and Path(changed.path).is_dir()
    assert changed.corpus_fingerprint != first.corpus_fingerprint


def test_training_is_deterministic_across_processes_and_hash_seeds(tmp_path: Path) -> None:
    script = (
        "import sys, numpy as np\n"
        "from storage_schemas import io\n"
        "from storage_schemas.core.settings import Settings\n"
        "from tasks.learning.word_vectors import (WordVectorConfig, train_word_vectors,\n"
        "    load_word_lookup)\n"
        "from tests.tasks.learning.test_word_vectors import SHOW, TRAIN, TRAIN2, write_words\n"
        "s = Settings(data_root=sys.argv[1])\n"
        "write_words(s, TRAIN, {0: 'the host asks the guest about the film'.split()})\n"
        "write_words(s, TRAIN2, {0: 'the guest laughs about the host'.split()})\n"
        "m = train_word_vectors(s, SHOW, WordVectorConfig(min_count=1, epochs=5))\n"
        "v = load_word_lookup(m).vectors\n"
        "np.save(sys.argv[2], v.vectors); print(m.model_id, ' '.join(v.index_to_key))\n"
    )
    outputs = []
    for seed in ("1", "2"):
        env = {**os.environ, "PYTHONHASHSEED": seed, "PYTHONPATH": str(REPO_ROOT)}
        done = subprocess.run(
            [sys.executable, "-c", script, str(tmp_path / seed), str(tmp_path / f"{seed}.npy")],
            check=True, capture_output=True, text=True, env=env, cwd=REPO_ROOT, timeout=120)
        outputs.append(done.stdout.strip().splitlines()[-1])
    assert outputs[0] == outputs[1]
    assert np.array_equal(np.load(tmp_path / "1.npy"), np.load(tmp_path / "2.npy"))


def _pretrained(path: Path, words: dict[str, float], binary: bool = False) -> Path:
    vectors = KeyedVectors(WORD_DIM)
    vectors.add_vectors(list(words), np.stack(
        [np.full(WORD_DIM, value, dtype=np.float32) for value in words.values()]))
    vectors.save_word2vec_format(str(path), binary=binary)
    return path


@pytest.mark.filterwarnings("ignore:attribute count not present")
def test_pretrained_vectors_initialise_freeze_and_extend(tmp_path: Path) -> None:
    path = _pretrained(tmp_path / "pre.txt", {"great": 0.25, "show": -0.5, "hello": 0.125})
    sentences = [["i", "love", "this", "show"], ["you", "are", "great"]] * 5
    frozen = WordVectorConfig(min_count=1, epochs=3, pretrained_path=str(path),
                              pretrained_lockf=0.0)
    model, lookup, overlap = fit_word2vec(sentences, frozen, load_pretrained(path))
    assert overlap == 2
    np.testing.assert_array_equal(lookup["great"], np.full(WORD_DIM, 0.25, np.float32))
    np.testing.assert_array_equal(lookup["show"], np.full(WORD_DIM, -0.5, np.float32))
    # a pretrained word the corpus never says is kept for lookup, not trained
    np.testing.assert_array_equal(lookup["hello"], np.full(WORD_DIM, 0.125, np.float32))
    assert "hello" not in model.wv.key_to_index

    tuned = WordVectorConfig(min_count=1, epochs=3, pretrained_path=str(path))
    _, tuned_lookup, _ = fit_word2vec(sentences, tuned, load_pretrained(path))
    _, fresh_lookup, _ = fit_word2vec(sentences, WordVectorConfig(min_count=1, epochs=3))
    start = np.full(WORD_DIM, 0.25, np.float32)
    assert not np.array_equal(tuned_lookup["great"], start)  # fine-tuned: it moved
    assert np.linalg.norm(tuned_lookup["great"] - start) < \
        np.linalg.norm(fresh_lookup["great"] - start)  # ... from the pretrained start

    no_extension = WordVectorConfig(min_count=1, epochs=3, pretrained_path=str(path),
                                    extend_with_pretrained=False)
    _, plain, _ = fit_word2vec(sentences, no_extension, load_pretrained(path))
    assert "hello" not in plain.key_to_index


@pytest.mark.filterwarnings("ignore:attribute count not present")
def test_pretrained_binary_and_keyedvectors_formats_load(tmp_path: Path) -> None:
    binary = _pretrained(tmp_path / "pre.bin", {"great": 0.5}, binary=True)
    assert load_pretrained(binary)["great"][0] == pytest.approx(0.5)
    native = KeyedVectors(WORD_DIM)
    native.add_vectors(["great"], np.full((1, WORD_DIM), 0.75, np.float32))
    native.save(str(tmp_path / "pre.kv"))
    assert load_pretrained(tmp_path / "pre.kv")["great"][0] == pytest.approx(0.75)


def test_pretrained_errors_name_the_file_and_the_fix(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="not found"):
        load_pretrained(tmp_path / "missing.txt")
    small = KeyedVectors(50)
    small.add_vectors(["great"], np.ones((1, 50), np.float32))
    small.save_word2vec_format(str(tmp_path / "small.txt"))
    with pytest.raises(ConfigError, match="50 dimensions.*360"):
        load_pretrained(tmp_path / "small.txt")
    (tmp_path / "broken.bin").write_bytes(b"not a word2vec file")
    with pytest.raises(InputError, match="could not be read"):
        load_pretrained(tmp_path / "broken.bin")
    with pytest.raises(ConfigError, match="must end in one of"):
        WordVectorConfig(pretrained_path=str(tmp_path / "vectors.zip"))


@pytest.mark.parametrize("policy", ["mean", "zero"])
def test_out_of_vocabulary_words_get_the_policy_vector_and_a_flag(
        corpus: Settings, policy: str) -> None:
    word_model = train_word_vectors(corpus, SHOW, WordVectorConfig(min_count=1, epochs=5,
                                                                   oov_policy=policy))
    lookup = load_word_lookup(word_model)
    vectors, oov = lookup.embed(["great", "secret", "show"])  # "secret": test video only
    assert oov.tolist() == [False, True, False]
    assert vectors.shape == (3, WORD_DIM) and vectors.dtype == np.float32
    np.testing.assert_array_equal(vectors[0], lookup.vectors["great"])
    expected = lookup.vectors.vectors.mean(axis=0) if policy == "mean" else np.zeros(WORD_DIM)
    np.testing.assert_allclose(vectors[1], expected, atol=1e-7)
    if policy == "mean":
        assert np.abs(vectors[1]).sum() > 0  # distinguishable from zero padding


def test_min_count_moves_rare_training_words_out_of_vocabulary(corpus: Settings) -> None:
    word_model = train_word_vectors(corpus, SHOW, WordVectorConfig(min_count=2, epochs=5))
    lookup = load_word_lookup(word_model)
    assert set(lookup.vectors.key_to_index) == {"this", "you", "great"}
    assert lookup.embed(["love"])[1].tolist() == [True]


def test_no_training_words_is_an_input_error(settings: Settings) -> None:
    write_words(settings, VAL, {0: ["validation", "only"]})
    with pytest.raises(InputError, match="no words in the training split"):
        train_word_vectors(settings, SHOW, TINY)
    write_words(settings, TRAIN, {0: ["once"]})
    with pytest.raises(InputError, match="min_count=2"):
        train_word_vectors(settings, SHOW, WordVectorConfig(min_count=2))


@pytest.mark.parametrize(("field", "value", "message"), [
    ("window", 0, "window=0"), ("min_count", 0, "min_count=0"), ("epochs", 0, "epochs=0"),
    ("negative", 0, "negative sampling"), ("pretrained_lockf", 2.0, "pretrained_lockf"),
    ("oov_policy", "random", "oov_policy"),
])
def test_config_rejects_bad_values(field: str, value: object, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        WordVectorConfig(**{field: value})


def test_missing_lookup_file_says_to_retrain(corpus: Settings) -> None:
    word_model = train_word_vectors(corpus, SHOW, TINY)
    (Path(word_model.path) / VECTORS_FILE).unlink()
    with pytest.raises(InputError, match="rerun train_word_vectors"):
        load_word_lookup(word_model)


@pytest.mark.slow
def test_log_word_model_records_run_with_corpus_fingerprint(corpus: Settings) -> None:
    from mlflow.tracking import MlflowClient

    word_model = train_word_vectors(corpus, SHOW, TINY)
    run_id = log_word_model(corpus, word_model)
    client = MlflowClient(tracking_uri=corpus.mlflow_tracking_uri)
    run = client.get_run(run_id)
    assert run.data.tags["corpus_fingerprint"] == word_model.corpus_fingerprint
    assert run.data.tags["word_model_id"] == word_model.model_id
    assert run.data.params["vector_size"] == "360" and run.data.params["sg"] == "0"
    assert run.data.metrics["vocab_size"] == word_model.vocab_size
    artifacts = {a.path for a in client.list_artifacts(run_id, "word2vec")}
    assert {f"word2vec/{MODEL_FILE}", f"word2vec/{VECTORS_FILE}",
            f"word2vec/{META_FILE}"} <= artifacts
    assert log_word_model(corpus, word_model) == run_id  # idempotent
