"""Samples: exact windows, words and masks on hand-built clips; splits by video; CLI queries."""

from __future__ import annotations

import csv
import datetime as dt
import io as text_io
import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from prefect import flow
from typer.testing import CliRunner

from flows.cli import app
from flows.runtime import flow_environment
from storage_schemas import io
from storage_schemas.core.errors import ConfigError, InputError
from storage_schemas.core.settings import Settings
from storage_schemas.core.skeleton import FRAME_DIM, MAX_STEPS, STEP_DIM, WORD_DIM
from tasks.core.splits import SplitConfig, split_of
from tasks.learning.samples import (
    SampleConfig,
    build_samples,
    build_samples_task,
    select_learning_target,
    target_roles,
    usable_runs,
    windows_in_run,
    words_in_window,
)
from tasks.learning.word_vectors import (
    WordVectorConfig,
    load_word_lookup,
    train_word_vectors,
    train_word_vectors_task,
)

SHOW = "talk"
WORDS = WordVectorConfig(min_count=1, epochs=3)
METHOD = "vector"


def video_in(split: str, skip: tuple[str, ...] = ()) -> str:
    return next(v for v in (f"ep{i:02d}" for i in range(1000))
                if split_of(v) == split and v not in skip)


TRAIN, VAL, TEST = video_in("train"), video_in("val"), video_in("test")
VAL2 = video_in("val", skip=(VAL,))


# --- hand-built rows --------------------------------------------------------------------------
def feature(role: str, frame: int) -> np.ndarray:
    """A frame's 36 features that name the person and frame exactly (float32-exact integers)."""
    base = np.arange(FRAME_DIM, dtype=np.float32) + FRAME_DIM * frame
    return base + 1 if role == "host" else -(base + 1)


def clip_row(video_id: str, index: int, speaker: str, start_s: float, end_s: float,
             kept: bool = True) -> dict:
    return {"show": SHOW, "video_id": video_id, "clip_id": f"{video_id}-c{index:04d}",
            "clip_index": index, "start_s": start_s, "end_s": end_s, "speaker": speaker,
            "confidence": 1.0, "source": "ground_truth", "kept": True, "drop_reason": None,
            "pose_kept": kept}


def verdict_rows(clips: list[dict]) -> list[dict]:
    """The pose stage's verdicts (`clip_poses`): `pose_kept` of each clip row."""
    return [{"clip_id": c["clip_id"], "kept": c["pose_kept"],
             "drop_reason": None if c["pose_kept"] else "one person", "n_frames": 0,
             "two_person_fraction": 1.0, "n_shots": 1, "short_shot_frames": 0,
             "layout": "two-shot", "closeup_frames": 0} for c in clips]


def pose_rows(video_id: str, clip_index: int, speaker: str, frames: range,
              invalid: dict[str, set[int]] | None = None, method: str = METHOD) -> list[dict]:
    invalid = invalid or {}
    return [{"method": method, "show": SHOW, "video_id": video_id,
             "clip_id": f"{video_id}-c{clip_index:04d}", "frame": f, "time_s": f / 25.0,
             "role": role, "speaking": role == speaker, "features": feature(role, f).tolist(),
             "theta": 0.0, "valid": f not in invalid.get(role, set()),
             "flags": 1 if f in invalid.get(role, set()) else 0, "stats_id": None}
            for role in ("host", "guest") for f in frames]


def word_rows(video_id: str, clip_index: int, timed: list[tuple[str, float, float]],
              speaker: str | None = "host") -> list[dict]:
    return [{"show": SHOW, "video_id": video_id, "clip_id": f"{video_id}-c{clip_index:04d}",
             "word_index": i, "word": w, "raw": w, "start_s": s, "end_s": e,
             "speaker": speaker, "source": "synth", "approximate": False}
            for i, (w, s, e) in enumerate(timed)]


