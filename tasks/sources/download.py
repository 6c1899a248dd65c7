"""Stages `list_sources`, `download` and `write_videos`: a show's sources to the `videos` table.

Every source ends as one row of `videos`: status 'ok' with the media file, its sha256 and probe
results, or status 'failed' with the reason. A failing source never stops the others.

- `list_sources`: the manifest's single videos, channels and playlists listed, each video id
  once (tasks/sources/listing.py);
- `download`: one source -> its row. Local and generated files are hashed and probed in place
  (tasks/sources/local.py); urls are fetched by yt-dlp, capped in size and time
  (tasks/sources/ytdlp.py). A transient failure (connection cut, 5xx, timeout) is retried by
  Prefect with back-off; a permanent one (4xx, a cap, not a video) is recorded at once.
  `attempts` counts the tries;
- `write_videos`: the show's `videos` partition, the single writer of that table.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from prefect import get_run_logger, task
from prefect.cache_policies import NO_CACHE
from prefect.tasks import exponential_backoff

from storage_schemas import TABLES, io, layout
from storage_schemas.core.settings import Settings
from tasks.core.naming import stage_run_name
from tasks.core.retries import transient_only
from tasks.sources.listing import collection_video_id, plan_sources
from tasks.sources.local import ingest_local
from tasks.sources.manifest import ShowManifest, Source
from tasks.sources.video_rows import VideoRecord, failed_row
from tasks.sources.ytdlp import DownloadConfig, DownloadError, download_video

DOWNLOAD_RETRIES = 3
DEFAULT_DOWNLOAD = DownloadConfig()


def synth_source(video_id: str, video: Path, captions: Path | None) -> Source:
    """A generated Synth Show episode as a source: ingested in place like a local file."""
    return Source("synth", str(video), video_id, captions=captions)


def _transient_failure(task: Any, task_run: Any, state: Any) -> bool:
    """Prefect retry condition: retry only a failure that may go away (not a permanent one)."""
    try:
        state.result()
    except DownloadError as exc:
        return not exc.permanent
    except Exception:  # noqa: BLE001 - anything unexpected is worth another try
        return True
    return False


@task(name="download", retries=DOWNLOAD_RETRIES, task_run_name=stage_run_name,
      retry_delay_seconds=exponential_backoff(backoff_factor=10), retry_jitter_factor=0.5,
      retry_condition_fn=_transient_failure,
      # No Prefect cache record: a recorded failure must be retried by the next build, and a
      # deleted file fetched again. Idempotence comes from the on-disk check instead (a file
      # still matching its download.json size and sha256 is not fetched again).
      cache_policy=NO_CACHE)
def download(show: str, source: Source, settings: Settings,
             config: DownloadConfig = DEFAULT_DOWNLOAD) -> VideoRecord:
    """Stage: one source -> its `videos` record; a permanent failure or the last try is
    recorded (status failed, the reason in `error`)."""
    from prefect.runtime import task_run

    if source.kind in ("local", "synth"):
        return ingest_local(show, source)
    attempt = task_run.run_count or 1
    try:
        return download_video(show, source, settings, config, attempts=attempt)
    except DownloadError as exc:
        if not exc.permanent and attempt <= DOWNLOAD_RETRIES:
            raise  # Prefect retries with backoff
        get_run_logger().warning("%s: %s after %d attempt(s): %s", source.location,
                                 "permanent failure" if exc.permanent else "giving up",
                                 attempt, exc)
        return failed_row(show, source, source.video_id or collection_video_id(source),
                          str(exc), attempts=attempt)


@task(name="list_sources", retries=DOWNLOAD_RETRIES,
      retry_delay_seconds=exponential_backoff(backoff_factor=10), cache_policy=NO_CACHE)
def list_sources(manifest: ShowManifest, config: DownloadConfig = DEFAULT_DOWNLOAD
                 ) -> tuple[list[Source], list[VideoRecord]]:
    """Stage: a manifest's single-video sources (channels/playlists listed, each video once)
    and the rows of sources that could not be listed."""
    singles, failures, duplicates = plan_sources(manifest, config)
    logger = get_run_logger()
    logger.info("%s: %d videos to fetch, %d sources could not be listed, %d duplicates left out",
                manifest.name, len(singles), len(failures), len(duplicates))
    for duplicate in duplicates:
        logger.warning("%s: duplicate source %s", manifest.name, duplicate)
    return singles, failures


def merge_audio_failures(records: Sequence[VideoRecord],
                         audio_errors: dict[str, str]) -> list[VideoRecord]:
    """Records with the audio stage's failures recorded (status failed, the reason in error)."""
    merged = []
    for record in records:
        reason = audio_errors.get(record.video_id)
        merged.append(record.failed(f"audio: {reason}") if reason and record.ok else record)
    return merged


