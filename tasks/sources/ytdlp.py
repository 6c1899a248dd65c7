"""Fetch one video with its captions through yt-dlp (Python API), capped in size and time.

- yt-dlp retries each HTTP download with exponential backoff and resumes from the `.part` file
  it left (also across runs: `continuedl`), so a cut connection still yields the complete file;
- every fetch is capped: a file larger than `max_filesize_mb` (announced or while it streams,
  e.g. a 200 response without Content-Length that never ends) and a fetch running longer than
  `deadline_s` (retries and back-off included) are stopped and their `.part` removed;
- an HTTP error that will not go away by retrying (4xx other than 408/425/429), a cap and an
  unsupported url are `permanent`; the stage does not retry those;
- a finished download leaves `download.json` beside the media; a rerun whose file still has
  that size and sha256 skips the network entirely;
- uploaded captions are preferred, else automatic ones, as json3 (word offsets) then vtt.

The format is a single progressive file (video+audio) of at most 720p: merging separate streams
needs an ffmpeg binary, which PyAV does not ship; with ffmpeg on PATH yt-dlp may merge instead.
"""

from __future__ import annotations

import json
import logging
import math
import re
import shutil
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from storage_schemas import files, layout
from storage_schemas.core.errors import ConfigError, InputError
from storage_schemas.core.settings import Settings
from tasks.core.caching import file_sha256
from tasks.sources.source import Source
from tasks.sources.video_rows import VideoRecord, ok_row

log = logging.getLogger(__name__)

RECORD_FILE = "download.json"
MEDIA_STEM = "video"
MIB = 1024 * 1024
# 4xx answers that a later try can get past: request timeout, too early, too many requests.
TRANSIENT_4XX = frozenset({408, 425, 429})
_HTTP_STATUS = re.compile(r"HTTP Error (\d{3})")


class DownloadError(InputError):
    """A source could not be fetched (404, cut off, too large, not a video...).

    `permanent`: trying again cannot help (a 4xx, a cap, an unsupported url); the stage records
    the failure at once instead of retrying.
    """

    def __init__(self, message: str, permanent: bool = False) -> None:
        super().__init__(message)
        self.permanent = permanent


class DownloadCapExceeded(DownloadError):
    """The file grew past `max_filesize_mb`, or the fetch ran past `deadline_s`."""

    def __init__(self, message: str) -> None:
        super().__init__(message, permanent=True)


