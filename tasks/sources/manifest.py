"""Show manifests (`infra/shows/<show>.toml`): which videos make a show, and who its host is.

A manifest is validated when loaded; every error names the file and the field and says what to
write instead. Paths in a manifest are relative to the manifest file. Example:

    [show]
    name = "ellen"                      # path-safe id: tables are partitioned by it
    title = "The Ellen DeGeneres Show"
    host = "Ellen DeGeneres"
    host_side = "left"                  # where the host sits on screen: left | right
    guests = 1                          # guests besides the host (1-4); more voices -> `other`

    [host_enrollment]                   # a sample of the host's voice, either
    file = "enrollment/ellen.wav"       #   an audio file, or
    # video = "dQw4w9WgXcQ"             #   a span of one of the show's videos
    # start_s = 12.0
    # end_s = 24.0

    [segmentation]                      # tasks.audio.speakers.SegmentationConfig fields
    min_clip_s = 1.0

    [filters]
    max_videos = 200
    date_after = "2015-01-01"

    [[sources]]
    channel = "https://www.youtube.com/@TheEllenShow"

    [[sources]]                         # episodes with two guests
    youtube = ["dQw4w9WgXcQ"]
    guests = 2                          # overrides [show] guests for this entry's videos

Source entries hold exactly one of: `youtube` (video ids), `url` (video/page urls), `playlist`,
`channel`, `files` (local paths or globs; captions beside them with the same stem are used) or
`synth` (options for the generated Synth Show), and optionally `guests`: how many guests this
entry's videos have (default: `[show] guests`; a `synth` entry's default is its own `guests`
option, the number of guests its episodes are generated with). `youtube`, `url` and `files`
take a string or a list of strings.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import glob
import hashlib
import logging
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, unquote, urlparse

from storage_schemas import layout, videos
from storage_schemas.core.errors import ConfigError, InvalidIdError
from storage_schemas.core.vocab import MAX_GUESTS
from tasks.audio.speakers import SegmentationConfig
from tasks.core.config_fields import toml_value, value_of
from tasks.sources.build_config import SECTIONS, BuildConfig
from tasks.sources.source import Source

log = logging.getLogger(__name__)

HOST_SIDES = ("left", "right")
SOURCE_KEYS = ("youtube", "url", "playlist", "channel", "files", "synth")
CAPTION_SUFFIXES = (".json3", ".vtt", ".srt")  # sidecar captions, in order of preference
MEDIA_SUFFIXES = (".mp4", ".mkv", ".webm", ".mov", ".avi", ".m4v")
_YOUTUBE_ID = re.compile(r"[A-Za-z0-9_-]{11}")
_YOUTUBE_HOSTS = ("youtube.com", "www.youtube.com", "m.youtube.com", "youtu.be",
                  "music.youtube.com")
_SLUG_BAD = re.compile(r"[^A-Za-z0-9._-]+")
_LANGUAGE_TAG = re.compile(r"[a-z]{2,3}(?:-[A-Za-z0-9]+)*")  # en, en-US, en-orig


@dataclass(frozen=True)
class HostEnrollment:
    """A sample of the host's voice: an audio file, a span of a show video, or the generator's."""

    file: Path | None = None
    video: str | None = None
    start_s: float | None = None
    end_s: float | None = None
    generated: bool = False  # the Synth Show generator writes the host's enrollment audio

    def __post_init__(self) -> None:
        forms = sum([self.file is not None, self.video is not None, self.generated])
        if forms != 1:
            raise ConfigError("give exactly one of `file`, `video` (with start_s/end_s) or "
                              "`generated = true`")
        if self.video is not None:
            if self.start_s is None or self.end_s is None:
                raise ConfigError("a `video` enrollment needs start_s and end_s (seconds), e.g. "
                              "start_s = 12.0, end_s = 22.0: a stretch where the host talks "
                              "alone")
            if not 0 <= self.start_s < self.end_s:
                raise ConfigError(f"start_s={self.start_s}, end_s={self.end_s}: need "
                                  "0 <= start_s < end_s, e.g. start_s = 12.0, end_s = 22.0")
        elif self.start_s is not None or self.end_s is not None:
            raise ConfigError("start_s/end_s only go with `video`: remove them, or give "
                              'video = "<id>" instead of the other form')


@dataclass(frozen=True)
class Filters:
    """Which videos of a channel/playlist/folder to take (newest first for channels)."""

    max_videos: int | None = None
    date_after: dt.date | None = None  # upload date, inclusive
    date_before: dt.date | None = None  # upload date, inclusive
    min_duration_s: float | None = None
    max_duration_s: float | None = None

    def __post_init__(self) -> None:
        if self.max_videos is not None and self.max_videos < 1:
            raise ConfigError(f"max_videos={self.max_videos} must be >= 1; write e.g. "
                              "max_videos = 20, or leave it out for every video")
        if self.date_after and self.date_before and self.date_after > self.date_before:
            raise ConfigError(f"date_after={self.date_after} is after "
                              f"date_before={self.date_before}")
        if (self.min_duration_s is not None and self.max_duration_s is not None
                and self.min_duration_s > self.max_duration_s):
            raise ConfigError(f"min_duration_s={self.min_duration_s} is more than "
                              f"max_duration_s={self.max_duration_s}; swap them")


@dataclass(frozen=True)
class ShowManifest:
    """A validated show manifest; `sources` are expanded (globs resolved, ids derived)."""

    path: Path
    name: str
    title: str
    host: str
    host_side: str
    enrollment: HostEnrollment
    filters: Filters
    sources: tuple[Source, ...]
    # Every stage setting: the manifest's stage sections over the defaults (build_config.py).
    config: BuildConfig = field(default_factory=BuildConfig)
    # Entries left out because an earlier one gives the same video (reported, not an error).
    duplicates: tuple[str, ...] = ()

    @property
    def segmentation(self) -> SegmentationConfig:
        return self.config.segmentation

    @classmethod
    def load(cls, path: str | Path, check_files: bool = True,
             overrides: Sequence[str] = ()) -> ShowManifest:
        """Read and validate a manifest; `overrides` are `--set section.field=value` strings
        applied over its stage settings. `check_files=False` skips checking that files it
        names exist on this machine (to inspect a manifest written for another one)."""
        path = Path(path).resolve()
        manifest = cls.from_dict(read_toml(path, "show manifest"), path, check_files)
        if not overrides:
            return manifest
        return dataclasses.replace(manifest, config=manifest.config.with_overrides(overrides))

    @classmethod
    def from_dict(cls, data: dict[str, Any], path: Path,
                  check_files: bool = True) -> ShowManifest:
        where = str(path)
        _only_keys(data, ("show", "host_enrollment", "filters", "sources", *SECTIONS), where)
        show = _table(data, "show", where, required=True)
        _only_keys(show, ("name", "title", "host", "host_side", "guests"), f"{where} [show]")
        name = _string(show, "name", f"{where} [show]")
        try:
            layout.validate_show_name(name, "show name")
        except InvalidIdError as exc:
            raise ConfigError(f"{where} [show] name: {exc}") from None
        host_side = _string(show, "host_side", f"{where} [show]")
        if host_side not in HOST_SIDES:
            raise ConfigError(f"{where} [show] host_side={host_side!r}: write one of "
                              f"{list(HOST_SIDES)} (the side of the screen the host sits on)")
        enrollment = _enrollment(_table(data, "host_enrollment", where, required=True),
                                 path.parent, f"{where} [host_enrollment]")
        segmentation_table = data.get("segmentation")
        if isinstance(segmentation_table, dict) and "guests" in segmentation_table:
            raise ConfigError(f"{where} [segmentation]: `guests` belongs to the [show] table "
                              "(`[show] guests = 2`), not to [segmentation]")
        config = BuildConfig.from_tables(data, where, base_dir=path.parent)
        guests = show.get("guests", 1)
        if not isinstance(guests, int) or isinstance(guests, bool) or \
                not 1 <= guests <= MAX_GUESTS:
            raise ConfigError(f"{where} [show] guests={guests!r}: the number of guests besides "
                              f"the host, a whole number from 1 to {MAX_GUESTS}")
        config = dataclasses.replace(
            config, segmentation=dataclasses.replace(config.segmentation, guests=guests))
        filters = _filters(_table(data, "filters", where), f"{where} [filters]")
        raw_sources = data.get("sources")
        if not isinstance(raw_sources, list) or not raw_sources:
            raise ConfigError(f"{where}: no [[sources]]; add at least one, e.g. "
                              '[[sources]] channel = "https://www.youtube.com/@..." or '
                              'files = "videos/*.mp4"')
        sources: list[Source] = []
        for i, entry in enumerate(raw_sources):
            sources.extend(_sources(entry, path.parent, f"{where} [[sources]] #{i + 1}"))
        sources, duplicates = _unique_sources(sources, where)
        _check_enrollment(enrollment, sources, f"{where} [host_enrollment]", check_files)
        title = _string(show, "title", f"{where} [show]") if "title" in show else name
        return cls(path=path, name=name, title=title,
                   host=_string(show, "host", f"{where} [show]"), host_side=host_side,
                   enrollment=enrollment, filters=filters, sources=tuple(sources),
                   config=config, duplicates=tuple(duplicates))

    def enrollment_file(self) -> Path:
        """The enrollment audio file, checked to exist (file form only)."""
        if self.enrollment.file is None:
            raise ConfigError(f"{self.path} [host_enrollment]: not a `file` enrollment")
        if not self.enrollment.file.is_file():
            raise ConfigError(
                f"{self.path} [host_enrollment] file: {self.enrollment.file} does not exist; "
                "record or cut ~10 s of the host talking alone and put it there"
            )
        return self.enrollment.file


def read_toml(path: Path, what: str) -> dict[str, Any]:
    """A TOML file's tables; every way it can be unreadable is a ConfigError naming the file."""
    hint = "manifests live in infra/shows/<show>.toml" if what == "show manifest" else \
        "give the path of a TOML file"
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{what} {path} does not exist; {hint}") from None
    except IsADirectoryError:
        raise ConfigError(f"{what} {path} is a folder, not a file; {hint}") from None
    except PermissionError:
        raise ConfigError(f"{what} {path} cannot be read (permission denied); make it "
                          "readable or copy it") from None
    except OSError as exc:
        raise ConfigError(f"{what} {path} cannot be read ({exc.strerror or exc})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{what} {path}: not a text file (byte {exc.start} is not UTF-8); "
                          "a manifest is UTF-8 TOML text") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{what} {path}: not valid TOML ({exc})") from None