# Clip 0 (host speaks, frames 0..159): windows [0, 70) = [0, 2.8 s), [70, 140) = [2.8, 5.6 s)
# and a 2-step tail [140, 160) = [5.6, 6.4 s).
CLIP0_WORDS = [
    ("i", 0.0, 0.3), ("love", 0.5, 0.8),
    ("edge", 2.6, 2.9),  # midpoint 2.75 s = frame 68.75: window 0
    ("cross", 2.7, 3.0),  # midpoint 2.85 s = frame 71.25: window 1
    *[(w, 3.0 + 0.3 * k, 3.2 + 0.3 * k) for k, w in
      enumerate(["one", "two", "three", "four", "five", "six", "seven"])],  # window 1: 8 words
    ("end", 5.8, 6.0),  # tail window
    ("late", 6.5, 6.7),  # midpoint 6.6 s: after the last whole step, in no window
]
CLIP1_WORDS = [("you", 8.5, 8.7)]  # guest speaks; midpoint 8.6 s = frame 215


def write_video(settings: Settings, video_id: str, *, clip0_words=CLIP0_WORDS,
                methods: tuple[str, ...] = (METHOD,)) -> None:
    clips = [clip_row(video_id, 0, "host", 0.0, 6.4), clip_row(video_id, 1, "guest", 8.0, 10.4),
             clip_row(video_id, 2, "host", 11.0, 14.0, kept=False),
             clip_row(video_id, 3, "other", 15.0, 18.0)]
    io.write_partition("clip_poses", verdict_rows(clips), settings, show=SHOW,
                       video_id=video_id)
    io.write_partition("clips", [{k: v for k, v in c.items() if k != "pose_kept"}
                                 for c in clips], settings, show=SHOW, video_id=video_id)
    words = [*word_rows(video_id, 0, list(clip0_words)),
             *word_rows(video_id, 0, [("yeah", 1.0, 1.2)], speaker="guest"),  # listener's word
             *word_rows(video_id, 1, CLIP1_WORDS, speaker="guest"),
             *word_rows(video_id, 2, [("dropped", 11.0, 11.3)]),
             *word_rows(video_id, 3, [("other", 15.0, 15.3)], speaker="other")]
    # word_index must increase within a clip: renumber per clip
    by_clip: dict[str, int] = {}
    for row in words:
        row["word_index"] = by_clip.get(row["clip_id"], 0)
        by_clip[row["clip_id"]] = row["word_index"] + 1
    io.write_partition("words", words, settings, show=SHOW, video_id=video_id)
    for method in methods:
        poses = [*pose_rows(video_id, 0, "host", range(0, 160), method=method),
                 # the host (listener) is degenerate at frame 230
                 *pose_rows(video_id, 1, "guest", range(200, 260), {"host": {230}},
                            method=method),
                 *pose_rows(video_id, 2, "host", range(275, 350), method=method),
                 *pose_rows(video_id, 3, "other", range(375, 450), method=method)]
        io.write_partition("poses_normalized", poses, settings, method=method, show=SHOW,
                           video_id=video_id)


@pytest.fixture
def show(settings: Settings) -> Settings:
    for video_id in (TRAIN, VAL, TEST):
        write_video(settings, video_id)
    # a word only the val video says: out of the word model's vocabulary
    write_video(settings, VAL, clip0_words=[("zzunknown", 0.0, 0.3), *CLIP0_WORDS[1:]])
    return settings


def expected_steps(role: str, start: int, n_steps: int) -> np.ndarray:
    steps = np.zeros((MAX_STEPS, STEP_DIM), dtype=np.float32)
    for i in range(n_steps):
        frames = range(start + 10 * i, start + 10 * i + 10)
        steps[i] = np.concatenate([feature(role, f) for f in frames])
    return steps


def samples(settings: Settings, kind: str, video_id: str = TRAIN) -> pl.DataFrame:
    return io.read("samples", settings, method=METHOD, kind=kind, show=SHOW,
                   video_id=video_id).sort("start_frame")


