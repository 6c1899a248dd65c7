"""Shared Synth Show fixtures: one short config, its truth, and one rendered 10 s episode.

Session-scoped because generating costs seconds (speech in a fresh process, rendering); every
test reads them and none modifies them.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tasks.sources.synth_show import (
    EpisodeFiles,
    EpisodeTruth,
    SynthShowConfig,
    generate_episode,
    generate_truth,
)

SHORT = SynthShowConfig(show="synth-test", n_episodes=1, seed=3, min_duration_s=10.0,
                        max_duration_s=10.0)


@pytest.fixture(scope="session")
def short_config() -> SynthShowConfig:
    return SHORT


@pytest.fixture(scope="session")
def short_truth() -> EpisodeTruth:
    return generate_truth(SHORT, 0)


@pytest.fixture(scope="session")
def rendered_episode(tmp_path_factory: pytest.TempPathFactory) -> EpisodeFiles:
    return generate_episode(SHORT, 0, Path(tmp_path_factory.mktemp("synth-show")), workers=2)