def _check_enrollment(enrollment: HostEnrollment, sources: Sequence[Source], where: str,
                      check_files: bool = True) -> None:
    """What the enrollment refers to exists, checked before any download or decode."""
    if check_files and enrollment.file is not None and not enrollment.file.is_file():
        raise ConfigError(
            f"{where} file: {enrollment.file} does not exist (paths are relative to the "
            "manifest); record or cut ~10 s of the host talking alone and put it there")
    synth = [s for s in sources if s.kind == "synth"]
    if enrollment.generated:
        if not synth:
            raise ConfigError(f"{where} generated: `generated = true` takes the host's voice "
                              "from the Synth Show generator, but there is no `synth` source; "
                              "add [[sources]] synth = { episodes = 4 } or give `file` / "
                              "`video` instead")
        others = [s.location for s in sources if s.kind != "synth"]
        if others:
            raise ConfigError(f"{where} generated: only Synth Show episodes carry a generated "
                              f"host sample, and {others[:3]} are not; give `file` or `video` "
                              "for a show with other sources")
    if enrollment.video is not None and not any(s.is_collection for s in sources):
        # Every video id is known without any network call: the enrollment must be one of them.
        check_enrollment_video(enrollment, sources, where)


def check_enrollment_video(enrollment: HostEnrollment, sources: Sequence[Source],
                           where: str) -> None:
    """A `video` enrollment names one of the show's videos (once the video ids are known)."""
    ids = [s.video_id for s in sources if s.video_id is not None]
    if enrollment.video is not None and enrollment.video not in ids:
        shown = ", ".join(repr(i) for i in ids[:5]) + (", ..." if len(ids) > 5 else "")
        raise ConfigError(f"{where} video: {enrollment.video!r} is not one of the show's "
                          f"videos ({shown or 'none'}); write the id of one of them")


