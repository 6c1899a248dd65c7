"""The avatar video's sound: the scene's words spoken by espeak-ng, each at its own time.

Each word is synthesised alone and placed at its start time (trimmed of silence, cut where the
next word starts), so the voice says every word exactly when the motion and the caption show it
(paper V: one 0.4 s step per word). The track is muxed into the mp4 as AAC beside the H.264
video, which is copied untouched.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from storage_schemas.core.errors import InputError
from tasks.audio.encode import mux_mono_aac
from tasks.audio.speech import speaker, trim_silence
from tasks.motion.avatar import Word

VOICE = "en-us+m3"  # espeak-ng voices that work through ctypes: docs/design.md


def speak_words(words: Sequence[Word], duration_s: float, voice: str = VOICE,
                rate_wpm: int = 190) -> tuple[np.ndarray, int]:
    """Mono float32 samples of `duration_s` with each word spoken from its start time."""
    engine = speaker()
    rate = engine.sample_rate
    track = np.zeros(int(round(duration_s * rate)), dtype=np.float32)
    for i, word in enumerate(words):
        text = word.text.encode("ascii", "ignore").decode()
        if not text.strip():
            continue
        spoken = trim_silence(engine.say(text, voice, rate_wpm)).samples
        start = int(word.start_s * rate)
        stop = len(track) if i + 1 == len(words) else int(words[i + 1].start_s * rate)
        piece = spoken[: max(0, min(stop, len(track)) - start)]
        track[start:start + len(piece)] += piece
    return np.clip(track, -1.0, 1.0), rate


def add_audio(video: Path, samples: np.ndarray, sample_rate: int) -> Path:
    """Rewrite `video` (an mp4) with `samples` as its AAC track; the video stream is copied."""
    import av

    if video.suffix.lower() != ".mp4":
        raise InputError(f"{video}: sound goes into an mp4 only (a GIF has no audio)")
    temp = video.with_name(f".tmp-{video.name}")
    with av.open(str(video)) as source, av.open(str(temp), mode="w", format="mp4") as out:
        in_video = source.streams.video[0]
        out_video = out.add_stream_from_template(in_video)
        sound = out.add_stream("aac", rate=sample_rate)
        sound.layout = "mono"
        for packet in source.demux(in_video):
            if packet.dts is None:
                continue
            packet.stream = out_video
            out.mux(packet)
        mux_mono_aac(out, sound, samples, sample_rate)
    temp.replace(video)
    return video