# --- pure window rules ------------------------------------------------------------------------
@pytest.mark.parametrize(("stop", "stride", "min_steps", "expected"), [
    (160, 70, 1, [(0, 7), (70, 7), (140, 2)]),
    (140, 70, 1, [(0, 7), (70, 7)]),  # exact fit: no empty tail
    (149, 70, 1, [(0, 7), (70, 7)]),  # 9 leftover frames: no whole step
    (160, 35, 1, [(0, 7), (35, 7), (70, 7), (140, 2)]),  # tail starts where the last ends
    (160, 100, 1, [(0, 7), (100, 6)]),  # tail on the stride grid
    (69, 70, 1, [(0, 6)]),  # a short run is one short window
    (160, 70, 3, [(0, 7), (70, 7)]),  # 2-step tail below min_steps
    (9, 70, 1, []),
])
def test_windows_in_run(stop: int, stride: int, min_steps: int, expected: list) -> None:
    config = SampleConfig(stride_frames=stride, min_steps=min_steps)
    assert windows_in_run(0, stop, config) == expected
    assert windows_in_run(1000, 1000 + stop, config) == [(s + 1000, n) for s, n in expected]


def test_usable_runs() -> None:
    usable = np.array([1, 1, 0, 1, 1, 1, 0, 0, 1], dtype=bool)
    assert usable_runs(usable) == [(0, 2), (3, 6), (8, 9)]
    assert usable_runs(np.zeros(4, dtype=bool)) == []
    assert usable_runs(np.ones(3, dtype=bool)) == [(0, 3)]


def test_word_belongs_to_the_window_holding_its_midpoint() -> None:
    midpoints = np.array([2.75, 2.8, 2.85, 5.59, 5.6])
    assert words_in_window(midpoints, 0, 7).tolist() == [0]
    assert words_in_window(midpoints, 70, 7).tolist() == [1, 2, 3]  # [2.8 s, 5.6 s)
    assert words_in_window(midpoints, 140, 1).tolist() == [4]


def test_learning_targets_select_whose_motion_is_learned() -> None:
    assert target_roles("host") == ("host",)
    assert target_roles("guest") == ("guest",)
    assert target_roles("both") == ("host", "guest")
    with pytest.raises(ConfigError, match="host"):
        target_roles("ellen")
    frame = pl.DataFrame({"target_role": ["host", "guest", "host"]})
    assert select_learning_target(frame, "host").height == 2
    assert select_learning_target(frame.lazy(), "both").collect().height == 3


@pytest.mark.parametrize(("field", "value"), [
    ("stride_frames", 0), ("min_steps", 0), ("min_steps", 8), ("methods", ("pca",)),
    ("kinds", ()), ("min_words_speaking", 9),
])
def test_config_rejects_bad_values(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=field):
        SampleConfig(**{field: value})


# --- the stage on hand-built tables -----------------------------------------------------------
def test_listening_windows_words_and_masks_are_exact(show: Settings) -> None:
    word_model = train_word_vectors(show, SHOW, WORDS)
    result = build_samples(show, SHOW, word_model, SampleConfig(methods=(METHOD,)))
    rows = samples(show, "listening")
    assert rows.get_column("sample_id").to_list() == [
        f"{TRAIN}-c0000-f000000", f"{TRAIN}-c0000-f000070", f"{TRAIN}-c0000-f000140",
        f"{TRAIN}-c0001-f000200", f"{TRAIN}-c0001-f000231"]
    assert rows.get_column("n_steps").to_list() == [7, 7, 2, 3, 2]
    assert rows.get_column("start_s").to_list() == [0.0, 2.8, 5.6, 8.0, 9.24]
    assert rows.get_column("end_s").to_list() == pytest.approx([2.8, 5.6, 6.4, 9.2, 10.04])
    assert rows.get_column("words").to_list() == [
        ["i", "love", "edge"], ["cross", "one", "two", "three", "four", "five", "six"],
        ["end"], ["you"], []]
    assert rows.get_column("n_words").to_list() == [3, 7, 1, 1, 0]
    assert rows.get_column("n_words_spoken").to_list() == [3, 8, 1, 1, 0]
    assert rows.get_column("speaker_role").to_list() == ["host"] * 3 + ["guest"] * 2
    assert rows.get_column("target_role").to_list() == ["guest"] * 3 + ["host"] * 2
    assert set(rows.get_column("split")) == {"train"}
    assert set(rows.get_column("word_model_id")) == {word_model.model_id}

    lookup = load_word_lookup(word_model)
    for row in rows.iter_rows(named=True):
        speaker, listener = row["speaker_role"], row["target_role"]
        start, n = row["start_frame"], row["n_steps"]
        np.testing.assert_array_equal(np.asarray(row["input_steps"]).reshape(7, 360),
                                      expected_steps(speaker, start, n))
        np.testing.assert_array_equal(np.asarray(row["target_steps"]).reshape(7, 360),
                                      expected_steps(listener, start, n))
        assert row["step_mask"] == [i < n for i in range(MAX_STEPS)]
        vectors = np.asarray(row["word_vectors"]).reshape(MAX_STEPS, WORD_DIM)
        k = row["n_words"]
        assert row["word_mask"] == [i < k for i in range(MAX_STEPS)]
        assert row["oov_mask"] == [False] * MAX_STEPS
        if k:
            np.testing.assert_array_equal(vectors[:k], lookup.embed(row["words"])[0])
        assert not vectors[k:].any()  # zero padding after the last word
    counts = {(c.kind, c.split): c.n for c in result.counts}
    assert counts[("listening", "train")] == 5
    assert counts[("speaking", "val")] == 4