def _only_keys(table: dict[str, Any], allowed: tuple[str, ...], where: str) -> None:
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise ConfigError(f"{where}: unknown keys {unknown}; allowed: {list(allowed)}")


_TABLE_EXAMPLES = {
    "show": '[show] name = "myshow", host = "Host Name", host_side = "left"',
    "host_enrollment": '[host_enrollment] file = "host.wav" (~10 s of the host alone), or '
                       'video = "<id>" with start_s/end_s',
}


def _table(data: dict[str, Any], key: str, where: str, required: bool = False) -> dict[str, Any]:
    value = data.get(key)
    if value is None:
        if required:
            example = _TABLE_EXAMPLES.get(key, f"[{key}]")
            raise ConfigError(f"{where}: missing table [{key}]; add it, e.g. {example}")
        return {}
    if not isinstance(value, dict):
        raise ConfigError(f"{where}: `{key}` must be a table ([{key}]), not {type(value).__name__}")
    return value


_STRING_EXAMPLES = {"name": "myshow", "host": "Host Name", "host_side": "left",
                    "title": "My Show"}


def _string(table: dict[str, Any], key: str, where: str) -> str:
    value = table.get(key)
    if not isinstance(value, str) or not value.strip():
        got = "missing" if value is None else f"{value!r} is not text"
        raise ConfigError(f'{where} {key}: required, a non-empty string ({got}); write e.g. '
                          f'{key} = "{_STRING_EXAMPLES.get(key, "...")}"')
    return value.strip()


