"""Download a show's videos with captions (yt-dlp Python API), or ingest local files in place.

Every source ends as one row of `videos`: status 'ok' with the media file, its sha256 and probe
results, or status 'failed' with the reason. A failing source never stops the others.

- yt-dlp retries each HTTP download with exponential backoff and resumes from the `.part` file
  it left (also across runs: `continuedl`), so a cut connection still yields the complete file;
- a finished download leaves `download.json` beside the media; a rerun whose file still has
  that size and sha256 skips the network entirely;
- uploaded captions are preferred, else automatic ones, as json3 (word offsets) then vtt
  (docs/design.md "Words: captions first");
- local files are hashed and probed where they are (no second copy), with sidecar captions.

The format is a single progressive file (video+audio) of at most 720p: merging separate streams
needs an ffmpeg binary, which PyAV does not ship; with ffmpeg on PATH yt-dlp may merge instead.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import shutil
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from prefect import get_run_logger, task
from prefect.cache_policies import NO_CACHE
from prefect.tasks import exponential_backoff

from storage_schemas import io, layout
from storage_schemas.core.errors import ConfigError, InputError
from storage_schemas.core.settings import Settings
from storage_schemas.videos import TABLE as VIDEOS
from tasks.audio.captions import caption_format
from tasks.core.caching import file_sha256
from tasks.sources.manifest import Filters, ShowManifest, Source, url_video_id, video_id_of

log = logging.getLogger(__name__)

RECORD_FILE = "download.json"
MEDIA_STEM = "video"


class DownloadError(InputError):
    """A source could not be fetched after yt-dlp's retries (404, cut off, not a video...)."""


@dataclass(frozen=True)
class DownloadConfig:
    """How videos are fetched (yt-dlp options that matter for the dataset)."""

    max_height: int = 720  # paper-era talk shows: 720p is plenty for pose and keeps files small
    subtitle_langs: tuple[str, ...] = ("en", "en-US", "en-GB")
    subtitle_formats: str = "json3/vtt/best"
    retries: int = 8  # HTTP retries per file inside yt-dlp (each resumes the .part file)
    backoff_s: float = 1.0  # first retry waits this long, then doubles ...
    max_backoff_s: float = 60.0  # ... up to this
    socket_timeout_s: float = 30.0
    verify_hash: bool = True  # rerun: re-hash an existing file before trusting it
    # yt-dlp >= 2025.11 needs a JavaScript runtime (and the yt-dlp-ejs scripts) for full
    # YouTube support (yt-dlp issue #15012); enable whichever of these is installed.
    js_runtimes: tuple[str, ...] = ("deno", "node")
    progress: bool = True

    def __post_init__(self) -> None:
        if self.max_height < 144:
            raise ConfigError(f"download max_height={self.max_height} must be >= 144")
        if self.retries < 0 or self.backoff_s < 0 or self.max_backoff_s < self.backoff_s:
            raise ConfigError("download retries/backoff: need retries >= 0 and "
                              "0 <= backoff_s <= max_backoff_s")
        if self.socket_timeout_s <= 0:
            raise ConfigError("download socket_timeout_s must be > 0")

    def backoff(self, n: int) -> float:
        """Seconds before retry number `n` (0-based; yt-dlp calls it with n=): doubling, capped."""
        return min(self.backoff_s * 2 ** n, self.max_backoff_s)


@dataclass(frozen=True)
class Probe:
    duration_s: float | None
    fps: float | None
    width: int | None
    height: int | None
    has_audio: bool


def probe_media(path: str | Path) -> Probe:
    """Duration, frame rate, size and audio presence of a media file (PyAV)."""
    import av

    try:
        with av.open(str(path)) as container:
            video = container.streams.video[0] if container.streams.video else None
            if video is None:
                raise InputError(f"{path}: has no video stream; give a video file")
            duration = (float(container.duration) / av.time_base if container.duration
                        else (float(video.duration * video.time_base) if video.duration
                              else None))
            rate = video.average_rate or video.guessed_rate
            return Probe(duration, float(rate) if rate else None,
                         video.codec_context.width or None, video.codec_context.height or None,
                         bool(container.streams.audio))
    except av.error.FFmpegError as exc:
        raise InputError(f"{path}: not a readable video file ({exc})") from None


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def failed_row(show: str, source: Source, video_id: str, error: str,
               attempts: int = 1) -> dict[str, Any]:
    """A `videos` row recording a source that could not be used, and why."""
    return VIDEOS.row(show=show, video_id=video_id, source=source.location,
                      source_kind=_kind(source), status="failed", error=error,
                      attempts=attempts, ingested_at=_now())


