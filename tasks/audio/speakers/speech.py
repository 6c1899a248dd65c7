"""Where there is speech: VAD regions, the windows embedded inside them, and pauses."""

from __future__ import annotations

import numpy as np


def speech_regions(prob: np.ndarray, frame_s: float, threshold: float,
                   min_speech_s: float = 0.2, min_silence_s: float = 0.1) -> np.ndarray:
    """(R, 2) [start, end) speech regions in seconds, with silero's hysteresis (thr - 0.15)."""
    low = max(threshold - 0.15, 0.01)
    active = False
    regions: list[list[float]] = []
    for i, p in enumerate(prob):
        if not active and p >= threshold:
            active = True
            regions.append([i * frame_s, len(prob) * frame_s])
        elif active and p < low:
            active = False
            regions[-1][1] = i * frame_s
    merged: list[list[float]] = []
    for start, end in regions:
        if merged and start - merged[-1][1] < min_silence_s:
            merged[-1][1] = end
        else:
            merged.append([start, end])
    kept = [r for r in merged if r[1] - r[0] >= min_speech_s]
    return np.array(kept, dtype=np.float64).reshape(-1, 2)


def window_spans(regions: np.ndarray, window_s: float, hop_s: float) -> np.ndarray:
    """(N, 2) embedding windows in seconds, inside speech regions (a short region = one window)."""
    spans = []
    for start, end in regions:
        if end - start <= window_s:
            spans.append((start, end))
            continue
        n = int(np.floor((end - start - window_s) / hop_s)) + 1
        for k in range(n):
            spans.append((start + k * hop_s, start + k * hop_s + window_s))
        if spans[-1][1] < end - hop_s / 2:  # cover the region's tail
            spans.append((end - window_s, end))
    return np.array(spans, dtype=np.float64).reshape(-1, 2)


def quietest_point(prob: np.ndarray, frame_s: float, lo_s: float, hi_s: float) -> float:
    """The centre of the longest run of the lowest speech probability in [lo_s, hi_s]."""
    lo = max(int(np.floor(lo_s / frame_s)), 0)
    hi = min(int(np.ceil(hi_s / frame_s)), len(prob))
    if hi <= lo:
        return (lo_s + hi_s) / 2
    segment = prob[lo:hi]
    quiet = segment <= segment.min() + 0.05
    best_start, best_len, run_start = 0, 0, None
    for i, q in enumerate([*quiet, False]):
        if q and run_start is None:
            run_start = i
        elif not q and run_start is not None:
            if i - run_start > best_len:
                best_start, best_len = run_start, i - run_start
            run_start = None
    return (lo + best_start + best_len / 2) * frame_s


def loud_non_speech(wav: np.ndarray, prob: np.ndarray, frame_s: float, threshold: float,
                    sample_rate: int, min_s: float = 0.5, above_floor_db: float = 10.0,
                    below_speech_db: float = 25.0) -> np.ndarray:
    """(S, 2) [start, end) seconds of loud sound that is not speech: laughter, applause, music.

    A VAD frame below `threshold` is a non-speech frame; it is *sound* (not silence, not the
    steady background of the room) when its energy is `above_floor_db` over the median of
    every non-speech frame (the floor: silence, a murmur or a music bed) and at most
    `below_speech_db` under the median speech frame. Runs of sound of `min_s` or more count
    (a speech tail just outside a VAD region is shorter), grown through the neighbouring
    non-speech frames 3 dB or more over the floor (the sound's swell and fade).
    """
    hop = int(round(frame_s * sample_rate))
    n = min(len(prob), len(wav) // hop)
    if n == 0:
        return np.zeros((0, 2))
    frames = np.asarray(wav[: n * hop], dtype=np.float64).reshape(n, hop)
    energy = 10 * np.log10(np.mean(frames ** 2, axis=1) + 1e-12)
    speech = prob[:n] >= threshold
    if speech.all() or not speech.any():
        return np.zeros((0, 2))
    floor = float(np.median(energy[~speech]))
    level = float(np.median(energy[speech]))
    loud = ~speech & (energy > floor + above_floor_db) & (energy > level - below_speech_db)
    # A sound's swell and fade are quieter than its body: from each loud run, the span grows
    # through the non-speech frames still 3 dB over the floor.
    audible = ~speech & (energy > floor + 3.0)
    spans: list[tuple[float, float]] = []
    start = None
    for i, flag in enumerate([*loud, False]):
        if flag and start is None:
            start = i
        elif not flag and start is not None:
            if (i - start) * frame_s >= min_s:
                lo, hi = start, i
                while lo > 0 and audible[lo - 1]:
                    lo -= 1
                while hi < n and audible[hi]:
                    hi += 1
                if spans and lo * frame_s <= spans[-1][1]:
                    spans[-1] = (spans[-1][0], hi * frame_s)
                else:
                    spans.append((lo * frame_s, hi * frame_s))
            start = None
    return np.array(spans, dtype=np.float64).reshape(-1, 2)
