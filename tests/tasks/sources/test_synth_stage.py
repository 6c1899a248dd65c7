"""The Synth Show's Prefect tasks: real Prefect runs, cache hits, files and tables written."""

from __future__ import annotations

import dataclasses

import pytest
from prefect import flow

from storage_schemas import io
from tasks.sources.synth_show.stage import (
    generate_synth_show,
    show_folder,
    write_synth_ground_truth,
)

pytestmark = pytest.mark.slow


def test_ground_truth_task_writes_tables_and_hits_its_cache(prefect_harness, short_config,
                                                            settings) -> None:
    config = dataclasses.replace(short_config, show="stage-show", n_episodes=2)

    @flow
    def twice():
        first = write_synth_ground_truth(config, settings, workers=2, return_state=True)
        second = write_synth_ground_truth(config, settings, workers=2, return_state=True)
        return first, second

    first, second = twice()
    assert first.result().video_ids == (config.video_id(0), config.video_id(1))
    assert {w.table for w in first.result().written} == {"clips", "words", "poses",
                                                          "clip_poses"}
    assert second.is_completed() and second.name == "Cached"
    clips = io.read("clips", settings, show="stage-show")
    assert tuple(sorted(set(clips["video_id"]))) == first.result().video_ids


def test_a_deleted_truth_file_reruns_the_fast_mode(prefect_harness, short_config,
                                                   settings) -> None:
    """truth.json holds the gesture events evaluation scores against: a cache hit without it
    would quietly leave that episode with no events."""
    config = dataclasses.replace(short_config, show="truth-show", n_episodes=1)
    truth = show_folder(config, settings) / config.video_id(0) / "truth.json"

    @flow
    def build():
        return write_synth_ground_truth(config, settings, workers=1, return_state=True)

    first = build()
    assert first.name != "Cached" and truth.is_file()
    written = truth.read_bytes()
    truth.unlink()
    again = build()
    assert again.name != "Cached"
    assert truth.read_bytes() == written
    assert build().name == "Cached"


def test_show_task_renders_into_the_data_root(prefect_harness, short_config, settings) -> None:
    config = dataclasses.replace(short_config, show="stage-render", min_duration_s=8.0,
                                 max_duration_s=8.0, turn_max_s=4.0, width=320, height=180,
                                 focal_px=300.0)

    @flow
    def render():
        return generate_synth_show(config, settings, workers=2)

    (episode,) = render()
    assert episode.folder.parent == show_folder(config, settings)
    assert episode.is_complete() and episode.video.stat().st_size > 10_000