def _kind(source: Source) -> str:
    return {"youtube": "youtube", "playlist": "youtube", "channel": "youtube", "url": "url",
            "local": "local", "synth": "synth"}[source.kind]


def _ok_row(show: str, source: Source, video_id: str, media: Path, sha256: str,
            captions: Path | None, info: Path | None, title: str | None,
            attempts: int) -> dict[str, Any]:
    probe = probe_media(media)
    return VIDEOS.row(
        show=show, video_id=video_id, source=source.location, source_kind=_kind(source),
        status="ok", title=title, media_path=str(media), sha256=sha256,
        size_bytes=media.stat().st_size, duration_s=probe.duration_s, fps=probe.fps,
        width=probe.width, height=probe.height, has_audio=probe.has_audio,
        captions_path=str(captions) if captions else None,
        captions_format=("synth" if source.kind == "synth" else caption_format(captions))
        if captions else None,
        info_path=str(info) if info else None, attempts=attempts, ingested_at=_now())


# ------------------------------------------------------------------------------ local files


def ingest_local(show: str, source: Source) -> dict[str, Any]:
    """A `videos` row for a local (or generated) file: hashed and probed where it lies."""
    media = Path(source.location)
    video_id = source.video_id or media.stem
    if not media.is_file():
        return failed_row(show, source, video_id, f"{media}: file not found")
    try:
        return _ok_row(show, source, video_id, media, file_sha256(media), source.captions,
                       None, media.stem, attempts=1)
    except InputError as exc:
        return failed_row(show, source, video_id, str(exc))


# --------------------------------------------------------------------------------- yt-dlp


class _QuietLogger:
    """Route yt-dlp's messages to `logging` (it prints to stdout otherwise)."""

    def debug(self, msg: str) -> None:
        log.debug(msg)

    def info(self, msg: str) -> None:
        log.debug(msg)

    def warning(self, msg: str) -> None:
        log.warning(msg)

    def error(self, msg: str) -> None:
        log.info(msg)  # the failure itself is raised and recorded by the caller


class _ProgressBar:
    """One tqdm bar per file, fed by yt-dlp's progress hook."""

    def __init__(self, label: str, enabled: bool) -> None:
        self._label, self._enabled, self._bar = label, enabled, None

    def __call__(self, status: dict[str, Any]) -> None:
        if not self._enabled:
            return
        from tqdm import tqdm

        total = status.get("total_bytes") or status.get("total_bytes_estimate")
        if self._bar is None:
            self._bar = tqdm(total=total, unit="B", unit_scale=True, desc=self._label,
                             leave=False)
        if total and self._bar.total != total:
            self._bar.total = total
        self._bar.n = status.get("downloaded_bytes") or 0
        self._bar.refresh()
        if status.get("status") in ("finished", "error"):
            self.close()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


def _format(max_height: int) -> str:
    single = f"b[height<=?{max_height}][ext=mp4]/b[height<=?{max_height}]"
    if shutil.which("ffmpeg"):
        return (f"bv*[height<={max_height}][ext=mp4]+ba[ext=m4a]/{single}/"
                f"bv*[height<={max_height}]+ba/b")
    return f"{single}/b"


def ydl_options(config: DownloadConfig, out_dir: Path | None,
                hooks: Sequence[Any] = ()) -> dict[str, Any]:
    """The yt-dlp options of a download (also used to list channels when out_dir is None)."""
    options: dict[str, Any] = {
        "format": _format(config.max_height),
        "writesubtitles": True,
        "writeautomaticsub": True,
        "subtitleslangs": list(config.subtitle_langs),
        "subtitlesformat": config.subtitle_formats,
        "writeinfojson": True,
        "retries": config.retries,
        "fragment_retries": config.retries,
        "file_access_retries": 3,
        "extractor_retries": config.retries,
        "retry_sleep_functions": {"http": config.backoff, "fragment": config.backoff,
                                  "extractor": config.backoff},
        "continuedl": True,  # resume .part files, also those of an earlier run
        "socket_timeout": config.socket_timeout_s,
        "noplaylist": True,
        "quiet": True,
        "no_warnings": False,
        "noprogress": True,
        "logger": _QuietLogger(),
        "progress_hooks": list(hooks),
        "overwrites": False,
        "restrictfilenames": True,
        "js_runtimes": {name: {} for name in config.js_runtimes},
    }
    if out_dir is not None:
        options["outtmpl"] = {"default": str(out_dir / f"{MEDIA_STEM}.%(ext)s")}
    return options


