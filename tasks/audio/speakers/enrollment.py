"""The host's voice from an enrollment sample (a file, a decoded video, or a span of one)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from storage_schemas.core.errors import InputError
from tasks.audio.speakers.clustering import unit
from tasks.audio.speakers.config import SAMPLE_RATE, SegmentationConfig
from tasks.audio.speakers.embedders import SpeakerModels, compute_threads, embed_scales
from tasks.audio.speakers.speech import speech_regions


def load_enrollment(path: str | Path, span: tuple[float, float] | None) -> np.ndarray:
    """16 kHz samples of the host's enrollment: an audio/video file or decoded .npy, or a span."""
    from tasks.audio.decode import decode_audio_file

    path = Path(path)
    if path.suffix == ".npy":
        if not path.is_file():
            raise InputError(f"host enrollment {path} does not exist; decode its video first")
        samples = np.load(path, mmap_mode="r")
        if span is not None:
            samples = samples[int(span[0] * SAMPLE_RATE):int(span[1] * SAMPLE_RATE)]
        wav = np.asarray(samples, dtype=np.float32)
    else:
        wav = decode_audio_file(path, start_s=span[0] if span else None,
                                end_s=span[1] if span else None).samples
    if len(wav) < SAMPLE_RATE:
        raise InputError(f"host enrollment {path} {span or ''} holds {len(wav) / SAMPLE_RATE:.2f}"
                         " s of audio; give at least 1 s (10-20 s of the host alone is best)")
    return wav


def embed_enrollment(wav: np.ndarray, models: SpeakerModels,
                     config: SegmentationConfig) -> np.ndarray:
    """(D,) the host's voice: mean embedding of the speech windows of an enrollment sample.

    Computed once per sample and setting for `models`: every video of a show is named from
    the same sample, and embedding it again for each video cost as much CPU per second of
    enrollment as a second of the video does (VAD and embeddings alike).
    """
    samples = np.ascontiguousarray(wav, dtype=np.float32)
    key = (hashlib.sha256(samples.tobytes()).hexdigest(), len(samples), config.embedder,
           config.vad_threshold,
           config.windows_s, config.hop_s)
    cached = models.enrollments.get(key)
    if cached is None:
        with compute_threads(config.torch_threads):
            cached = _embed_enrollment(samples, models, config)
        if len(models.enrollments) >= 8:  # a few shows' hosts at most in one process
            models.enrollments.pop(next(iter(models.enrollments)))
        models.enrollments[key] = cached
    return cached.copy()


def _embed_enrollment(wav: np.ndarray, models: SpeakerModels,
                      config: SegmentationConfig) -> np.ndarray:
    prob = models.vad.speech_probability(wav)
    regions = speech_regions(prob, models.vad.frame_s, config.vad_threshold)
    if len(regions) == 0:
        raise InputError(
            "host enrollment audio contains no speech (silero-vad found none): give a span or "
            "file where the host is talking"
        )
    means = [e.mean(axis=0) for _, e in embed_scales(wav, regions, models, config)]
    return unit(np.mean([unit(m) for m in means], axis=0))


def in_the_videos_noise(enrollment_wav: np.ndarray, wav: np.ndarray, prob: np.ndarray,
                        vad_frame_s: float, regions: np.ndarray, models: SpeakerModels,
                        config: SegmentationConfig) -> tuple[np.ndarray, float] | None:
    """(D,) the enrollment embedded as if recorded in the video's room, and its speech (s).

    The enrollment's speech is brought to the video's speech level and the video's own
    background (what the VAD calls silence: a crowd, noise, a music bed) is laid under it,
    so the enrollment and the video's pieces are compared in the same noise
    (`verification.host_evidence`). A clean enrollment against a noisy video otherwise
    looks like a stranger: at 10 dB babble the host's clean enrollment scores below the
    video's other voice (tests/benchmarks/bench_speakers_broadcast.py). None when the
    enrollment holds no speech.
    """
    samples = np.ascontiguousarray(enrollment_wav, dtype=np.float32)
    e_regions = speech_regions(models.vad.speech_probability(samples), models.vad.frame_s,
                               config.vad_threshold)
    if len(e_regions) == 0:
        return None
    speech_s = float(np.sum(e_regions[:, 1] - e_regions[:, 0]))

    def speech_power(x: np.ndarray, spans: np.ndarray) -> float:
        parts = [x[int(a * SAMPLE_RATE):int(b * SAMPLE_RATE)] for a, b in spans]
        joined = np.concatenate(parts) if parts else np.zeros(1, np.float32)
        return float(np.mean(joined.astype(np.float64) ** 2))

    gain = np.sqrt(speech_power(wav, regions) / max(speech_power(samples, e_regions), 1e-12))
    hop = max(int(round(vad_frame_s * SAMPLE_RATE)), 1)
    silence = max(config.vad_threshold - 0.15, 0.01)  # silero's own end-of-speech level
    quiet = np.repeat(prob < silence, hop)[:len(wav)]
    background = np.asarray(wav[:len(quiet)][quiet], dtype=np.float32)
    mixed = samples * np.float32(gain)
    if len(background) >= 2 * SAMPLE_RATE:  # else too little room sound to lay under it
        reps = int(np.ceil(len(samples) / len(background)))
        mixed = mixed + np.tile(background, reps)[:len(samples)]
    means = [e.mean(axis=0) for _, e in embed_scales(mixed, e_regions, models, config)]
    return unit(np.mean([unit(m) for m in means], axis=0)), speech_s