def _strings(value: Any, where: str) -> list[str]:
    items = [value] if isinstance(value, str) else value
    if not isinstance(items, list) or not items or not all(
            isinstance(v, str) and v.strip() for v in items):
        raise ConfigError(f"{where}: a non-empty string or list of strings, got {value!r}; "
                          'write e.g. files = "videos/*.mp4" or files = ["a.mp4", "b.mp4"]')
    return [v.strip() for v in items]


def _number(table: dict[str, Any], key: str, where: str) -> float | None:
    """A finite number of seconds, or None when absent (true/false, text, inf are refused)."""
    return value_of(float | None, table.get(key), f"{where} {key}")


def _enrollment(table: dict[str, Any], base: Path, where: str) -> HostEnrollment:
    _only_keys(table, ("file", "video", "start_s", "end_s", "generated"), where)
    file = table.get("file")
    if file is not None and not isinstance(file, str):
        raise ConfigError(f"{where} file: must be a path string relative to the manifest")
    video = table.get("video")
    if video is not None:
        if not isinstance(video, str):
            raise ConfigError(f"{where} video: must be a YouTube id/url or a local video's id")
        video = video_id_of(video) or video
        try:
            layout.validate_id(video, "video")
        except InvalidIdError as exc:
            raise ConfigError(f"{where} video: {exc}; write a YouTube id/url or the stem of "
                              "a local file") from None
    generated = table.get("generated", False)
    if not isinstance(generated, bool):
        raise ConfigError(f"{where} generated: must be true or false")
    try:
        return HostEnrollment(
            file=(base / file).resolve() if file is not None else None, video=video,
            start_s=_number(table, "start_s", where), end_s=_number(table, "end_s", where),
            generated=generated)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _date(table: dict[str, Any], key: str, where: str) -> dt.date | None:
    value = table.get(key)
    if value is None:
        return None
    if isinstance(value, dt.datetime):
        return value.date()
    if isinstance(value, dt.date):
        return value
    if isinstance(value, str):
        try:
            return dt.date.fromisoformat(value)
        except ValueError:
            pass
    raise ConfigError(f"{where} {key}={value!r}: write a date as YYYY-MM-DD")


