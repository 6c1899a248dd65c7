"""Caption files -> words with times (json3, YouTube VTT, plain VTT/SRT, the Synth Show's VTT).

Formats (paper IV-A gives no detail; YouTube's own formats):
- YouTube json3: `events[].segs[]` with `tOffsetMs` per word relative to the event's `tStartMs`
  (auto captions); events without offsets (uploaded captions) are spread over the event.
- YouTube-style WebVTT (auto captions): rolling two-line cues; the new line carries inline word
  times `word<00:00:01.234><c> next</c>`, the other line repeats the previous cue.
- plain WebVTT / SRT: cue-level times only; words are spread over the cue by length and marked
  `approximate`.
- the Synth Show's WebVTT: `<v Host>` / `<v Guest>` voice tags and inline word times.
"""

from __future__ import annotations

import html
import json
import re
from dataclasses import dataclass, replace
from pathlib import Path

from storage_schemas.core.errors import InputError
from storage_schemas.core.vocab import OTHER, SPEAKERS

FORMATS = ("json3", "vtt", "srt", "synth")

_TIMESTAMP = r"(?:(\d+):)?(\d{1,2}):(\d{2})[.,](\d{3})"
_CUE_TIMING = re.compile(rf"^\s*{_TIMESTAMP}\s*-->\s*{_TIMESTAMP}")
_INLINE_TIME = re.compile(rf"<{_TIMESTAMP}>")
_VOICE = re.compile(r"<v(?:\.[^ >]*)?\s+([^>]+)>")
_TAG = re.compile(r"</?[^>]+>")
# Non-speech annotations: [Music], [Applause], (laughs), and YouTube's ">>" speaker marks.
_ANNOTATION = re.compile(r"\[[^\]]*\]|\([^)]*\)|>>|♪")
_EDGE_PUNCT = re.compile(r"^[^\w']+|[^\w']+$")


@dataclass(frozen=True)
class CaptionWord:
    """One word: start/end seconds, the caption's token and its normalised form."""

    start_s: float
    end_s: float
    raw: str
    word: str
    approximate: bool = False
    speaker: str | None = None


def _seconds(h: str | None, m: str, s: str, ms: str) -> float:
    return int(h or 0) * 3600 + int(m) * 60 + int(s) + int(ms) / 1000


def normalize_token(token: str) -> str:
    """Lower case, entities decoded, edge punctuation removed ("Hello," -> "hello"); "" if none."""
    text = html.unescape(token).lower().replace("\u2019", "'")
    text = _EDGE_PUNCT.sub("", text)
    return text.strip("'")


def _tokens(text: str) -> list[str]:
    cleaned = _ANNOTATION.sub(" ", html.unescape(text))
    return [t for t in cleaned.split() if normalize_token(t)]


def spread_words(text: str, start_s: float, end_s: float,
                 speaker: str | None = None) -> list[CaptionWord]:
    """Words of a cue with cue-level times only: spread over the cue by character count."""
    tokens = _tokens(text)
    if not tokens or end_s <= start_s:
        return []
    weights = [len(t) + 1 for t in tokens]  # +1: the gap after each word
    total = sum(weights)
    words, t = [], start_s
    for token, weight in zip(tokens, weights, strict=True):
        step = (end_s - start_s) * weight / total
        words.append(CaptionWord(t, t + step, token, normalize_token(token), True, speaker))
        t += step
    return words


# ---------------------------------------------------------------------------------- json3


def parse_json3(text: str, where: str = "json3") -> list[CaptionWord]:
    """Words of a YouTube json3 caption track."""
    try:
        data = json.loads(text)
        events = data["events"]
    except (json.JSONDecodeError, KeyError, TypeError):
        raise InputError(f"{where}: not a YouTube json3 caption file (no `events` list)") from None
    # Events holding only a newline ("aAppend") carry no words and no timing information.
    timed = [e for e in events if "tStartMs" in e
             and any(s.get("utf8", "").strip() for s in e.get("segs") or [])]
    words: list[CaptionWord] = []
    for i, event in enumerate(timed):
        start = event["tStartMs"] / 1000
        duration = event.get("dDurationMs")
        end = start + duration / 1000 if duration is not None else (
            timed[i + 1]["tStartMs"] / 1000 if i + 1 < len(timed) else start + 2.0)
        segs = [s for s in event["segs"] if s.get("utf8", "").strip()]
        if not segs:
            continue  # an "aAppend" newline event
        if not any("tOffsetMs" in s for s in segs[1:]):
            words.extend(spread_words(" ".join(s["utf8"] for s in segs), start, end))
            continue
        starts = [start + s.get("tOffsetMs", 0) / 1000 for s in segs]
        # A word ends where the next begins; the event's last word at the next event or its end.
        next_start = timed[i + 1]["tStartMs"] / 1000 if i + 1 < len(timed) else end
        for k, seg in enumerate(segs):
            stop = starts[k + 1] if k + 1 < len(segs) else min(end, max(next_start, starts[k]))
            for token in _tokens(seg["utf8"]):
                words.append(CaptionWord(starts[k], max(stop, starts[k]), token,
                                         normalize_token(token)))
    return _ordered(words)


