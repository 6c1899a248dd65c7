"""Stage `transcribe`: words with timings (from captions, or ASR), each assigned to its clip."""

from __future__ import annotations

import bisect
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from prefect import get_run_logger, task

from storage_schemas import files, get_table, io
from storage_schemas.core.errors import InputError
from storage_schemas.core.settings import Settings
from tasks.audio.asr import AsrBackend, AsrConfig
from tasks.audio.captions import FORMATS, CaptionWord, caption_format, parse_captions
from tasks.audio.decode import Audio
from tasks.core.caching import stage_cache
from tasks.core.retries import transient_only

WORDS = get_table("words")


@dataclass(frozen=True)
class ClipSpan:
    clip_id: str
    start_s: float
    end_s: float
    speaker: str


def assign_words(words: Sequence[CaptionWord], clips: Sequence[ClipSpan], show: str,
                 video_id: str, source: str) -> list[dict[str, object]]:
    """Rows of the `words` table: each word in the clip holding its midpoint, indexed per clip.

    Words whose midpoint lies in no clip (silence, music, dropped speech) are left out.
    """
    ordered = sorted(clips, key=lambda c: c.start_s)
    starts = [c.start_s for c in ordered]
    counts: dict[str, int] = {}
    rows: list[dict[str, object]] = []
    for w in words:
        mid = (w.start_s + w.end_s) / 2
        k = bisect.bisect_right(starts, mid) - 1
        if k < 0 or mid >= ordered[k].end_s:
            continue
        clip = ordered[k]
        index = counts.get(clip.clip_id, 0)
        counts[clip.clip_id] = index + 1
        rows.append(WORDS.row(
            show=show, video_id=video_id, clip_id=clip.clip_id, word_index=index,
            word=w.word, raw=w.raw, start_s=max(w.start_s, 0.0),
            end_s=max(w.end_s, w.start_s, 0.0), speaker=clip.speaker, source=source,
            approximate=w.approximate,
        ))
    return rows


# ------------------------------------------------------------------------------ the stage


@dataclass(frozen=True)
class TranscribeResult:
    """What `transcribe` wrote for one video: its words, and where they came from.

    Which clips have words is not written anywhere else: the view `clip_status` derives
    `has_words` from `words` (storage_schemas/views.py).
    """

    words: io.WriteResult
    source: str | None  # json3 | vtt | srt | synth | asr, or None: no words for this video
    clips_with_words: int


def words_source(captions_format: str | None) -> str:
    """The `words.source` for a caption format (the Synth Show's VTT is 'synth')."""
    if captions_format not in FORMATS:
        raise InputError(f"caption format {captions_format!r} is not one of {FORMATS}")
    return str(captions_format)


def video_words(captions_path: str | None, captions_format: str | None, asr: AsrBackend | None,
                audio: Audio | None) -> tuple[list[CaptionWord], str | None]:
    """A video's words from its captions, else from ASR, else none (and the source used)."""
    if captions_path:
        fmt = captions_format or caption_format(Path(captions_path))
        return parse_captions(captions_path, fmt), words_source(fmt)
    if asr is not None and audio is not None:
        return asr.transcribe(np.asarray(audio.samples), audio.sample_rate), "asr"
    return [], None


def transcribe_video(show: str, video_id: str, settings: Settings, captions_path: str | None,
                     captions_format: str | None, asr: AsrBackend | None = None,
                     audio: Audio | None = None) -> TranscribeResult:
    """Write the video's `words` (clips stay as the speaker stage wrote them)."""
    clips = io.read("clips", settings, show=show, video_id=video_id)
    words, source = video_words(captions_path, captions_format, asr, audio)
    spans = [ClipSpan(c["clip_id"], c["start_s"], c["end_s"], c["speaker"])
             for c in clips.iter_rows(named=True)]
    rows = assign_words(words, spans, show, video_id, source or "asr")
    written = write_words(show, video_id, rows, settings)
    return TranscribeResult(written, source, len({r["clip_id"] for r in rows}))


def write_words(show: str, video_id: str, rows: Sequence[dict[str, object]] | object,
                settings: Settings) -> io.WriteResult:
    """The one writer of `words`: replace one video's words (this stage owns the table).

    The Synth Show's ground-truth mode writes its known words through here too.
    """
    return io.write_partition("words", rows, settings, show=show, video_id=video_id)


def remove_words(show: str, video_id: str, settings: Settings) -> int:
    """Remove a withdrawn video's words (one commit); rows removed."""
    return io.delete_where("words", settings, show=show, video_id=video_id)


@task(name="transcribe", retry_condition_fn=transient_only,
      retries=1, retry_delay_seconds=[5],
      **stage_cache(files=("captions_path", "audio_path")))
def transcribe(show: str, video_id: str, clips: io.WriteResult, captions_path: str | None,
               captions_format: str | None, settings: Settings,
               asr: AsrConfig | None = None, audio_path: str | None = None) -> TranscribeResult:
    """Stage: words with timings for one video's clips -> `words`.

    `clips` is segment_speakers' result: its sha256 keys the cache, so new clips re-run this.
    `asr` (with `audio_path`) transcribes videos without captions; None: captions only.
    """
    from tasks.audio.asr import load_backend

    backend = load_backend(asr) if asr is not None and captions_path is None else None
    # files.local: the copies on this machine of what other tasks wrote (object-store roots)
    captions_path = str(files.local(settings, captions_path)) if captions_path else None
    audio = (Audio(np.load(files.local(settings, audio_path), mmap_mode="r"))
             if backend and audio_path else None)
    result = transcribe_video(show, video_id, settings, captions_path, captions_format,
                              backend, audio)
    get_run_logger().info("%s/%s: %d words from %s in %d of %d clips", show, video_id,
                          result.words.rows, result.source or "nowhere (no captions, no ASR)",
                          result.clips_with_words, clips.rows)
    return result
