"""Prefect tasks of the Synth Show: the rendered show and the fast ground-truth tables.

`generate_synth_show` is not cached by Prefect: `generate_show` keeps its own cache on disk
(episode.json + config hash per episode), which also notices deleted or partial episodes that a
Prefect cache record would not. `write_synth_ground_truth` is cached on config + code
(tasks/core/caching.py); its WriteResults are the cache record's outputs: a deleted or
changed partition reruns it.
"""

from __future__ import annotations

from pathlib import Path

from prefect import get_run_logger, task
from prefect.cache_policies import NO_CACHE

from storage_schemas import files
from storage_schemas.core.settings import Settings
from storage_schemas.layout import synth_dir
from tasks.core.caching import stage_cache
from tasks.core.naming import stage_run_name
from tasks.core.retries import transient_only
from tasks.sources.synth_show.config import SynthShowConfig
from tasks.sources.synth_show.episode import EpisodeFiles, generate_show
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