# ---------------------------------------------------------------------------- vtt and srt


@dataclass(frozen=True)
class _Cue:
    start_s: float
    end_s: float
    lines: tuple[str, ...]


def _cues(text: str, where: str) -> list[_Cue]:
    cues: list[_Cue] = []
    # A cue ends at an empty line; YouTube's cues contain lines holding one space, which do not
    # end the cue (WebVTT spec), so split on truly empty lines only.
    blocks = re.split(r"\n\n+", text.replace("\r\n", "\n").replace("\r", "\n"))
    for block in blocks:
        lines = block.split("\n")
        for k, line in enumerate(lines):
            match = _CUE_TIMING.match(line)
            if match:
                g = match.groups()
                cues.append(_Cue(_seconds(*g[:4]), _seconds(*g[4:]),
                                 tuple(x for x in lines[k + 1:] if x.strip())))
                break
    if not cues and text.strip():
        raise InputError(f"{where}: no caption cues found (expected 'HH:MM:SS.mmm --> ...' "
                         "timing lines)")
    return cues


def _timed_line(line: str, start_s: float, end_s: float,
                speaker: str | None) -> list[CaptionWord]:
    """A line with inline times: `first<00:00:01.000><c> second</c>` -> words with starts."""
    pieces = _INLINE_TIME.split(line)
    # split() yields text, then 4 groups per timestamp, then text, ...
    texts = pieces[0::5]
    times = [start_s] + [_seconds(*pieces[i:i + 4]) for i in range(1, len(pieces), 5)]
    words: list[CaptionWord] = []
    for k, chunk in enumerate(texts):
        tokens = _tokens(_TAG.sub("", chunk))
        chunk_end = times[k + 1] if k + 1 < len(times) else end_s
        if not tokens:
            continue
        if len(tokens) == 1:
            words.append(CaptionWord(times[k], max(chunk_end, times[k]), tokens[0],
                                     normalize_token(tokens[0]), False, speaker))
        else:  # several words between two times (rare): spread them inside the interval
            words.extend(replace(w, approximate=True) for w in
                         spread_words(" ".join(tokens), times[k], max(chunk_end, times[k]),
                                      speaker))
    return words


def _speaker_of(line: str) -> str | None:
    match = _VOICE.search(line)
    if match is None:
        return None
    name = match.group(1).strip().lower()
    # `<v Host>` / `<v Guest>` / `<v Guest2>` (a second guest), else a third voice
    return name if name in SPEAKERS else OTHER


def parse_vtt(text: str, where: str = "vtt") -> list[CaptionWord]:
    """Words of a WebVTT file: inline word times when present, else spread over each cue."""
    if not text.lstrip("\ufeff").startswith("WEBVTT"):
        raise InputError(f"{where}: not a WebVTT file (it must start with 'WEBVTT')")
    words: list[CaptionWord] = []
    previous: set[str] = set()
    for cue in _cues(text, where):
        plain_lines = {_TAG.sub("", line).strip() for line in cue.lines}
        speaker = None
        for line in cue.lines:
            speaker = _speaker_of(line) or speaker
            plain = _TAG.sub("", line).strip()
            if _INLINE_TIME.search(line):
                words.extend(_timed_line(_VOICE.sub("", line), cue.start_s, cue.end_s, speaker))
            elif plain in previous:
                continue  # YouTube's rolling captions repeat the previous cue's line
            else:
                words.extend(spread_words(plain, cue.start_s, cue.end_s, speaker))
        previous = plain_lines
    return _ordered(words)


def parse_srt(text: str, where: str = "srt") -> list[CaptionWord]:
    """Words of a SubRip file (cue-level times, spread and approximate)."""
    words: list[CaptionWord] = []
    for cue in _cues(text, where):
        words.extend(spread_words(_TAG.sub("", " ".join(cue.lines)), cue.start_s, cue.end_s))
    return _ordered(words)


def _ordered(words: list[CaptionWord]) -> list[CaptionWord]:
    return sorted((w for w in words if w.word), key=lambda w: (w.start_s, w.end_s))


def caption_format(path: Path) -> str:
    """json3 | vtt | srt from the file name, or synth for a VTT with voice tags."""
    suffix = path.suffix.lower()
    if suffix == ".json3":
        return "json3"
    if suffix == ".srt":
        return "srt"
    if suffix == ".vtt":
        return "synth" if _VOICE.search(path.read_text(errors="replace")) else "vtt"
    raise InputError(f"{path}: unknown caption format {suffix!r}; use .json3, .vtt or .srt")


def parse_captions(path: str | Path, fmt: str | None = None) -> list[CaptionWord]:
    """Words of a caption file in any supported format (guessed from the name when None)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: caption file not found; rerun download or remove "
                         "captions_path")
    fmt = fmt or caption_format(path)
    text = path.read_text(encoding="utf-8", errors="replace")
    if fmt == "json3":
        return parse_json3(text, str(path))
    if fmt in ("vtt", "synth"):
        return parse_vtt(text, str(path))
    if fmt == "srt":
        return parse_srt(text, str(path))
    raise InputError(f"{path}: caption format {fmt!r} is not one of {FORMATS}")


# ----------------------------------------------------------------------------- to clips
