"""Flow `build-dataset`: one show -> every table, as in docs/design.md's pipeline diagram.

Per-video stages are mapped, so a video that fails fails only its own branch (recorded in the
summary artifact; the other videos go on). The show-level stages (normalisation statistics,
word vectors, samples) run over every partition of the show that exists when they start,
including branches that completed in earlier runs and ground-truth episodes written by the
Synth Show's fast mode; before them, the rows of videos that left the manifest or failed in
this build are removed from every table (tasks/sources/withdraw.py). Every task is cached by
the contract of tasks/core/caching.py: a rerun of an unchanged build is all cache hits. One
build of a show runs at a time (tasks/core/locks.py). The flow body only composes tasks.
"""

from __future__ import annotations

from dataclasses import dataclass

from prefect import flow, get_run_logger, unmapped

from flows.reporting import (
    BranchesFailed,
    Outcome,
    all_ok,
    failed,
    outcomes,
    publish_summary,
    row_outcomes,
)
from flows.runtime import default_task_runner, resolve_settings, results_under_data_root
from storage_schemas.core.settings import Settings
from tasks.audio.decode import decode_audio
from tasks.audio.speakers import segment_speakers
from tasks.audio.transcripts import transcribe
from tasks.core.locks import show_build_slot
from tasks.core.naming import flow_run_name
from tasks.gesture.normalize import normalize_poses
from tasks.learning.samples import build_samples_task, count_usable_clips
from tasks.learning.word_vectors import train_word_vectors_task
from tasks.pose.stage import estimate_poses
from tasks.report.dataset import dataset_report
from tasks.sources.build_config import BuildConfig
from tasks.sources.download import download, list_sources, write_videos
from tasks.sources.manifest import ShowManifest
from tasks.sources.plan import (
    check_enrollment,
    load_manifest,
    merge_sources,
    plan_videos,
    synth_configs,
)
from tasks.sources.synth_show.stage import render_synth_episode
from tasks.sources.withdraw import withdraw_videos


@dataclass(frozen=True)
class BuildSummary:
    """What a build did: every branch's outcome and the rows per table afterwards."""

    show: str
    outcomes: tuple[Outcome, ...]
    table_rows: dict[str, int]

    @property
    def failed(self) -> list[Outcome]:
        return failed(self.outcomes)


class BuildFailed(BranchesFailed):
    """Some branches of a build failed; the rest completed and were written."""


SHOW_STAGES = ("normalize_poses", "train_word_vectors", "build_samples")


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


@flow(name="build-dataset", flow_run_name=flow_run_name, task_runner=default_task_runner())
def build_dataset(manifest: str, data_root: str | None = None,
                  overrides: list[str] | None = None,
                  fail_on_branch_error: bool = True,
                  wait_for_other_build_s: float | None = 3600.0) -> BuildSummary:
    """Build every table of one show manifest; the summary artifact lists each branch.

    Every stage setting comes from the manifest (`BuildConfig`), with `overrides`
    (`["pose.workers=1"]`, as `gesturebot build --set`) applied over it. One build of a show
    at a time (tasks/core/locks.py): a second build of the same show waits up to
    `wait_for_other_build_s` (None: as long as it takes), then refuses with ShowBusy.
    """
    settings = resolve_settings(data_root)
    show = load_manifest(manifest, overrides or [])
    with show_build_slot(settings, show.name, wait_for_other_build_s, get_run_logger()), \
            results_under_data_root(settings):
        records = build_show(show, settings, show.config)
        counts = publish_summary("build-dataset", records, settings, show=show.name)
    summary = BuildSummary(show.name, tuple(records), counts)
    if fail_on_branch_error and summary.failed:
        raise BuildFailed(
            f"build-dataset {show.name}: {len(summary.failed)} branch(es) failed "
            f"({', '.join(f'{r.stage}[{r.item}]' for r in summary.failed)}); the others were "
            "written. See the summary artifact, fix the input, and rerun: completed work is "
            "cached")
    return summary


def build_show(show: ShowManifest, settings: Settings, configs: BuildConfig) -> list[Outcome]:
    """The build's steps, in the order of the pipeline diagram; every branch's outcome."""
    name = show.name
    # Sources: listed channels/playlists/files, plus the Synth Show's rendered episodes.
    singles, listing_failures = list_sources(show, configs.download)
    if not listing_failures:  # a channel's videos are known now: the enrollment must be one
        check_enrollment(show, singles)
    # One task per rendered episode: a Dask cluster renders them on all its workers.
    episodes = [e.result() for config in synth_configs(show)
                for e in render_synth_episode.map(unmapped(config), range(config.n_episodes),
                                                  unmapped(settings))]
    sources = merge_sources(singles, episodes)

    # Per video: download -> audio -> clips -> words -> poses, each video its own branch.
    rows = [f.result() for f in download.map(name, sources, unmapped(settings),
                                             unmapped(configs.download))]
    videos = plan_videos(show, rows, episodes, sources)
    audio_futures = decode_audio.map(name, [v.video_id for v in videos],
                                     [v.media_path for v in videos], unmapped(settings))
    records = [*row_outcomes("download", [*listing_failures, *rows]),
               *outcomes("decode_audio", [v.video_id for v in videos], audio_futures)]
    audio = {a.video_id: a for a in (f.result() for f in audio_futures if f.state.is_completed())}
    write_videos(name, [*listing_failures, *rows], settings,
                 {v: a.error for v, a in audio.items() if not a.ok})

    decoded = [v for v in videos if v.video_id in audio and audio[v.video_id].ok]
    clips = [segment_speakers.submit(name, v.video_id, audio[v.video_id].audio_file(settings),
                                     v.enrollment_path, v.enrollment_span, v.segmentation,
                                     settings)
             for v in decoded]
    asr = configs.asr if configs.asr.backend is not None else None  # manifest [asr]
    words = [transcribe.submit(name, v.video_id, c, v.captions_path, v.captions_format,
                               settings, asr=asr, audio_path=audio[v.video_id].audio_file(settings))
             for v, c in zip(decoded, clips, strict=True)]
    # Poses read the video's clips (segment_speakers' output) and write their own tables.
    poses = [estimate_poses.submit(name, v.video_id, settings, configs.pose, show.host_side,
                                   wait_for=[c])
             for v, c in zip(decoded, clips, strict=True)]
    video_ids = [v.video_id for v in decoded]
    records += [*outcomes("segment_speakers", video_ids, clips),
                *outcomes("transcribe", video_ids, words),
                *outcomes("estimate_poses", video_ids, poses)]

    # The dataset follows the manifest: a video that left it, or failed now, leaves every table.
    withdraw_videos(name, all_ok(video_ids, records), settings)

    # Show level: statistics, word vectors and samples over every partition of the show. A show
    # whose clips were all dropped is a successful build with a warning and the reasons.
    usable = count_usable_clips(settings, name)
    if usable.usable:
        records += build_show_tables(name, settings, configs)
    else:
        records += [Outcome(stage, name, "Skipped", True, usable.message())
                    for stage in SHOW_STAGES]
    # The dataset report (HTML with pictures), linked from an artifact on this run.
    records += outcomes("dataset_report", [name], [dataset_report.submit(name, settings)])
    return records