def test_speaking_samples_need_words_and_carry_no_input_steps(show: Settings) -> None:
    word_model = train_word_vectors(show, SHOW, WORDS)
    build_samples(show, SHOW, word_model, SampleConfig(methods=(METHOD,)))
    rows = samples(show, "speaking")
    # clip 1: the listener's invalid frame does not cut the speaker's run; its only window
    # has one word. No window without words.
    assert rows.get_column("sample_id").to_list() == [
        f"{TRAIN}-c0000-f000000", f"{TRAIN}-c0000-f000070", f"{TRAIN}-c0000-f000140",
        f"{TRAIN}-c0001-f000200"]
    assert rows.get_column("n_steps").to_list() == [7, 7, 2, 6]
    assert rows.get_column("target_role").to_list() == rows.get_column(
        "speaker_role").to_list() == ["host", "host", "host", "guest"]
    assert rows.get_column("input_steps").null_count() == rows.height
    last = rows.row(3, named=True)
    np.testing.assert_array_equal(np.asarray(last["target_steps"]).reshape(7, 360),
                                  expected_steps("guest", 200, 6))


def test_out_of_vocabulary_words_are_flagged(show: Settings) -> None:
    word_model = train_word_vectors(show, SHOW, WORDS)
    build_samples(show, SHOW, word_model, SampleConfig(methods=(METHOD,)))
    first = samples(show, "listening", VAL).row(0, named=True)
    assert first["split"] == "val"
    assert first["words"] == ["zzunknown", "love", "edge"]
    assert first["oov_mask"] == [True, False, False, False, False, False, False]
    vectors = np.asarray(first["word_vectors"]).reshape(MAX_STEPS, WORD_DIM)
    np.testing.assert_allclose(vectors[0], load_word_lookup(word_model).oov_vector)


def test_min_words_and_stride_are_configurable(show: Settings) -> None:
    word_model = train_word_vectors(show, SHOW, WORDS)
    build_samples(show, SHOW, word_model, SampleConfig(
        methods=(METHOD,), stride_frames=35, min_words_listening=1, min_steps=3))
    listening = samples(show, "listening")
    # clip 0: starts 0, 35, 70 (full); tail from 140 has 2 steps < 3. clip 1: run [200, 230)
    # gives (200, 3); run [231, 260) has 2 steps < 3.
    assert listening.select("start_frame", "n_steps").rows() == [
        (0, 7), (35, 7), (70, 7), (200, 3)]
    # [35, 105) = [1.4 s, 4.2 s): "five" has its midpoint at 4.3 s
    assert listening.filter(pl.col("start_frame") == 35).get_column("words").to_list() == [
        ["edge", "cross", "one", "two", "three", "four"]]