@dataclass(frozen=True)
class DownloadConfig:
    """How videos are fetched (manifest `[download]`; yt-dlp options that matter for the data)."""

    max_height: int = 720  # paper-era talk shows: 720p is plenty for pose and keeps files small
    subtitle_langs: tuple[str, ...] = ("en", "en-US", "en-GB")
    subtitle_formats: str = "json3/vtt/best"
    retries: int = 8  # HTTP retries per file inside yt-dlp (each resumes the .part file)
    backoff_s: float = 1.0  # first retry waits this long, then doubles ...
    max_backoff_s: float = 60.0  # ... up to this
    socket_timeout_s: float = 30.0
    # A 720p talk-show episode is 0.1-1 GB; past this a source is not a video we want (or a
    # stream that never ends).
    max_filesize_mb: float = 4096.0
    # One fetch of one video, yt-dlp's retries and back-off included; a slow source is cut
    # off here instead of holding the build (the next build tries again).
    deadline_s: float = 3600.0
    verify_hash: bool = True  # rerun: re-hash an existing file before trusting it
    # yt-dlp >= 2025.11 needs a JavaScript runtime (and the yt-dlp-ejs scripts) for full
    # YouTube support (yt-dlp issue #15012); enable whichever of these is installed.
    js_runtimes: tuple[str, ...] = ("deno", "node")
    progress: bool = True

    def __post_init__(self) -> None:
        problems = []
        if self.max_height < 144:
            problems.append(f"max_height={self.max_height} must be >= 144")
        if self.retries < 0 or self.backoff_s < 0 or self.max_backoff_s < self.backoff_s:
            problems.append("retries/backoff: need retries >= 0 and "
                            "0 <= backoff_s <= max_backoff_s")
        for name in ("socket_timeout_s", "max_filesize_mb", "deadline_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                problems.append(f"{name}={value} must be a finite number > 0")
        if problems:
            raise ConfigError("download config: " + "; ".join(problems))

    @property
    def max_filesize_bytes(self) -> int:
        return int(self.max_filesize_mb * MIB)

    def backoff(self, n: int) -> float:
        """Seconds before retry number `n` (0-based; yt-dlp calls it with n=): doubling, capped."""
        return min(self.backoff_s * 2 ** n, self.max_backoff_s)


def http_status(exc: BaseException) -> int | None:
    """The HTTP status behind a yt-dlp error (its exc_info / cause chain, or its message)."""
    seen: set[int] = set()
    stack: list[Any] = [exc]
    while stack:
        item = stack.pop()
        if item is None or id(item) in seen:
            continue
        seen.add(id(item))
        status = getattr(item, "status", None)
        if isinstance(status, int) and 100 <= status < 600:
            return status
        exc_info = getattr(item, "exc_info", None)
        if isinstance(exc_info, tuple) and len(exc_info) > 1:
            stack.append(exc_info[1])
        stack.extend([getattr(item, "cause", None), item.__cause__, item.__context__])
    match = _HTTP_STATUS.search(str(exc))
    return int(match.group(1)) if match else None


def is_permanent(exc: BaseException) -> bool:
    """True when retrying cannot help: a 4xx (except 408/425/429) or an unsupported url."""
    status = http_status(exc)
    if status is not None:
        return 400 <= status < 500 and status not in TRANSIENT_4XX
    return "Unsupported URL" in str(exc)


class _QuietLogger:
    """Route yt-dlp's messages to `logging` (it prints to stdout otherwise); keep the notices."""

    def __init__(self) -> None:
        self.notices: list[str] = []

    def debug(self, msg: str) -> None:
        if "max-filesize" in msg:
            self.notices.append(msg.strip())
        log.debug(msg)

    def info(self, msg: str) -> None:
        log.debug(msg)

    def warning(self, msg: str) -> None:
        log.warning(msg)

    def error(self, msg: str) -> None:
        log.info(msg)  # the failure itself is raised and recorded by the caller


class _Guard:
    """yt-dlp progress hook + retry-sleep function enforcing the size cap and the deadline.

    yt-dlp calls progress hooks for every block it writes (with or without Content-Length)
    and the sleep function before every retry; an exception raised there ends the download.
    """

    def __init__(self, config: DownloadConfig, label: str) -> None:
        self._config, self._label = config, label
        self._started = time.monotonic()

    def elapsed(self) -> float:
        return time.monotonic() - self._started

    def check(self, downloaded: int = 0, wait_s: float = 0.0) -> None:
        cap = self._config.max_filesize_bytes
        if downloaded > cap:
            raise DownloadCapExceeded(
                f"{self._label}: stopped at {downloaded / MIB:.1f} MiB, over max_filesize_mb="
                f"{self._config.max_filesize_mb:g}; raise [download] max_filesize_mb if this "
                "video is really that large")
        if self.elapsed() + wait_s > self._config.deadline_s:
            raise DownloadCapExceeded(
                f"{self._label}: still not fetched after {self.elapsed():.0f} s, over "
                f"deadline_s={self._config.deadline_s:g}; raise [download] deadline_s for a "
                "slow source (the next build tries again)")

    def __call__(self, status: dict[str, Any]) -> None:
        self.check(int(status.get("downloaded_bytes") or 0))

    def sleep_before_retry(self, n: int) -> float:
        wait = self._config.backoff(n)
        self.check(wait_s=wait)
        return wait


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


def ydl_options(config: DownloadConfig, out_dir: Path | None, hooks: Sequence[Any] = (),
                guard: _Guard | None = None, logger: _QuietLogger | None = None
                ) -> dict[str, Any]:
    """The yt-dlp options of a download (also used to list channels when out_dir is None)."""
    sleep = guard.sleep_before_retry if guard is not None else config.backoff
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
        "retry_sleep_functions": {"http": sleep, "fragment": sleep, "extractor": sleep},
        "continuedl": True,  # resume .part files, also those of an earlier run
        "socket_timeout": config.socket_timeout_s,
        # Refused before the first byte when the server announces a larger file; the guard
        # hook stops one that grows past it without saying.
        "max_filesize": config.max_filesize_bytes,
        "noplaylist": True,
        "quiet": True,
        "no_warnings": False,
        "noprogress": True,
        "logger": logger or _QuietLogger(),
        "progress_hooks": ([guard] if guard is not None else []) + list(hooks),
        "overwrites": False,
        "restrictfilenames": True,
        "js_runtimes": {name: {} for name in config.js_runtimes},
    }
    if out_dir is not None:
        options["outtmpl"] = {"default": str(out_dir / f"{MEDIA_STEM}.%(ext)s")}
    return options