def _record_path(out_dir: Path) -> Path:
    return out_dir / RECORD_FILE


def _existing(out_dir: Path, config: DownloadConfig) -> dict[str, Any] | None:
    """The record of a finished download whose file is still there and intact, else None."""
    record_path = _record_path(out_dir)
    if not record_path.is_file():
        return None
    try:
        record = json.loads(record_path.read_text())
        media = out_dir / record["media"]
    except (json.JSONDecodeError, KeyError, TypeError):
        return None
    if not media.is_file() or media.stat().st_size != record.get("size_bytes"):
        return None
    if config.verify_hash and file_sha256(media) != record.get("sha256"):
        return None
    return record


def _remove_stale(out_dir: Path) -> None:
    """Drop finished files that failed validation; `.part` files stay so the download resumes."""
    if not out_dir.is_dir():
        return
    for path in out_dir.glob(f"{MEDIA_STEM}.*"):
        if path.suffix != ".part" and path.is_file():
            path.unlink()
    _record_path(out_dir).unlink(missing_ok=True)


def _captions_in(out_dir: Path, langs: Sequence[str]) -> Path | None:
    """The best caption file yt-dlp wrote: preferred language first, json3 before vtt."""
    found = sorted(p for p in out_dir.glob(f"{MEDIA_STEM}.*.*")
                   if p.suffix in (".json3", ".vtt", ".srt"))
    rank = {".json3": 0, ".vtt": 1, ".srt": 2}

    def key(path: Path) -> tuple[int, int]:
        lang = path.name[len(MEDIA_STEM) + 1:-len(path.suffix)]
        return (list(langs).index(lang) if lang in langs else len(langs), rank[path.suffix])

    return min(found, key=key) if found else None


def fetch(url: str, out_dir: Path, config: DownloadConfig, label: str = "") -> dict[str, Any]:
    """Download one video with captions and info json into out_dir; the record of what came.

    Raises DownloadError after yt-dlp's own retries.
    """
    import yt_dlp

    out_dir.mkdir(parents=True, exist_ok=True)
    bar = _ProgressBar(label or url, config.progress)
    try:
        with yt_dlp.YoutubeDL(ydl_options(config, out_dir, [bar])) as ydl:
            info = ydl.extract_info(url, download=True)
            done = (info or {}).get("requested_downloads") or [{}]
            media = Path(done[0].get("filepath") or ydl.prepare_filename(info)) if info else None
    except yt_dlp.utils.YoutubeDLError as exc:
        raise DownloadError(f"{url}: {_clean(str(exc))}") from None
    finally:
        bar.close()
    if info is None or media is None or not media.is_file():
        raise DownloadError(f"{url}: yt-dlp finished without a media file")
    info_path = media.with_suffix(".info.json")
    record = {
        "url": url, "media": media.name, "size_bytes": media.stat().st_size,
        "sha256": file_sha256(media), "title": info.get("title"),
        "captions": (c.name if (c := _captions_in(out_dir, config.subtitle_langs)) else None),
        "info": info_path.name if info_path.is_file() else None,
    }
    _record_path(out_dir).write_text(json.dumps(record, indent=1))
    return record


def _clean(message: str) -> str:
    return message.removeprefix("ERROR: ").strip()


