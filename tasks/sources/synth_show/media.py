"""Media files of an episode: H.264 + AAC mp4 (PyAV), WebVTT captions, the enrollment wav."""

from __future__ import annotations

import wave
from collections.abc import Iterable
from fractions import Fraction
from pathlib import Path

import av
import numpy as np

from storage_schemas.core.vocab import GUESTS, HOST
from tasks.audio.encode import mux_mono_aac
from tasks.sources.synth_show.grammar import Word


def write_mp4(
    path: Path, frames: Iterable[np.ndarray], audio: np.ndarray, sample_rate: int, fps: float,
    width: int, height: int, crf: int,
) -> None:
    """Encode RGB frames (H, W, 3 uint8) and mono float audio into an mp4 (H.264 + AAC).

    x264 runs single-threaded: its output then depends only on the frames (the same seed must
    give the same video), and the renderer already keeps both cores busy.
    """
    temp = path.with_name(f".tmp-{path.name}")
    with av.open(str(temp), mode="w", format="mp4") as container:
        video = container.add_stream("libx264", rate=Fraction(int(fps), 1))
        video.width, video.height, video.pix_fmt = width, height, "yuv420p"
        video.options = {"crf": str(crf), "preset": "veryfast", "threads": "1"}
        sound = container.add_stream("aac", rate=sample_rate)
        sound.layout = "mono"
        for rgb in frames:
            frame = av.VideoFrame.from_ndarray(rgb, format="rgb24")
            for packet in video.encode(frame):
                container.mux(packet)
        for packet in video.encode():
            container.mux(packet)
        mux_mono_aac(container, sound, audio, sample_rate)
    temp.replace(path)


def write_wav(path: Path, samples: np.ndarray, sample_rate: int) -> None:
    """16-bit PCM mono wav (the host enrollment sample)."""
    pcm = (np.clip(samples, -1.0, 1.0) * 32767.0).astype("<i2")
    temp = path.with_name(f".tmp-{path.name}")
    with wave.open(str(temp), "wb") as out:
        out.setnchannels(1)
        out.setsampwidth(2)
        out.setframerate(sample_rate)
        out.writeframes(pcm.tobytes())
    temp.replace(path)


def vtt_time(seconds: float) -> str:
    millis = int(round(seconds * 1000))
    h, rest = divmod(millis, 3_600_000)
    m, rest = divmod(rest, 60_000)
    s, ms = divmod(rest, 1000)
    return f"{h:02d}:{m:02d}:{s:02d}.{ms:03d}"


# `<v Host>`, `<v Guest>` and, with two guests, `<v Guest2>`
SPEAKER_LABELS = {role: role.capitalize() for role in (HOST, *GUESTS)}


def vtt_text(words: Iterable[Word]) -> str:
    """WebVTT with one cue per sentence: `<v Host>` voice spans and inline word times.

    Each word is `<start><c>word</c><end>`: the end stamp before the next word's start lets a
    reader take a word's true end (not the next word's start), so the words parsed back from
    the captions equal the ground truth's (tasks/audio/transcripts.py reads them so).
    """
    by_sentence: dict[int, list[Word]] = {}
    for word in words:
        by_sentence.setdefault(word.sentence_index, []).append(word)
    lines = ["WEBVTT", "Kind: captions", "Language: en", ""]
    for index in sorted(by_sentence):
        sentence = by_sentence[index]
        label = SPEAKER_LABELS[sentence[0].speaker]
        body = " ".join(f"<{vtt_time(w.start_s)}><c>{w.raw}</c><{vtt_time(w.end_s)}>"
                        for w in sentence)
        lines += [
            f"{vtt_time(sentence[0].start_s)} --> {vtt_time(sentence[-1].end_s)}",
            f"<v {label}>{body}</v>",
            "",
        ]
    return "\n".join(lines)