def one_row_per_video(records: Sequence[VideoRecord]) -> tuple[list[VideoRecord], list[str]]:
    """Each video id once: an `ok` record wins over a `failed` one, else the first (the table's
    key is (show, video_id); a duplicate must not stop the show's other videos)."""
    best: dict[str, VideoRecord] = {}
    dropped: list[str] = []
    for record in records:
        first = best.get(record.video_id)
        if first is None:
            best[record.video_id] = record
            continue
        dropped.append(f"{record.video_id} ({record.source})")
        if not first.ok and record.ok:
            best[record.video_id] = record
    return list(best.values()), dropped


# Path columns of `videos`: stored relative to the data root (a copied or moved data root keeps
# working and stays cached); a file outside the data root keeps its absolute path.
PATH_COLUMNS = ("media_path", "captions_path", "info_path")


FILE_SOURCE_KINDS = ("local", "synth")  # kinds whose `source` is a path, not a URL


def stored_paths(row: Mapping[str, Any], settings: Settings) -> dict[str, Any]:
    """`row` with its paths as stored in the table (relative to the data root when inside).

    A file source inside the data root (the Synth Show's rendered episodes) is stored relative
    to it too, so a copied or moved data root holds no path pointing back to the old one; a
    URL, or a file elsewhere, stays as the manifest gave it.
    """
    stored = {**row, **{c: layout.relative_to_root(settings, row[c]) for c in PATH_COLUMNS
                        if row.get(c) is not None}}
    if row.get("source_kind") in FILE_SOURCE_KINDS and row.get("source"):
        inside = layout.relative_to_root(settings, row["source"])
        if inside is not None and not Path(inside).is_absolute():
            stored["source"] = inside
    return stored


WALL_CLOCK_COLUMNS = ("ingested_at",)


def keep_ingestion_times(show: str, rows: list[dict[str, Any]], settings: Settings
                         ) -> list[dict[str, Any]]:
    """A video whose row is otherwise unchanged keeps the time it was first ingested.

    So a rebuild of the same videos writes the same rows, `write_partition` commits nothing,
    and the stages that read the `videos` partition (the dataset report) stay cache hits. A
    video whose row changed (a new file, a failure, a fix) gets this build's time.
    """
    current = io.read("videos", settings, show=show)
    if current.is_empty():
        return rows
    spec = TABLES["videos"]
    before = {r["video_id"]: r for r in current.drop("show").to_dicts()}
    now = io.conform(spec, rows, {"show": show}).to_pylist()
    kept = []
    for row, conformed in zip(rows, now, strict=True):
        old = before.get(conformed["video_id"])
        if old is not None and all(old.get(k) == v for k, v in conformed.items()
                                   if k not in WALL_CLOCK_COLUMNS):
            row = {**row, **{k: old[k] for k in WALL_CLOCK_COLUMNS}}
        kept.append(row)
    return kept


@task(name="write_videos", retry_condition_fn=transient_only,
      retries=2, retry_delay_seconds=[1, 10], cache_policy=NO_CACHE)
def write_videos(show: str, records: list[VideoRecord], settings: Settings,
                 audio_errors: dict[str, str] | None = None) -> io.WriteResult:
    """Stage: the show's `videos` partition, one row per video (the single writer of it)."""
    merged, dropped = one_row_per_video(merge_audio_failures(records, audio_errors or {}))
    logger = get_run_logger()
    if dropped:
        logger.warning("%s: %d duplicate rows left out: %s", show, len(dropped),
                       ", ".join(dropped[:20]))
    stored = keep_ingestion_times(show, [stored_paths(r, settings) for r in merged], settings)
    result = io.write_partition("videos", stored, settings, show=show)
    failed = [r for r in merged if not r.ok]
    logger.info("%s: %d videos, %d failed%s", show, len(merged), len(failed),
                "".join(f"\n  {r.video_id}: {r.error}" for r in failed[:20]))
    return result