def test_each_video_has_one_split_and_new_videos_move_none(show: Settings) -> None:
    word_model = train_word_vectors(show, SHOW, WORDS)
    config = SampleConfig(methods=(METHOD,))
    build_samples(show, SHOW, word_model, config)
    before = io.read("samples", show).sort("kind", "sample_id")
    per_video = before.group_by("video_id").agg(pl.col("split").n_unique().alias("n"))
    assert per_video.get_column("n").to_list() == [1, 1, 1]
    assert dict(before.select("video_id", "split").unique().rows()) == {
        TRAIN: "train", VAL: "val", TEST: "test"}

    write_video(show, VAL2)  # a new video: the training corpus is unchanged
    assert train_word_vectors(show, SHOW, WORDS).model_id == word_model.model_id
    build_samples(show, SHOW, word_model, config)
    after = io.read("samples", show).sort("kind", "sample_id")
    assert after.filter(pl.col("video_id") == VAL2).get_column("split").unique().to_list() == [
        "val"]
    assert after.filter(pl.col("video_id") != VAL2).equals(before)


def test_a_removed_video_loses_its_samples(show: Settings) -> None:
    word_model = train_word_vectors(show, SHOW, WORDS)
    config = SampleConfig(methods=(METHOD,))
    build_samples(show, SHOW, word_model, config)
    io.delete_partition("clips", show, show=SHOW, video_id=TEST)
    result = build_samples(show, SHOW, word_model, config)
    assert result.partitions_deleted == 2  # listening + speaking
    assert TEST not in io.read("samples", show).get_column("video_id").to_list()


def test_word_model_from_another_split_is_refused(show: Settings) -> None:
    word_model = train_word_vectors(show, SHOW, WORDS)
    other = SplitConfig(salt="another-draw")
    with pytest.raises(ConfigError, match="retrain the word vectors"):
        build_samples(show, SHOW, word_model, SampleConfig(methods=(METHOD,), split=other))


def test_missing_inputs_say_which_stage_to_run(settings: Settings, show: Settings) -> None:
    word_model = train_word_vectors(show, SHOW, WORDS)
    with pytest.raises(InputError, match="method 'global'.*normalize_poses"):
        build_samples(show, SHOW, word_model, SampleConfig(methods=(METHOD, "global")))
    with pytest.raises(InputError, match="no clips"):
        build_samples(show, "othershow", word_model, SampleConfig(methods=(METHOD,)))


def test_every_method_gets_its_own_partitions(settings: Settings) -> None:
    write_video(settings, TRAIN, methods=("individual", "global", "vector"))
    word_model = train_word_vectors(settings, SHOW, WORDS)
    result = build_samples(settings, SHOW, word_model)
    assert result.partitions_written == 6
    table = io.read("samples", settings)
    assert table.group_by("method", "kind").len().sort("method", "kind").rows() == [
        ("global", "listening", 5), ("global", "speaking", 4),
        ("individual", "listening", 5), ("individual", "speaking", 4),
        ("vector", "listening", 5), ("vector", "speaking", 4)]


# --- the README's `gesturebot query` examples -------------------------------------------------
COUNT_PER_SPLIT = ("select split, kind, count(*) as n from samples where method = 'vector' "
                   "group by split, kind order by split, kind")
PROVENANCE = ("select s.sample_id, s.video_id, s.clip_id, s.start_frame, s.start_s, s.end_s, "
              "s.words, v.media_path from samples s join videos v "
              "on s.show = v.show and s.video_id = v.video_id "
              "where s.method = 'vector' and s.kind = 'listening' and s.sample_id = '{id}'")


def _query(settings: Settings, sql: str, output: str = "csv") -> list[dict]:
    runner = CliRunner()
    done = runner.invoke(app, ["query", sql, "--format", output],
                         env={"GESTUREBOT_DATA": settings.data_root})
    assert done.exit_code == 0, done.output
    if output == "json":
        return json.loads(done.stdout)
    return list(csv.DictReader(text_io.StringIO(done.stdout)))