def _filters(table: dict[str, Any], where: str) -> Filters:
    _only_keys(table, ("max_videos", "date_after", "date_before", "min_duration_s",
                       "max_duration_s"), where)
    max_videos = value_of(int | None, table.get("max_videos"), f"{where} max_videos")
    values = dict(date_after=_date(table, "date_after", where),
                  date_before=_date(table, "date_before", where),
                  min_duration_s=_number(table, "min_duration_s", where),
                  max_duration_s=_number(table, "max_duration_s", where))
    try:
        return Filters(max_videos=max_videos, **values)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def slug(text: str) -> str:
    """A path-safe id from free text (file stems, url paths)."""
    cleaned = _SLUG_BAD.sub("-", text).strip("-.")[:100]
    return cleaned or "video"


def video_id_of(value: str) -> str | None:
    """The YouTube id in an id or a watch/shorts/youtu.be url, else None."""
    if _YOUTUBE_ID.fullmatch(value):
        return value
    parsed = urlparse(value)
    if parsed.hostname not in _YOUTUBE_HOSTS:
        return None
    if parsed.hostname == "youtu.be":
        candidate = parsed.path.strip("/")
    elif parsed.path.startswith(("/shorts/", "/live/", "/embed/")):
        candidate = parsed.path.split("/")[2]
    else:
        candidate = (parse_qs(parsed.query).get("v") or [""])[0]
    return candidate if _YOUTUBE_ID.fullmatch(candidate) else None


def url_video_id(url: str) -> str:
    """A stable id for a non-YouTube url: its file stem plus a short hash of the whole url."""
    stem = Path(unquote(urlparse(url).path)).stem or urlparse(url).hostname or "video"
    return f"{slug(stem)[:80]}-{hashlib.sha1(url.encode()).hexdigest()[:8]}"


def sidecar_captions(media: Path) -> Path | None:
    """Captions beside a local video with the same stem, json3 first, then vtt, then srt.

    `show.vtt` or, as yt-dlp names them, with a language tag: `show.en.vtt`, `show.en-US.vtt`.
    """
    for suffix in CAPTION_SUFFIXES:
        exact = media.with_suffix(suffix)
        if exact.is_file():
            return exact
        tagged = sorted(p for p in media.parent.glob(f"{glob.escape(media.stem)}.*{suffix}")
                        if _LANGUAGE_TAG.fullmatch(p.name[len(media.stem) + 1:-len(suffix)]))
        if tagged:
            return tagged[0]
    return None


def _sources(entry: Any, base: Path, where: str) -> list[Source]:
    """The sources of one `[[sources]]` entry, each with the entry's `guests` (if it says)."""
    if not isinstance(entry, dict):
        raise ConfigError(f"{where}: each [[sources]] entry must be a table")
    kinds = [k for k in SOURCE_KEYS if k in entry]
    if len(kinds) != 1 or set(entry) - {*SOURCE_KEYS, "guests"}:
        raise ConfigError(f"{where}: give exactly one of {list(SOURCE_KEYS)} per entry, and "
                          f"optionally `guests` (found keys {sorted(entry)})")
    guests = _entry_guests(entry, where)
    kind = kinds[0]
    if kind == "synth":
        value = entry[kind]
        if not isinstance(value, dict):
            raise ConfigError(f"{where} synth: a table of Synth Show options, e.g. "
                              "synth = { n_episodes = 4, seed = 0 }")
        _check_synth_options(value, f"{where} synth")
        made = synth_options(value).get("guests")
        if guests is not None and made is not None and guests < made:
            raise ConfigError(
                f"{where}: guests = {guests} but synth guests = {made} (episodes with {made} "
                f"guests): write guests = {made}, or leave `guests` out (a synth source's "
                "videos are segmented with its own `guests`)")
        # A generated episode's guests are known: its own option says them.
        return [Source("synth", "synth", options=dict(value),
                       guests=guests if guests is not None else made)]
    return [dataclasses.replace(source, guests=guests)
            for source in _entry_sources(kind, entry[kind], base, where)]


