"""Fast ground-truth mode: clips/words/poses rows, their agreement with the truth and the schema."""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from storage_schemas import io, views
from storage_schemas.core.skeleton import N_KEYPOINTS
from storage_schemas.core.vocab import ROLES
from storage_schemas.layout import SYNTH_TRUTH_FILE, synth_dir
from tasks.pose.decode import FrameRange
from tasks.sources.synth_show import (
    generate_truth,
    write_ground_truth_tables,
    write_show_ground_truth,
)


def test_tables_hold_the_truth(short_truth, settings) -> None:
    written = write_ground_truth_tables([short_truth], settings)
    assert {k: len(v) for k, v in written.items()} == {"clips": 1, "words": 1, "poses": 1,
                                                       "clip_poses": 1}
    show, video = short_truth.show, short_truth.video_id

    clips = io.read("clips", settings, show=show, video_id=video).sort("clip_index")
    assert clips["clip_id"].to_list() == [f"{video}-c{t.index:04d}" for t in short_truth.turns]
    assert clips["speaker"].to_list() == [t.speaker for t in short_truth.turns]
    assert clips["source"].unique().to_list() == ["ground_truth"]
    status = views.clip_status(settings).sort("clip_index").collect()
    assert status["usable"].all() and status["has_words"].all()

    words = io.read("words", settings, show=show, video_id=video)
    assert words.height == len(short_truth.words)
    joined = words.join(clips.select("clip_id", "start_s", "end_s", pl.col("speaker")
                                     .alias("clip_speaker")), on="clip_id", suffix="_clip")
    mid = (joined["start_s"] + joined["end_s"]) / 2
    assert ((mid >= joined["start_s_clip"]) & (mid <= joined["end_s_clip"])).all()
    assert (joined["speaker"] == joined["clip_speaker"]).all()
    assert words.sort("start_s")["word"].to_list() == [w.text for w in short_truth.words]

    poses = io.read("poses", settings, show=show, video_id=video)
    for clip in status.iter_rows(named=True):
        frames = FrameRange.of_span(clip["start_s"], clip["end_s"])  # as the pose stage picks
        mine = poses.filter(pl.col("clip_id") == clip["clip_id"])
        assert mine.height == 2 * len(frames) == 2 * clip["n_frames"]
        for r, role in enumerate(ROLES):
            rows = mine.filter(pl.col("role") == role).sort("frame")
            idx = rows["frame"].to_numpy()
            assert idx.tolist() == list(range(frames.first, frames.stop))
            assert (rows["speaking"] == (clip["speaker"] == role)).all()
            kp3 = np.stack(rows["keypoints_3d"].to_numpy()).reshape(-1, N_KEYPOINTS, 3)
            np.testing.assert_array_equal(kp3, short_truth.keypoints_3d[idx, r])
            kp2 = np.stack(rows["keypoints_2d"].to_numpy()).reshape(-1, N_KEYPOINTS, 2)
            np.testing.assert_array_equal(kp2, short_truth.keypoints_2d[idx, r])
            np.testing.assert_allclose(rows["time_s"].to_numpy(), idx / 25.0)
    assert set(poses["source"].unique()) == {"ground_truth"}


def test_rewriting_replaces_the_partition(short_truth, settings) -> None:
    first = write_ground_truth_tables([short_truth], settings)
    second = write_ground_truth_tables([short_truth], settings)
    for table in ("clips", "words", "poses", "clip_poses"):
        assert first[table][0].fingerprint == second[table][0].fingerprint
        assert not second[table][0].committed  # identical rows: nothing committed
        assert io.read(table, settings).height == first[table][0].rows  # not duplicated


@pytest.mark.slow
def test_rendered_and_fast_paths_write_the_same_rows(rendered_episode, short_truth,
                                                     tmp_path) -> None:
    from storage_schemas.core.settings import Settings

    fast, rendered = Settings(str(tmp_path / "fast")), Settings(str(tmp_path / "rendered"))
    write_ground_truth_tables([short_truth], fast)
    write_ground_truth_tables([rendered_episode], rendered)
    for table in ("clips", "words", "poses", "clip_poses"):
        assert io.read(table, fast).equals(io.read(table, rendered))


def test_fast_mode_writes_a_whole_show_quickly(short_config, settings) -> None:
    config = dataclasses.replace(short_config, show="fast-show", n_episodes=3)
    started = time.perf_counter()
    ids = list(write_show_ground_truth(config, settings, workers=2).video_ids)
    elapsed = time.perf_counter() - started
    assert ids == [config.video_id(i) for i in range(3)]
    assert set(io.read("clips", settings, show="fast-show")["video_id"]) == set(ids)
    assert elapsed < 60  # seconds per episode, not minutes: hundreds of episodes in minutes
    # episode i of a show is the same whichever way it was generated
    again = generate_truth(config, 1)
    words = io.read("words", settings, show="fast-show", video_id=config.video_id(1))
    assert words.sort("start_s")["word"].to_list() == [w.text for w in again.words]
    # never rendered, yet its gesture events are on disk where evaluation reads them
    document = Path(synth_dir(settings, "fast-show")) / config.video_id(1) / SYNTH_TRUTH_FILE
    recorded = json.loads(document.read_text())["events"]
    assert [(e["role"], e["rule"], e["start_s"]) for e in recorded] == \
        [(e.role, e.rule, e.start_s) for e in again.events]