def test_readme_queries_count_per_split_and_fetch_provenance(show: Settings) -> None:
    word_model = train_word_vectors(show, SHOW, WORDS)
    build_samples(show, SHOW, word_model, SampleConfig(methods=(METHOD,)))
    media = str(Path(show.data_root) / "media" / SHOW / TRAIN / "episode.mp4")
    io.write_partition("videos", [{
        "show": SHOW, "video_id": TRAIN, "source": "episode.mp4", "source_kind": "local",
        "status": "ok", "error": None, "title": None, "media_path": media, "sha256": "0" * 64,
        "size_bytes": 1, "duration_s": 20.0, "fps": 25.0, "width": 640, "height": 360,
        "has_audio": True, "captions_path": None, "captions_format": None, "info_path": None,
        "attempts": 1, "ingested_at": dt.datetime(2026, 1, 1, tzinfo=dt.UTC),
    }], show, show=SHOW)

    counts = _query(show, COUNT_PER_SPLIT)
    assert [(r["split"], r["kind"], int(r["n"])) for r in counts] == [
        ("test", "listening", 5), ("test", "speaking", 4), ("train", "listening", 5),
        ("train", "speaking", 4), ("val", "listening", 5), ("val", "speaking", 4)]

    (found,) = _query(show, PROVENANCE.format(id=f"{TRAIN}-c0000-f000070"), "json")
    assert found["video_id"] == TRAIN and found["clip_id"] == f"{TRAIN}-c0000"
    assert found["start_frame"] == 70
    assert found["start_s"] == pytest.approx(2.8) and found["end_s"] == pytest.approx(5.6)
    assert found["media_path"] == media
    assert found["words"] == ["cross", "one", "two", "three", "four", "five", "six"]


# --- Prefect tasks: cached on inputs + config + code ------------------------------------------
@flow
def _training_data(settings: Settings, config: SampleConfig) -> list[str]:
    words = train_word_vectors_task(settings, SHOW, WORDS, return_state=True)
    built = build_samples_task(settings, SHOW, words.result(), config, return_state=True)
    return [words.name, built.name, str(built.result().total)]


@pytest.mark.slow
def test_tasks_are_cached_and_recompute_on_changed_inputs(
        prefect_harness, show: Settings) -> None:
    config = SampleConfig(methods=(METHOD,))
    with flow_environment(show):
        first = _training_data(show, config)
        again = _training_data(show, config)
        write_video(show, VAL2)  # new val video: same corpus, more samples
        grown = _training_data(show, config)
    assert first == ["Completed", "Completed", "27"]
    assert again == ["Cached", "Cached", "27"]
    assert grown[:2] == ["Completed", "Completed"] and grown[2] == "36"


def test_a_video_without_kept_clips_loses_its_partitions(show: Settings) -> None:
    word_model = train_word_vectors(show, SHOW, WORDS)
    build_samples(show, SHOW, word_model, SampleConfig(methods=(METHOD,)))
    assert len(io.partitions("samples", show)) == 6
    clips = io.read("clips", show, show=SHOW, video_id=VAL).with_columns(
        kept=pl.lit(False), drop_reason=pl.lit("one person"))
    io.write_partition("clips", clips, show, show=SHOW, video_id=VAL)
    result = build_samples(show, SHOW, word_model, SampleConfig(methods=(METHOD,)))
    assert {c.split for c in result.counts if c.n} == {"train", "test"}
    for kind in ("listening", "speaking"):
        assert samples(show, kind, VAL).height == 0
    assert result.partitions_deleted == 2
    assert len(io.partitions("samples", show)) == 4


def test_a_video_without_captions_gives_listening_samples_only(show: Settings) -> None:
    word_model = train_word_vectors(show, SHOW, WORDS)
    io.delete_partition("words", show, show=SHOW, video_id=TEST)
    build_samples(show, SHOW, word_model, SampleConfig(methods=(METHOD,)))
    listening = samples(show, "listening", TEST)
    assert listening.height == 5 and set(listening.get_column("n_words")) == {0}
    assert not np.asarray(listening.get_column("word_vectors").to_list()).any()
    assert samples(show, "speaking", TEST).height == 0
