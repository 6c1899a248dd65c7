"""What a build works on, as typed task results: the manifest, the Synth Show configs it asks
for, every source once, and the videos that reached the per-video stages with their inputs.

These are the decisions `build-dataset` used to take in its flow body (parsing the manifest,
translating the `synth` options, reading download rows by key); as tasks they show up in the
flow run, log, and retry like every other step.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from prefect import get_run_logger, task
from prefect.cache_policies import NO_CACHE

from storage_schemas.core.errors import ConfigError
from tasks.audio.speakers import SegmentationConfig
from tasks.core.retries import transient_only
from tasks.learning.train_config import TrainConfig
from tasks.sources.build_config import RECOMMENDED_TRAIN
from tasks.sources.download import synth_source
from tasks.sources.listing import unique_sources
from tasks.sources.manifest import (
    ShowManifest,
    Source,
    check_enrollment_video,
    enrollment_input,
    synth_options,
)
from tasks.sources.synth_show import EpisodeFiles, SynthShowConfig
from tasks.sources.video_rows import VideoRecord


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
    # The speaker stage's settings for this video: the show's `[segmentation]` with the
    # video's own number of guests (its `[[sources]]` entry's `guests`, else `[show] guests`).
    segmentation: SegmentationConfig = field(default_factory=SegmentationConfig)


@task(name="load_manifest", retry_condition_fn=transient_only, retries=1,
      retry_delay_seconds=[2], cache_policy=NO_CACHE)
def load_manifest(path: str, overrides: Sequence[str] = ()) -> ShowManifest:
    """Stage: read and validate a show manifest (errors name the file and the field), with
    `--set section.field=value` overrides applied over its stage settings."""
    return ShowManifest.load(path, overrides=tuple(overrides))


@dataclass(frozen=True)
class TrainingSettings:
    """Which show a training run is for and with what settings (`[train]` of its manifest)."""

    show: str
    config: TrainConfig


@task(name="training_settings", retry_condition_fn=transient_only, retries=1,
      retry_delay_seconds=[2], cache_policy=NO_CACHE)
def training_settings(show: str | None, manifest: str | None, overrides: Sequence[str] = (),
                      default: TrainConfig = RECOMMENDED_TRAIN) -> TrainingSettings:
    """Stage: the show and training settings of a `train` / `evaluate` run.

    With a manifest: its show and its `[train]` section (the README's recommended settings
    where it says nothing), with `--set train.field=value` overrides, exactly as `retrain`
    and the build read them. Without one: `show` and `default`.
    """
    if manifest is None:
        if overrides:
            raise ConfigError(f"--set {list(overrides)}: overrides apply to a manifest's "
                              "settings; give the show's manifest too (--manifest)")
        if not show:
            raise ConfigError("give the show to train: its name (the `show` partition of the "
                              "tables) or its manifest (--manifest infra/shows/<show>.toml)")
        return TrainingSettings(show, default)
    # Training reads only the settings: the show's media and host sample need not be here.
    loaded = ShowManifest.load(manifest, check_files=False, overrides=tuple(overrides))
    if show and show != loaded.name:
        raise ConfigError(f"show {show!r} does not match manifest {manifest} (show "
                          f"{loaded.name!r}); give one of the two")
    return TrainingSettings(loaded.name, loaded.config.train)


@task(name="check_enrollment", cache_policy=NO_CACHE)
def check_enrollment(manifest: ShowManifest, listed: Sequence[Source]) -> None:
    """Stage: once channels and playlists are listed, a `video` host enrollment must name one
    of the show's videos (a ConfigError naming the manifest's [host_enrollment] otherwise)."""
    check_enrollment_video(manifest.enrollment, listed, f"{manifest.path} [host_enrollment]")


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


def video_guests(manifest: ShowManifest, sources: Sequence[Source]) -> dict[str, int]:
    """Guests per video id, for the videos whose `[[sources]]` entry says `guests` (listed
    channel and playlist videos carry their entry's) and every Synth Show episode (its
    source's `guests`, else its own `guests` option). Videos not in it have `[show] guests`.
    """
    out: dict[str, int] = {}
    for source in manifest.sources:
        if source.kind == "synth":
            config = synth_config(manifest.name, source.options)
            guests = source.guests if source.guests is not None else config.guests
            out.update((config.video_id(i), guests) for i in range(config.n_episodes))
    for source in sources:
        if source.video_id is not None and source.guests is not None:
            out.setdefault(source.video_id, source.guests)
    return out


@task(name="plan_videos", cache_policy=NO_CACHE)
def plan_videos(manifest: ShowManifest, records: Sequence[VideoRecord],
                episodes: Sequence[EpisodeFiles],
                sources: Sequence[Source] = ()) -> list[VideoInput]:
    """Stage: the downloaded videos (status ok) with the inputs of their per-video stages.

    A Synth Show episode brings its own host sample; other shows name one in the manifest.
    `sources` (the listed sources, `merge_sources`) carry their entries' `guests`: each
    video's speaker settings say its own number of guests (`video_guests`).
    """
    generated = {e.video_id: e for e in episodes}
    guests = video_guests(manifest, sources)
    ok = [r for r in records if r.ok]
    planned = []
    for record in ok:
        episode = generated.get(record.video_id)
        path, span = enrollment_input(manifest, ok, generated=str(Path(episode.enrollment))
                                      if episode else None)
        segmentation = manifest.segmentation
        wanted = guests.get(record.video_id, segmentation.guests)
        if wanted != segmentation.guests:
            segmentation = dataclasses.replace(segmentation, guests=wanted)
        planned.append(VideoInput(record.video_id, str(record.media_path),
                                  record.captions_path, record.captions_format, path, span,
                                  segmentation))
    return planned