def download_video(show: str, source: Source, settings: Settings,
                   config: DownloadConfig) -> dict[str, Any]:
    """A `videos` row for one url/YouTube source: skipped when already here and intact.

    Raises DownloadError when the source cannot be fetched (the caller records or retries).
    """
    if source.video_id is None:
        raise DownloadError(f"{source.location}: a {source.kind} expands to videos first "
                            "(expand_source)")
    out_dir = Path(layout.media_dir(settings, show, source.video_id))
    record = _existing(out_dir, config)
    if record is None:
        _remove_stale(out_dir)
        log.info("downloading %s -> %s", source.location, out_dir)
        record = fetch(source.location, out_dir, config, label=source.video_id)
    else:
        log.info("already downloaded: %s", source.video_id)
    try:
        return _ok_row(show, source, source.video_id, out_dir / record["media"],
                       record["sha256"], out_dir / record["captions"]
                       if record.get("captions") else None,
                       out_dir / record["info"] if record.get("info") else None,
                       record.get("title"), attempts=1)
    except InputError as exc:
        raise DownloadError(str(exc)) from None


# ------------------------------------------------------------------------------ expansion


def _passes(entry: dict[str, Any], filters: Filters) -> bool:
    date = entry.get("upload_date")
    if date and (filters.date_after or filters.date_before):
        day = dt.datetime.strptime(date, "%Y%m%d").date()
        if filters.date_after and day < filters.date_after:
            return False
        if filters.date_before and day > filters.date_before:
            return False
    duration = entry.get("duration")
    if duration is not None:
        if filters.min_duration_s is not None and duration < filters.min_duration_s:
            return False
        if filters.max_duration_s is not None and duration > filters.max_duration_s:
            return False
    return True


def expand_source(source: Source, filters: Filters, config: DownloadConfig) -> list[Source]:
    """The videos of a playlist or channel (newest first as YouTube lists them), filtered.

    Flat listing gives ids without dates; when the manifest filters on dates, each candidate's
    metadata is fetched (no media) until `max_videos` pass.
    """
    import yt_dlp

    if not source.is_collection:
        return [source]
    if source.kind == "synth":
        raise DownloadError("a synth source is generated by tasks.sources.synth_show, not "
                            "downloaded")
    options = ydl_options(config, None) | {"extract_flat": "in_playlist", "noplaylist": False}
    try:
        with yt_dlp.YoutubeDL(options) as ydl:
            listing = ydl.extract_info(source.location, download=False) or {}
            entries = _flatten(listing.get("entries") or [])
            picked: list[Source] = []
            for entry in entries:
                url = entry.get("url") or entry.get("webpage_url") or entry.get("id")
                vid = video_id_of(str(entry.get("id", ""))) or video_id_of(str(url))
                if vid is None:
                    continue
                if filters.date_after or filters.date_before:
                    entry = ydl.extract_info(f"https://www.youtube.com/watch?v={vid}",
                                             download=False, process=False) or entry
                if _passes(entry, filters):
                    picked.append(Source("youtube", f"https://www.youtube.com/watch?v={vid}",
                                         vid))
                if filters.max_videos and len(picked) >= filters.max_videos:
                    break
    except yt_dlp.utils.YoutubeDLError as exc:
        raise DownloadError(f"{source.location}: cannot list videos: {_clean(str(exc))}") \
            from None
    return picked


def _flatten(entries: Any) -> Iterator[dict[str, Any]]:
    """Channel listings nest tabs (Videos, Shorts, Live) as playlists of entries."""
    for entry in entries:
        if not isinstance(entry, dict):
            continue
        if entry.get("_type") == "playlist" and entry.get("entries") is not None:
            yield from _flatten(entry["entries"])
        else:
            yield entry


def collection_video_id(source: Source) -> str:
    """The id under which a collection that cannot be listed is recorded as failed."""
    return url_video_id(source.location)


# ---------------------------------------------------------------------------------- a show


def acquire(show: str, source: Source, settings: Settings, config: DownloadConfig) -> dict:
    """One source -> one `videos` row, never raising for a bad source (recorded instead)."""
    if source.kind in ("local", "synth"):
        return ingest_local(show, source)
    try:
        return download_video(show, source, settings, config)
    except DownloadError as exc:
        log.warning("download failed: %s", exc)
        return failed_row(show, source, source.video_id or collection_video_id(source),
                          str(exc), attempts=1 + config.retries)


