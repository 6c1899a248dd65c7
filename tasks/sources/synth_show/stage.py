"""Prefect tasks of the Synth Show: the rendered episodes and the fast ground-truth tables.

`render_synth_episode` renders one episode, so a build maps it over the episodes and a Dask
cluster spreads them over its workers; `generate_synth_show` renders a whole show in one task.
Neither is cached by Prefect: `generate_episode` keeps its own cache on disk (episode.json +
config hash per episode), which also notices deleted or partial episodes that a Prefect cache
record would not. `write_synth_ground_truth` is cached on config + code
(tasks/core/caching.py); its WriteResults are the cache record's outputs: a deleted or
changed partition reruns it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from prefect import get_run_logger, task
from prefect.cache_policies import NO_CACHE

from storage_schemas import files
from storage_schemas.core.settings import Settings
from storage_schemas.layout import synth_dir
from tasks.core.caching import stage_cache
from tasks.core.naming import stage_run_name
from tasks.core.pool_size import AUTOMATIC, pool_size
from tasks.core.retries import transient_only
from tasks.sources.synth_show.config import SynthShowConfig
from tasks.sources.synth_show.episode import (
    EpisodeFiles,
    episode_files,
    generate_episode,
    generate_show,
)
from tasks.sources.synth_show.tables import GroundTruthWritten, write_show_ground_truth


def show_folder(config: SynthShowConfig, settings: Settings) -> Path:
    """Where a show's episodes live under the data root (storage_schemas.layout)."""
    return Path(synth_dir(settings, config.show))


@task(name="generate_synth_show", retry_condition_fn=transient_only,
      retries=1, retry_delay_seconds=[5], cache_policy=NO_CACHE, task_run_name=stage_run_name)
def generate_synth_show(config: SynthShowConfig, settings: Settings, workers: int = 2
                        ) -> list[EpisodeFiles]:
    """Render (or find cached) every episode of the show under <data root>/synth/<show>/.

    An object-store root: the episodes on the store are fetched first (so they stay cached
    whichever machine runs this), and what was rendered is published."""
    folder = files.local(settings, show_folder(config, settings))
    episodes = generate_show(config, folder, workers=workers)
    files.publish(settings, folder)
    get_run_logger().info("synth show %s: %d episodes in %s", config.show, len(episodes),
                          show_folder(config, settings))
    return episodes


def episode_run_name(parameters: dict[str, Any]) -> str:
    """`render_synth_episode[<show>/<video_id>]`, as every per-video stage is named."""
    config = parameters["config"]
    return stage_run_name({"show": config.show, "video_id": config.video_id(parameters["index"])})


@task(name="render_synth_episode", retry_condition_fn=transient_only,
      retries=1, retry_delay_seconds=[5], cache_policy=NO_CACHE, task_run_name=episode_run_name)
def render_synth_episode(config: SynthShowConfig, index: int, settings: Settings,
                         workers: int = AUTOMATIC) -> EpisodeFiles:
    """Render (or find cached) episode `index` under <data root>/synth/<show>/<video_id>/.

    workers: renderer processes; 0 (automatic) is this host's share of its cores
    (tasks/core/pool_size.py), so 2 Dask workers on one host render 2 episodes side by side
    with one process each instead of 4 processes on 2 cores. An object-store root: the episode
    on the store is fetched first (so it stays cached whichever machine renders it), and what
    was rendered is published."""
    folder = show_folder(config, settings)
    files.local(settings, episode_files(config, index, folder).folder)  # this episode only
    episode = generate_episode(config, index, folder, workers=pool_size(workers))
    files.publish(settings, episode.folder)
    get_run_logger().info("synth show %s: episode %s in %s", config.show, episode.video_id,
                          episode.folder)
    return episode


@task(name="write_synth_ground_truth", retry_condition_fn=transient_only,
      retries=1, retry_delay_seconds=[5],
      **stage_cache(exclude=("workers",)))
def write_synth_ground_truth(config: SynthShowConfig, settings: Settings, workers: int = 2
                             ) -> GroundTruthWritten:
    """Fast mode: clips/words/poses with source='ground_truth' for every episode, no video."""
    written = write_show_ground_truth(config, settings, workers=workers)
    get_run_logger().info("synth show %s: ground truth of %d episodes written", config.show,
                          len(written.video_ids))
    return written
