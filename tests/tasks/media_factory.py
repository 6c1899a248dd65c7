"""Tiny media files for ingest tests, generated with PyAV (media is never committed)."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np


def make_mp4(path: Path, seconds: float = 2.0, audio: bool = True, size=(64, 48),
             fps: int = 25, tone_hz: float = 220.0, sample_rate: int = 16_000,
             wav: np.ndarray | None = None) -> Path:
    """An H.264 mp4 (moving gradient) with an AAC mono track: a tone, or `wav` at 16 kHz."""
    import av

    if wav is not None:
        seconds = len(wav) / sample_rate
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as out:
        video = out.add_stream("libx264", rate=fps)
        video.width, video.height = size
        video.pix_fmt = "yuv420p"
        astream = out.add_stream("aac", rate=sample_rate, layout="mono") if audio else None
        n_frames = int(round(seconds * fps))
        for i in range(n_frames):
            img = np.zeros((size[1], size[0], 3), np.uint8)
            img[..., 0] = (np.arange(size[0]) * 4 + i * 8) % 256
            img[..., 1] = 128
            frame = av.VideoFrame.from_ndarray(img, format="rgb24")
            frame.pts = i
            frame.time_base = Fraction(1, fps)
            for packet in video.encode(frame):
                out.mux(packet)
        for packet in video.encode():
            out.mux(packet)
        if astream is not None:
            if wav is None:
                t = np.arange(int(seconds * sample_rate)) / sample_rate
                wav = 0.3 * np.sin(2 * np.pi * tone_hz * t)
            samples = wav.astype(np.float32)
            chunk = 1024
            for start in range(0, len(samples), chunk):
                part = samples[start:start + chunk]
                frame = av.AudioFrame.from_ndarray(part[None, :], format="flt", layout="mono")
                frame.sample_rate = sample_rate
                frame.pts = start
                frame.time_base = Fraction(1, sample_rate)
                for packet in astream.encode(frame):
                    out.mux(packet)
            for packet in astream.encode():
                out.mux(packet)
    return path


def make_wav(path: Path, samples: np.ndarray, sample_rate: int = 16_000) -> Path:
    """A 16-bit PCM wav file."""
    import wave

    pcm = (np.clip(samples, -1, 1) * 32767).astype("<i2")
    with wave.open(str(path), "wb") as out:
        out.setnchannels(1)
        out.setsampwidth(2)
        out.setframerate(sample_rate)
        out.writeframes(pcm.tobytes())
    return path
