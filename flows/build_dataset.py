"""Flow `build-dataset`: one show -> every table, as in docs/design.md's pipeline diagram.

Per-video stages are mapped, so a video that fails fails only its own branch (recorded in the
summary artifact; the other videos go on). The show-level stages (normalisation statistics,
word vectors, samples) run over every partition of the show that exists when they start,
including branches that completed in earlier runs and ground-truth episodes written by the
Synth Show's fast mode. Every task is cached on its inputs' content, config and code
(tasks/core/caching.py): a rerun of an unchanged build is all cache hits.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any

from prefect import flow, unmapped

from flows.reporting import Outcome, failed, outcomes, publish_summary, row_outcomes
from flows.runtime import default_task_runner, resolve_settings
from storage_schemas.core.errors import ConfigError, GesturebotError
from storage_schemas.core.settings import Settings
from tasks.audio.decode import decode_audio
from tasks.audio.speakers import segment_speakers
from tasks.audio.transcripts import transcribe
from tasks.gesture.normalize import normalize_poses
from tasks.learning.samples import build_samples_task
from tasks.learning.word_vectors import train_word_vectors_task
from tasks.pose.stage import estimate_poses
from tasks.sources.build_config import BuildConfig
from tasks.sources.download import download, list_sources, synth_source, write_videos
from tasks.sources.listing import unique_sources
from tasks.sources.manifest import (
    ShowManifest,
    Source,
    check_enrollment_video,
    enrollment_input,
)
from tasks.sources.synth_show import EpisodeFiles, SynthShowConfig
from tasks.sources.synth_show.stage import generate_synth_show


@dataclass(frozen=True)
class BuildSummary:
    """What a build did: every branch's outcome and the rows per table afterwards."""

    show: str
    outcomes: tuple[Outcome, ...]
    table_rows: dict[str, int]

    @property
    def failed(self) -> list[Outcome]:
        return failed(self.outcomes)


class BuildFailed(GesturebotError):
    """Some branches of a build failed; the rest completed and were written."""


# The manifest's `synth = { episodes = 4, seed = 0, ... }` options are SynthShowConfig fields;
# `episodes` is the manifest's friendlier name for n_episodes.
_SYNTH_ALIASES = {"episodes": "n_episodes"}


def synth_config(show: str, options: dict[str, Any]) -> SynthShowConfig:
    """The SynthShowConfig a manifest's `synth` source asks for."""
    known = {f.name for f in fields(SynthShowConfig)} - {"show"}
    named = {_SYNTH_ALIASES.get(k, k): v for k, v in options.items()}
    unknown = sorted(set(named) - known)
    if unknown:
        raise ConfigError(f"show {show}: unknown synth options {unknown}; use episodes, "
                          f"{', '.join(sorted(known - {'n_episodes'}))}")
    return SynthShowConfig(show=show, **named)


def synth_sources(episodes: Sequence[EpisodeFiles]) -> list[Source]:
    return [synth_source(e.video_id, e.video, e.captions) for e in episodes]


def build_show_tables(show: str, settings: Settings, configs: BuildConfig) -> list[Outcome]:
    """normalize_poses -> train_word_vectors -> build_samples for one show.

    Called after every per-video branch has finished (`outcomes` waits for them), so a failed
    video does not block the show: these stages use whatever partitions were written.
    """
    # One split for the statistics and the samples: global min/max come from training videos.
    normalized = normalize_poses.submit(show, settings, configs.normalize, configs.split)
    vectors = train_word_vectors_task.submit(settings, show, configs.word_vectors)
    samples = build_samples_task.submit(settings, show, vectors, configs.samples,
                                        wait_for=[normalized])
    return [*outcomes("normalize_poses", [show], [normalized]),
            *outcomes("train_word_vectors", [show], [vectors]),
            *outcomes("build_samples", [show], [samples])]