def plan_sources(manifest: ShowManifest, config: DownloadConfig) -> tuple[list[Source],
                                                                           list[dict]]:
    """Single-video sources of a manifest (collections expanded) and rows for failed listings."""
    singles: list[Source] = []
    failures: list[dict] = []
    for source in manifest.sources:
        if source.kind == "synth":
            continue  # generated by the Synth Show flow, then ingested as local files
        try:
            singles.extend(expand_source(source, manifest.filters, config))
        except DownloadError as exc:
            failures.append(failed_row(manifest.name, source, collection_video_id(source),
                                       str(exc)))
    if manifest.filters.max_videos:
        singles = singles[:manifest.filters.max_videos]
    return singles, failures


def download_show(manifest: ShowManifest, settings: Settings,
                  config: DownloadConfig) -> list[dict[str, Any]]:
    """Every source of a show to `videos` rows (without Prefect; the flow maps `download`)."""
    from tqdm import tqdm

    singles, rows = plan_sources(manifest, config)
    for source in tqdm(singles, desc=f"{manifest.name}: videos", unit="video",
                       disable=not config.progress):
        rows.append(acquire(manifest.name, source, settings, config))
    return rows


# ------------------------------------------------------------------------------ the stage

DOWNLOAD_RETRIES = 3


def synth_source(video_id: str, video: Path, captions: Path | None) -> Source:
    """A generated Synth Show episode as a source: ingested in place like a local file."""
    return Source("synth", str(video), video_id, captions=captions)


@task(name="download", retries=DOWNLOAD_RETRIES,
      retry_delay_seconds=exponential_backoff(backoff_factor=10), retry_jitter_factor=0.5,
      # No Prefect cache record: a recorded failure must be retried by the next build, and a
      # deleted file fetched again. Idempotence comes from the on-disk check instead (a file
      # still matching its download.json size and sha256 is not fetched again).
      cache_policy=NO_CACHE)
def download(show: str, source: Source, settings: Settings,
             config: DownloadConfig = DownloadConfig()) -> dict[str, Any]:
    """Stage: one source -> its `videos` row; after the last retry a failure is recorded."""
    from prefect.runtime import task_run

    if source.kind in ("local", "synth"):
        return ingest_local(show, source)
    try:
        return download_video(show, source, settings, config)
    except DownloadError as exc:
        attempt = task_run.run_count or 1
        if attempt <= DOWNLOAD_RETRIES:
            raise  # Prefect retries with backoff
        get_run_logger().warning("%s: giving up after %d attempts: %s", source.location,
                                 attempt, exc)
        return failed_row(show, source, source.video_id or collection_video_id(source),
                          str(exc), attempts=attempt)


@task(name="list_sources", retries=DOWNLOAD_RETRIES,
      retry_delay_seconds=exponential_backoff(backoff_factor=10), cache_policy=NO_CACHE)
def list_sources(manifest: ShowManifest,
                 config: DownloadConfig = DownloadConfig()) -> tuple[list[Source], list[dict]]:
    """Stage: a manifest's single-video sources (channels/playlists listed) + failed listings."""
    singles, failures = plan_sources(manifest, config)
    get_run_logger().info("%s: %d videos to fetch, %d sources could not be listed",
                          manifest.name, len(singles), len(failures))
    return singles, failures


def merge_audio_failures(rows: Sequence[dict[str, Any]],
                         audio_errors: dict[str, str]) -> list[dict[str, Any]]:
    """Rows with the audio stage's failures recorded (status failed, the reason in error)."""
    merged = []
    for row in rows:
        reason = audio_errors.get(row["video_id"])
        if reason and row["status"] == "ok":
            row = {**row, "status": "failed", "error": f"audio: {reason}"}
        merged.append(row)
    return merged


@task(name="write_videos", retries=2, retry_delay_seconds=[1, 10], cache_policy=NO_CACHE)
def write_videos(show: str, rows: list[dict[str, Any]], settings: Settings,
                 audio_errors: dict[str, str] | None = None) -> io.WriteResult:
    """Stage: the show's `videos` partition, one row per source (the single writer of it)."""
    merged = merge_audio_failures(rows, audio_errors or {})
    result = io.write_partition("videos", merged, settings, show=show)
    failed = [r for r in merged if r["status"] == "failed"]
    get_run_logger().info("%s: %d videos, %d failed%s", show, len(merged), len(failed),
                          "".join(f"\n  {r['video_id']}: {r['error']}" for r in failed[:20]))
    return result
