"""SynthShowConfig: validation, ids and the episode cache key."""

from __future__ import annotations

import dataclasses

import pytest

from storage_schemas.core.errors import ConfigError
from storage_schemas.layout import validate_id
from tasks.sources.synth_show import SynthShowConfig


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"show": "bad/name"}, "show"),
        ({"n_episodes": 0}, "n_episodes"),
        ({"seed": -1}, "seed"),
        ({"min_duration_s": 30.0, "max_duration_s": 20.0}, "durations"),
        ({"max_duration_s": 900.0}, "durations"),
        ({"fps": 30.0}, "fps"),
        ({"width": 641}, "resolution"),
        ({"turn_min_s": 9.0, "turn_max_s": 8.0}, "turn lengths"),
        ({"min_duration_s": 8.0, "max_duration_s": 8.0}, "turn_max_s"),
        ({"crf": 60}, "crf"),
    ],
)
def test_invalid_configs_name_the_field(changes: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        SynthShowConfig(**changes)


def test_defaults_match_the_issue() -> None:
    config = SynthShowConfig()
    assert (config.width, config.height, config.fps) == (640, 360, 25.0)
    assert (config.min_duration_s, config.max_duration_s) == (20.0, 120.0)
    assert (config.host_voice, config.guest_voice) == ("en-us+m3", "en+f3")
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.seed = 1  # type: ignore[misc]


def test_video_ids_are_path_safe_and_unique() -> None:
    config = SynthShowConfig(show="my_show", seed=7)
    ids = {config.video_id(i) for i in range(20)}
    assert len(ids) == 20
    assert config.video_id(3) == "my_show-7-e003"
    for video_id in ids:
        assert validate_id(video_id) == video_id


def test_episode_hash_ignores_show_size_but_not_content() -> None:
    base = SynthShowConfig(n_episodes=2)
    assert base.episode_hash(1) == dataclasses.replace(base, n_episodes=50).episode_hash(1)
    assert base.episode_hash(1) != base.episode_hash(0)
    assert base.episode_hash(1) != dataclasses.replace(base, seed=1).episode_hash(1)
    assert base.episode_hash(1) != dataclasses.replace(base, crf=30).episode_hash(1)