def _entry_guests(entry: dict[str, Any], where: str) -> int | None:
    """A `[[sources]]` entry's `guests` (overrides `[show] guests` for its videos), or None."""
    if "guests" not in entry:
        return None
    guests = entry["guests"]
    if not isinstance(guests, int) or isinstance(guests, bool) or \
            not 1 <= guests <= MAX_GUESTS:
        raise ConfigError(f"{where} guests={guests!r}: the number of guests besides the host "
                          f"in this source's videos, a whole number from 1 to {MAX_GUESTS} "
                          "(leave it out for the show's `[show] guests`)")
    return guests


def _entry_sources(kind: str, value: Any, base: Path, where: str) -> list[Source]:
    """The sources an entry of `kind` (not `synth`) lists."""
    if kind == "youtube":
        out = []
        for item in _strings(value, f"{where} youtube"):
            vid = video_id_of(item)
            if vid is None:
                raise ConfigError(f"{where} youtube: {item!r} is not a YouTube video id (11 "
                                  "characters) or watch url; playlists and channels have their "
                                  "own keys")
            out.append(Source("youtube", f"https://www.youtube.com/watch?v={vid}", vid))
        return out
    if kind == "url":
        out = []
        for item in _strings(value, f"{where} url"):
            if urlparse(item).scheme not in ("http", "https"):
                raise ConfigError(f"{where} url: {item!r} is not an http(s) url; write e.g. "
                                  'url = "https://example.org/episode-1.mp4"')
            vid = video_id_of(item)
            out.append(Source("youtube", item, vid) if vid else
                       Source("url", item, url_video_id(item)))
        return out
    if kind in ("playlist", "channel"):
        (item,) = _strings(value, f"{where} {kind}")[:1]
        if urlparse(item).scheme not in ("http", "https"):
            raise ConfigError(f"{where} {kind}: {item!r} must be an http(s) url, e.g. "
                              "https://www.youtube.com/@TheEllenShow")
        return [Source(kind, item)]
    out = []
    for pattern in _strings(value, f"{where} files"):
        full = pattern if Path(pattern).is_absolute() else str(base / pattern)
        matches = sorted(Path(p).resolve() for p in glob.glob(full, recursive=True))
        media = [p for p in matches if p.is_file() and p.suffix.lower() in MEDIA_SUFFIXES]
        if not media:
            raise ConfigError(f"{where} files: {pattern!r} matches no video file "
                              f"({', '.join(MEDIA_SUFFIXES)}) under {base}")
        out.extend(Source("local", str(p), slug(p.stem), captions=sidecar_captions(p))
                   for p in media)
    return out


SYNTH_ALIASES = {"episodes": "n_episodes"}  # manifest spelling -> SynthShowConfig field


def synth_options(options: dict[str, Any]) -> dict[str, Any]:
    """A `synth` source's options under SynthShowConfig's field names."""
    return {SYNTH_ALIASES.get(k, k): v for k, v in options.items()}


def _check_synth_options(options: dict[str, Any], where: str) -> None:
    """The options make a SynthShowConfig (types strict, names known): checked at load, not
    after the flow has started."""
    from tasks.core.config_fields import from_table
    from tasks.sources.synth_show.config import SynthShowConfig

    named = synth_options(options)
    if "show" in named:
        raise ConfigError(f"{where} show: the show's name comes from [show] name; remove it")
    from_table(SynthShowConfig, named, where, base=SynthShowConfig(show="synth"))