@flow(name="build-dataset", task_runner=default_task_runner())
def build_dataset(manifest: str, data_root: str | None = None,
                  overrides: list[str] | None = None,
                  fail_on_branch_error: bool = True) -> BuildSummary:
    """Build every table of one show manifest; the summary artifact lists each branch.

    Every stage setting comes from the manifest (`BuildConfig`), with `overrides`
    (`["pose.workers=1"]`, as `gesturebot build --set`) applied over it.
    """
    settings = resolve_settings(data_root)
    show = ShowManifest.load(manifest, overrides=overrides or ())
    name = show.name
    configs = show.config

    # Sources: listed channels/playlists/files, plus the Synth Show's rendered episodes.
    singles, listing_failures = list_sources(show, configs.download)
    if not listing_failures:  # a channel's videos are known now: the enrollment must be one
        check_enrollment_video(show.enrollment, singles, f"{show.path} [host_enrollment]")
    generated = [generate_synth_show(synth_config(name, s.options), settings)
                 for s in show.sources if s.kind == "synth"]
    episodes = {e.video_id: e for batch in generated for e in batch}
    sources, _ = unique_sources([*singles, *synth_sources(list(episodes.values()))])

    # Per video: download -> audio -> clips -> words -> poses, each video its own branch.
    rows = [f.result() for f in download.map(name, sources, unmapped(settings),
                                             unmapped(configs.download))]
    ok = [r for r in rows if r["status"] == "ok"]
    audio_futures = decode_audio.map(name, [r["video_id"] for r in ok],
                                     [r["media_path"] for r in ok], unmapped(settings))
    records = [*row_outcomes("download", [*listing_failures, *rows]),
               *outcomes("decode_audio", [r["video_id"] for r in ok], audio_futures)]
    audio = {a.video_id: a for a in (f.result() for f in audio_futures if f.state.is_completed())}
    audio_errors = {v: a.error for v, a in audio.items() if not a.ok}
    write_videos(name, [*listing_failures, *rows], settings, audio_errors)

    decoded = [r for r in ok if r["video_id"] in audio and audio[r["video_id"]].ok]
    # A Synth Show episode brings its own host sample; other shows name one in the manifest.
    enrollments = [enrollment_input(show, ok, generated=str(episodes[r["video_id"]].enrollment)
                                    if r["video_id"] in episodes else None)
                   for r in decoded]
    clips = [segment_speakers.submit(name, r["video_id"], audio[r["video_id"]].audio_path,
                                     path, span, show.segmentation, settings)
             for r, (path, span) in zip(decoded, enrollments, strict=True)]
    asr = configs.asr if configs.asr.backend is not None else None
    words = [transcribe.submit(name, r["video_id"], c, r["captions_path"],
                               r["captions_format"], settings, asr=asr,
                               audio_path=audio[r["video_id"]].audio_path)
             for r, c in zip(decoded, clips, strict=True)]
    # Poses read the video's clips (segment_speakers' output) and write their own tables.
    poses = [estimate_poses.submit(name, r["video_id"], settings, configs.pose, show.host_side,
                                   wait_for=[c])
             for r, c in zip(decoded, clips, strict=True)]
    video_ids = [r["video_id"] for r in decoded]
    records += [*outcomes("segment_speakers", video_ids, clips),
                *outcomes("transcribe", video_ids, words),
                *outcomes("estimate_poses", video_ids, poses)]

    # Show level: statistics, word vectors and samples over every partition of the show.
    records += build_show_tables(name, settings, configs)
    counts = publish_summary("build-dataset", records, settings)
    summary = BuildSummary(name, tuple(records), counts)
    if fail_on_branch_error and summary.failed:
        raise BuildFailed(
            f"build-dataset {name}: {len(summary.failed)} branch(es) failed "
            f"({', '.join(f'{r.stage}[{r.item}]' for r in summary.failed)}); the others were "
            "written. See the summary artifact, fix the input, and rerun: completed work is "
            "cached")
    return summary