def _record_path(out_dir: Path) -> Path:
    return out_dir / RECORD_FILE


def existing_download(out_dir: Path, config: DownloadConfig) -> dict[str, Any] | None:
    """The record of a finished download whose file is still there and intact, else None."""
    record_path = _record_path(out_dir)
    if not record_path.is_file():
        return None
    try:
        record = json.loads(record_path.read_text())
        media = out_dir / record["media"]
    except (json.JSONDecodeError, KeyError, TypeError, UnicodeDecodeError):
        return None
    if not media.is_file() or media.stat().st_size != record.get("size_bytes"):
        return None
    if config.verify_hash and file_sha256(media) != record.get("sha256"):
        return None
    return record


def _remove_stale(out_dir: Path, partial_too: bool = False) -> None:
    """Drop finished files that failed validation; `.part` files stay (the download resumes)
    unless `partial_too` (a capped download: resuming it would only grow it again)."""
    if not out_dir.is_dir():
        return
    for path in out_dir.glob(f"{MEDIA_STEM}.*"):
        if (partial_too or path.suffix != ".part") and path.is_file():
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


def _clean(message: str) -> str:
    return message.removeprefix("ERROR: ").strip()


def fetch(url: str, out_dir: Path, config: DownloadConfig, label: str = "") -> dict[str, Any]:
    """Download one video with captions and info json into out_dir; the record of what came.

    Raises DownloadError (`permanent` set when retrying cannot help) after yt-dlp's retries.
    """
    import yt_dlp

    out_dir.mkdir(parents=True, exist_ok=True)
    bar = _ProgressBar(label or url, config.progress)
    guard, logger = _Guard(config, url), _QuietLogger()
    try:
        with yt_dlp.YoutubeDL(ydl_options(config, out_dir, [bar], guard, logger)) as ydl:
            info = ydl.extract_info(url, download=True)
            done = (info or {}).get("requested_downloads") or [{}]
            media = Path(done[0].get("filepath") or ydl.prepare_filename(info)) if info else None
    except DownloadCapExceeded:
        _remove_stale(out_dir, partial_too=True)
        raise
    except yt_dlp.utils.YoutubeDLError as exc:
        raise DownloadError(f"{url}: {_clean(str(exc))}", permanent=is_permanent(exc)) from None
    finally:
        bar.close()
    if logger.notices:  # yt-dlp refused a file announced as larger than max_filesize
        _remove_stale(out_dir, partial_too=True)
        raise DownloadCapExceeded(f"{url}: {_clean(logger.notices[-1])} (max_filesize_mb="
                                  f"{config.max_filesize_mb:g}; raise [download] "
                                  "max_filesize_mb if this video is really that large)")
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


def download_video(show: str, source: Source, settings: Settings, config: DownloadConfig,
                   attempts: int = 1) -> VideoRecord:
    """The `videos` record of one url/YouTube source: skipped when already here and intact.

    `attempts`: the how-manieth try of this source this is (recorded in the row).
    Raises DownloadError when the source cannot be fetched (the caller records or retries).
    """
    if source.video_id is None:
        raise DownloadError(f"{source.location}: a {source.kind} expands to videos first "
                            "(tasks.sources.listing.expand_source)")
    # An object-store root: this machine's copy of the folder (fetched when another machine
    # downloaded it), and what is downloaded here goes to the store (storage_schemas.files).
    out_dir = files.local(settings, layout.media_dir(settings, show, source.video_id))
    record = existing_download(out_dir, config)
    if record is None:
        _remove_stale(out_dir)
        log.info("downloading %s -> %s", source.location, out_dir)
        record = fetch(source.location, out_dir, config, label=source.video_id)
        files.publish(settings, out_dir)
    else:
        log.info("already downloaded: %s", source.video_id)
    try:
        return ok_row(show, source, source.video_id, out_dir / record["media"],
                      record["sha256"], out_dir / record["captions"]
                      if record.get("captions") else None,
                      out_dir / record["info"] if record.get("info") else None,
                      record.get("title"), attempts=attempts)
    except InputError as exc:  # downloaded, but not a video: fetching again will not help
        raise DownloadError(str(exc), permanent=True) from None
