"""What a build works on, as typed task results: the manifest, the Synth Show configs it asks
for, every source once, and the videos that reached the per-video stages with their inputs.

These are the decisions `build-dataset` used to take in its flow body (parsing the manifest,
translating the `synth` options, reading download rows by key); as tasks they show up in the
flow run, log, and retry like every other step.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from prefect import get_run_logger, task
from prefect.cache_policies import NO_CACHE

from storage_schemas.core.errors import ConfigError
from tasks.core.retries import transient_only
from tasks.sources.download import synth_source
from tasks.sources.listing import unique_sources
from tasks.sources.manifest import ShowManifest, Source, enrollment_input, synth_options
from tasks.sources.synth_show import EpisodeFiles, SynthShowConfig


# The manifest's `synth = { episodes = 4, seed = 0, ... }` options are SynthShowConfig fields;
# `episodes` is the manifest's friendlier name for n_episodes.
def synth_config(show: str, options: Mapping[str, Any]) -> SynthShowConfig:
    """The SynthShowConfig a manifest's `synth` source asks for."""
    known = {f.name for f in fields(SynthShowConfig)} - {"show"}
    named = synth_options(dict(options))
    unknown = sorted(set(named) - known)
    if unknown:
        raise ConfigError(f"show {show}: unknown synth options {unknown}; use episodes, "
                          f"{', '.join(sorted(known - {'n_episodes'}))}")
    return SynthShowConfig(show=show, **named)


@dataclass(frozen=True)
class VideoInput:
    """A video that reached the per-video stages: its media, captions and host sample."""

    video_id: str
    media_path: str
    captions_path: str | None
    captions_format: str | None
    enrollment_path: str
    enrollment_span: tuple[float, float] | None


@task(name="load_manifest", retry_condition_fn=transient_only, retries=1,
      retry_delay_seconds=[2], cache_policy=NO_CACHE)
def load_manifest(path: str, overrides: Sequence[str] = ()) -> ShowManifest:
    """Stage: read and validate a show manifest (errors name the file and the field), with
    `--set section.field=value` overrides applied over its stage settings."""
    return ShowManifest.load(path, overrides=tuple(overrides))


@task(name="synth_configs", cache_policy=NO_CACHE)
def synth_configs(manifest: ShowManifest) -> list[SynthShowConfig]:
    """Stage: the Synth Show configs of the manifest's `synth` sources."""
    return [synth_config(manifest.name, s.options) for s in manifest.sources
            if s.kind == "synth"]


@task(name="merge_sources", cache_policy=NO_CACHE)
def merge_sources(listed: Sequence[Source], episodes: Sequence[EpisodeFiles]) -> list[Source]:
    """Stage: the listed sources plus the rendered episodes, each video id once."""
    generated = {e.video_id: e for e in episodes}
    synth = [synth_source(e.video_id, e.video, e.captions) for e in generated.values()]
    sources, duplicates = unique_sources([*listed, *synth])
    for duplicate in duplicates:
        get_run_logger().warning("duplicate source left out: %s", duplicate)
    return sources


@task(name="plan_videos", cache_policy=NO_CACHE)
def plan_videos(manifest: ShowManifest, rows: Sequence[Mapping[str, Any]],
                episodes: Sequence[EpisodeFiles]) -> list[VideoInput]:
    """Stage: the downloaded videos (status ok) with the inputs of their per-video stages.

    A Synth Show episode brings its own host sample; other shows name one in the manifest.
    """
    generated = {e.video_id: e for e in episodes}
    ok = [dict(r) for r in rows if r["status"] == "ok"]
    planned = []
    for row in ok:
        episode = generated.get(row["video_id"])
        path, span = enrollment_input(manifest, ok, generated=str(Path(episode.enrollment))
                                      if episode else None)
        planned.append(VideoInput(row["video_id"], str(row["media_path"]),
                                  row.get("captions_path"), row.get("captions_format"),
                                  path, span))
    return planned