def _unique_sources(sources: list[Source], where: str) -> tuple[list[Source], list[str]]:
    """Each video id once; the same video listed twice (the same file through two globs, an id
    also given as a url) is kept once and reported. Two different local files with one id
    (`a/ep1.mp4`, `b/ep1.mp4`) cannot both be written: that is an error."""
    seen: dict[str, Source] = {}
    out: list[Source] = []
    duplicates: list[str] = []
    for source in sources:
        if source.video_id is None:
            out.append(source)
            continue
        first = seen.get(source.video_id)
        if first is None:
            seen[source.video_id] = source
            out.append(source)
            continue
        if first.kind == "local" and source.kind == "local" and \
                first.location != source.location:
            raise ConfigError(
                f"{where} [[sources]]: two files give video id {source.video_id!r} "
                f"({first.location} and {source.location}); rename one of them (the id is "
                "the file name without its extension)")
        duplicates.append(f"video {source.video_id!r} is listed more than once "
                          f"({first.location}"
                          f"{'' if first.location == source.location else ', ' + source.location}"
                          "); it is fetched once")
    for message in duplicates:
        log.warning("%s: %s", where, message)
    return out, duplicates


def enrollment_input(manifest: ShowManifest, rows: Sequence[Mapping[str, object]],
                     generated: str | None = None) -> tuple[str, tuple[float, float] | None]:
    """(path, span) of the host's enrollment audio for `segment_speakers`.

    A `file` enrollment is that file; a `video` one is a span of that video's media (it must be
    one of the show's downloaded videos); a `generated` one is the generator's wav, `generated`.
    """
    enrollment = manifest.enrollment
    if enrollment.file is not None:
        return str(manifest.enrollment_file()), None
    if enrollment.video is not None:
        for row in rows:
            if row["video_id"] == enrollment.video and row["status"] == videos.OK:
                return str(row["media_path"]), (float(enrollment.start_s or 0),
                                                float(enrollment.end_s or 0))
        raise ConfigError(
            f"{manifest.path} [host_enrollment] video: {enrollment.video!r} is not among the "
            "show's downloaded videos (check its id, or the videos table for its failure)")
    if generated is None:
        raise ConfigError(f"{manifest.path} [host_enrollment] generated: the Synth Show "
                          "generator must run first and hand over its enrollment wav")
    return generated, None


def synth_manifest_text(name: str, title: str, *, episodes: int, seed: int,
                        min_duration_s: float, max_duration_s: float,
                        sections: str = "", header: str = "",
                        more_sources: Sequence[Mapping[str, Any]] = ()) -> str:
    """The manifest of a small generated Synth Show (the demo, benchmarks and tests use it):
    a generated host enrollment, clips of 1-20 s, `episodes` episodes of the given lengths.

    `sections` is more TOML put before `[[sources]]` (e.g. a `[train]` table); `header` a
    comment put first; each of `more_sources` is one more `[[sources]] synth = {...}` entry
    (SynthShowConfig options, e.g. `{"episodes": 1, "seed": 10, "split_screen": True}`),
    checked like any manifest's when the manifest is loaded."""
    low, high = float(min_duration_s), float(max_duration_s)
    lead = f"{header.rstrip()}\n" if header else ""
    extra = f"{sections.strip()}\n\n" if sections.strip() else ""
    more = "".join(
        "\n[[sources]]\nsynth = { "
        + ", ".join(f"{key} = {toml_value(value)}" for key, value in options.items()) + " }\n"
        for options in more_sources)
    return f"""{lead}[show]
name = "{name}"
title = "{title}"
host = "Synth Host"
host_side = "left"

[host_enrollment]
generated = true

[segmentation]
min_clip_s = 1.0
max_clip_s = 20.0

{extra}[[sources]]
synth = {{ episodes = {episodes}, seed = {seed}, min_duration_s = {low}, max_duration_s = {high} }}
{more}"""
