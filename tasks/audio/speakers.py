"""Speaker-change segmentation: cut a video's audio at every change of speaker (paper IV-A).

silero-vad finds speech, resemblyzer embeds sliding windows of it at each window length (two by
default), spectral clustering splits each length's windows into two voices, the lengths' votes
are averaged (a long window that straddles a change of speaker, by the short windows' verdict,
keeps no vote), a two-state Viterbi pass smooths the labels in time, and each change of speaker
is cut in the deepest pause near it. The host is the cluster closest to the host's
enrollment embedding; windows close to neither voice are a third voice ("other") and their clips
are dropped with a reason. docs/design.md "Speaker change" has the measured study behind the
choices.
"""

from __future__ import annotations

import logging
import threading
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
from prefect import get_run_logger, task

from storage_schemas import io
from storage_schemas.core import ids
from storage_schemas.core.errors import ConfigError, InputError
from storage_schemas.core.settings import Settings
from tasks.core.caching import stage_cache

log = logging.getLogger(__name__)

SAMPLE_RATE = 16_000


@dataclass(frozen=True)
class SegmentationConfig:
    """How audio is cut into speaker turns (manifest `[segmentation]`)."""

    # silero-vad speech probability threshold; 0.5 is silero's own default.
    vad_threshold: float = 0.5
    # Embedding window lengths, scored together: a 1.6 s window (resemblyzer's training length)
    # tells voices apart best, a 1.0 s one places changes more precisely and still separates
    # sub-second turns ("Hello?"). On the real sample, two scales beat either alone
    # (tests/benchmarks/bench_speakers.py). The shortest length votes everywhere; a longer
    # window only where the shorter ones inside it agree on the voice (`pure_windows`).
    windows_s: tuple[float, ...] = (1.0, 1.6)
    # Window step.
    hop_s: float = 0.2
    # Resolution of the smoothed labels; windows' scores are overlap-added onto this grid.
    frame_s: float = 0.05
    # Cost of switching speaker in the Viterbi pass, in cosine-similarity margin x frames.
    switch_penalty: float = 0.2
    # A cut is moved to the quietest point within this distance of the label change.
    pause_search_s: float = 0.3
    # A voice (refined cluster centroid) at least this similar to the enrollment is the host's.
    # When both voices pass (a monologue) or neither does (host absent) the video has one voice.
    # Measured on the real sample and the Synth Show: the host's own voice 0.91-0.97, the other
    # speaker's 0.57-0.82; 0.86 sits in the middle of the gap.
    host_match: float = 0.86
    # Speech whose similarity to both voices is below this is a third voice ("other").
    other_threshold: float = 0.5
    # Clips shorter than this are kept in the table but dropped (too short to learn a gesture).
    min_clip_s: float = 1.0
    # Longer turns are split at their deepest pause so one clip never exceeds this.
    max_clip_s: float = 20.0
    # Windows clustered at most (an even subsample of longer videos; all are scored).
    max_cluster_windows: int = 2000
    # Threads for torch inside one task; parallelism comes from running videos side by side.
    torch_threads: int = 1

    def __post_init__(self) -> None:
        object.__setattr__(self, "windows_s", tuple(float(w) for w in self.windows_s))
        problems = []
        if not 0 < self.vad_threshold < 1:
            problems.append(f"vad_threshold={self.vad_threshold} must lie in (0, 1)")
        if not self.windows_s or not all(0.3 <= w <= 3.0 for w in self.windows_s):
            problems.append(f"windows_s={list(self.windows_s)}: one or more lengths in "
                            "[0.3, 3.0] seconds")
        if not 0 < self.hop_s <= min(self.windows_s or (0,)):
            problems.append(f"hop_s={self.hop_s} must lie in (0, shortest window]")
        if not 0 < self.frame_s <= self.hop_s:
            problems.append(f"frame_s={self.frame_s} must lie in (0, hop_s]")
        if self.switch_penalty < 0:
            problems.append(f"switch_penalty={self.switch_penalty} must be >= 0")
        if self.pause_search_s < 0:
            problems.append(f"pause_search_s={self.pause_search_s} must be >= 0")
        if not -1 <= self.host_match <= 1:
            problems.append(f"host_match={self.host_match} must lie in [-1, 1]")
        if not -1 <= self.other_threshold <= 1:
            problems.append(f"other_threshold={self.other_threshold} must lie in [-1, 1]")
        if self.min_clip_s < 0 or self.max_clip_s <= self.min_clip_s:
            problems.append(
                f"min_clip_s={self.min_clip_s}, max_clip_s={self.max_clip_s}: need "
                "0 <= min_clip_s < max_clip_s"
            )
        if self.max_cluster_windows < 10:
            problems.append(f"max_cluster_windows={self.max_cluster_windows} must be >= 10")
        if self.torch_threads < 1:
            problems.append(f"torch_threads={self.torch_threads} must be >= 1")
        if problems:
            raise ConfigError("segmentation config: " + "; ".join(problems))

    @classmethod
    def from_mapping(cls, values: dict[str, object], where: str) -> SegmentationConfig:
        """Build from a manifest table, strictly (tasks.core.config_fields): unknown keys and
        values of the wrong type are errors naming `where` and the field."""
        from tasks.core.config_fields import from_table

        return from_table(cls, values, where)


# --------------------------------------------------------------------------------------------
# External models behind small interfaces (docs/architecture.md, rule 9): real default, fakes in
# unit tests.


class VoiceActivityDetector(Protocol):
    frame_s: float

    def speech_probability(self, wav: np.ndarray) -> np.ndarray:
        """(T,) probability of speech for consecutive frames of `frame_s` seconds."""
        ...


class SpeakerEmbedder(Protocol):
    def embed_windows(self, wav: np.ndarray, spans: np.ndarray) -> np.ndarray:
        """(N, D) L2-normalised embeddings of wav[start:end] for spans (N, 2) in samples."""
        ...


class SileroVAD:
    """silero-vad (shipped inside the silero-vad wheel), run over the whole signal at once."""

    frame_s = 512 / SAMPLE_RATE  # silero's fixed chunk at 16 kHz

    def __init__(self) -> None:
        from silero_vad import load_silero_vad

        self._model = load_silero_vad()

    def speech_probability(self, wav: np.ndarray) -> np.ndarray:
        import torch

        self._model.reset_states()
        with torch.inference_mode():
            probs = self._model.audio_forward(torch.from_numpy(wav)[None], SAMPLE_RATE)
        return probs[0].numpy().astype(np.float32)


class ResemblyzerEmbedder:
    """resemblyzer's GE2E voice encoder (weights ship in the wheel) on batched windows.

    The mel spectrogram is computed once for the whole signal with torch (librosa's numba path
    costs seconds on first use) using resemblyzer's parameters: 25 ms Hann window, 10 ms step,
    40 mel bands of the power spectrum.
    """

    MEL_STEP = 160  # samples per mel frame (10 ms)

    def __init__(self) -> None:
        import librosa
        import torch
        from resemblyzer import VoiceEncoder
        from resemblyzer import hparams as hp

        self._encoder = VoiceEncoder("cpu", verbose=False)
        self._n_fft = int(SAMPLE_RATE * hp.mel_window_length / 1000)
        self._fbank = torch.from_numpy(
            librosa.filters.mel(sr=SAMPLE_RATE, n_fft=self._n_fft, n_mels=hp.mel_n_channels)
        ).float()
        self._window = torch.hann_window(self._n_fft)
        self._target_dbfs = hp.audio_norm_target_dBFS

    # Frames per STFT block: a long video's full complex spectrogram would need ~10 MB per
    # minute; blocks keep the peak small and give the same frames as one centred STFT.
    MEL_BLOCK_FRAMES = 6000

    def mel(self, wav: np.ndarray):
        import torch

        half = self._n_fft // 2
        padded = torch.from_numpy(np.pad(wav, (half, half)))  # = center=True, constant padding
        n_frames = len(wav) // self.MEL_STEP + 1
        blocks = []
        for first in range(0, n_frames, self.MEL_BLOCK_FRAMES):
            last = min(first + self.MEL_BLOCK_FRAMES, n_frames)
            chunk = padded[first * self.MEL_STEP:(last - 1) * self.MEL_STEP + self._n_fft]
            spec = torch.stft(chunk, self._n_fft, self.MEL_STEP, window=self._window,
                              center=False, return_complex=True)
            blocks.append((self._fbank @ spec.abs() ** 2).T)
        return torch.cat(blocks).contiguous()  # (frames, 40)

    def embed_windows(self, wav: np.ndarray, spans: np.ndarray) -> np.ndarray:
        import torch

        if len(spans) == 0:
            return np.zeros((0, 256), np.float32)
        # resemblyzer normalises every utterance to -30 dBFS; one gain for the whole signal,
        # measured on the windows to embed so silence does not inflate it.
        speech = np.concatenate([wav[s:e] for s, e in spans[:: max(1, len(spans) // 64)]])
        rms = float(np.sqrt(np.mean(speech.astype(np.float64) ** 2))) or 1e-9
        gain = 10 ** ((self._target_dbfs - 20 * np.log10(rms)) / 20)
        mel = self.mel((wav * gain).astype(np.float32))
        frames = np.clip(np.round(spans / self.MEL_STEP).astype(int), 0, len(mel))
        lengths = frames[:, 1] - frames[:, 0]
        out = np.zeros((len(spans), 256), np.float32)
        # An LSTM's output after k frames is the final state of the k-frame window with the
        # same start: a short window that starts where a long one does costs nothing extra.
        longest: dict[int, int] = {}
        for (start, _), length in zip(frames, lengths, strict=True):
            longest[start] = max(longest.get(start, 0), length)
        encoder = self._encoder
        with torch.inference_mode():
            for length in sorted(set(longest.values())):
                if length <= 0:
                    continue
                starts = [st for st, n in longest.items() if n == length]
                batch = torch.stack([mel[st:st + length] for st in starts])  # (B, T, 40)
                hidden, _ = encoder.lstm(batch)  # (B, T, 256): last layer's state per frame
                row = {st: k for k, st in enumerate(starts)}
                idx = [i for i, st in enumerate(frames[:, 0]) if st in row and lengths[i] > 0]
                states = hidden[[row[frames[i, 0]] for i in idx],
                                [int(lengths[i]) - 1 for i in idx]]  # (N, 256)
                raw = encoder.relu(encoder.linear(states))
                out[idx] = (raw / torch.norm(raw, dim=1, keepdim=True)).numpy()
        return out


# --------------------------------------------------------------------------------------------
# Pure steps


@dataclass(frozen=True)
class Turn:
    """One clip's worth of audio: who speaks from start_s to end_s, and how sure we are."""

    start_s: float
    end_s: float
    speaker: str  # host | guest | other
    confidence: float

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s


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


def cluster_two_voices(embeddings: np.ndarray, seed: int = 0) -> np.ndarray:
    """(N,) labels 0/1 by spectral clustering of the cosine affinity."""
    from sklearn.cluster import SpectralClustering

    n = len(embeddings)
    if n < 4:
        return np.zeros(n, dtype=int)
    affinity = np.clip(embeddings @ embeddings.T, 0.0, 1.0)
    # Keep each window's nearest neighbours only: the pruned graph separates voices better
    # than the dense one, where every window is fairly similar to every other.
    k = max(5, n // 5)
    nearest = np.argpartition(-affinity, k - 1, axis=1)[:, :k]
    mask = np.zeros_like(affinity, dtype=bool)
    np.put_along_axis(mask, nearest, True, axis=1)
    pruned = np.where(mask | mask.T, affinity, 0.0)
    model = SpectralClustering(n_clusters=2, affinity="precomputed", random_state=seed,
                               assign_labels="cluster_qr")
    with warnings.catch_warnings():
        # Two voices that never resemble each other give a graph in two pieces: that is the
        # easy case, not a problem, and sklearn's warning about it would only be noise.
        warnings.filterwarnings("ignore", message="Graph is not fully connected")
        return model.fit_predict(pruned)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-9)


def viterbi_two_states(score: np.ndarray, switch_penalty: float) -> np.ndarray:
    """(N,) 0/1 path maximising sum of +score (state 0) / -score (state 1) minus switch costs."""
    n = len(score)
    if n == 0:
        return np.zeros(0, dtype=int)
    gain = np.stack([score, -score], axis=1)  # (N, 2)
    total = gain[0].copy()
    back = np.zeros((n, 2), dtype=int)
    for t in range(1, n):
        stay, switch = total, total[::-1] - switch_penalty
        back[t] = np.where(stay >= switch, [0, 1], [1, 0])
        total = np.maximum(stay, switch) + gain[t]
    path = np.zeros(n, dtype=int)
    path[-1] = int(np.argmax(total))
    for t in range(n - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return path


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


@dataclass(frozen=True)
class WindowScores:
    """Per embedding window: host-minus-guest cosine margin and best similarity to a voice."""

    spans_s: np.ndarray  # (N, 2) seconds
    margin: np.ndarray  # (N,)
    best: np.ndarray  # (N,)


def score_windows(embeddings: np.ndarray, spans_s: np.ndarray, enrollment: np.ndarray,
                  config: SegmentationConfig) -> WindowScores:
    """Cluster windows into two voices, name the host's by the enrollment, score each window."""
    # The affinity matrix grows with the square of the windows: a long video clusters an even
    # subsample, and the refinement below then scores every window against the two voices.
    sample = np.unique(np.linspace(0, len(embeddings) - 1, config.max_cluster_windows)
                       .astype(int)) if len(embeddings) > config.max_cluster_windows else \
        np.arange(len(embeddings))
    labels = cluster_two_voices(embeddings[sample])
    centroids = [_unit(embeddings[sample][labels == k].mean(axis=0)) if np.any(labels == k)
                 else _unit(embeddings.mean(axis=0)) for k in (0, 1)]
    host = int(np.argmax([c @ enrollment for c in centroids]))
    host_c, guest_c = centroids[host], centroids[1 - host]
    # Two refinement passes: re-estimate both voices from the smoothed labels, so windows that
    # straddle a change (and were clustered by accident) stop pulling the centroids.
    for _ in range(2):
        path = viterbi_two_states(embeddings @ host_c - embeddings @ guest_c,
                                  config.switch_penalty)
        if np.all(path == path[0]):
            break
        host_c = _unit(embeddings[path == 0].mean(axis=0))
        guest_c = _unit(embeddings[path == 1].mean(axis=0))
    if (host_c @ enrollment >= config.host_match) == (guest_c @ enrollment >= config.host_match):
        # Both voices sound like the host (a monologue) or neither does (the host is silent):
        # two-way clustering has split one voice in two. Score the video as one voice.
        voice = _unit(embeddings.mean(axis=0))
        margin = np.full(len(embeddings), float(voice @ enrollment) - config.host_match)
        return WindowScores(spans_s, margin, embeddings @ voice)
    host_sim, guest_sim = embeddings @ host_c, embeddings @ guest_c
    return WindowScores(spans_s, host_sim - guest_sim, np.maximum(host_sim, guest_sim))


def overlap_add(scores: WindowScores, times: np.ndarray,
                voting: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T,) margin, best similarity and coverage at `times`, triangle-weighted over windows.

    Only `voting` windows (a boolean mask; all by default) contribute to the margin; every window
    contributes to the best similarity. Coverage is True where a voting window lies.
    """
    voting = np.ones(len(scores.margin), dtype=bool) if voting is None else voting
    num = np.zeros((2, len(times)))
    den = np.zeros((2, len(times)))
    for (a, b), margin, best, votes in zip(scores.spans_s, scores.margin, scores.best, voting,
                                           strict=True):
        lo, hi = np.searchsorted(times, [a, b])
        # A window says most about its middle: weight by a triangle, never quite zero.
        weight = np.maximum(1 - np.abs((times[lo:hi] - (a + b) / 2) / ((b - a) / 2)), 0.05)
        if votes:
            num[0, lo:hi] += weight * margin
            den[0, lo:hi] += weight
        num[1, lo:hi] += weight * best
        den[1, lo:hi] += weight
    safe = np.maximum(den, 1e-9)
    return num[0] / safe[0], np.where(den[1] > 0, num[1] / safe[1], 1.0), den[0] > 0


def pure_windows(spans_s: np.ndarray, fine: WindowScores) -> np.ndarray:
    """(N,) True for each window of `spans_s` that holds one voice by the finer scale's verdict.

    A window longer than a turn straddles the change and speaks for the longer side: a 1.6 s
    window over a 0.5 s "Hello?" and the other voice's reply says "the other voice". It is
    impure when the finer windows lying inside it disagree on who speaks (margins of both
    signs); it then keeps no vote, and the finer scale decides there.
    """
    pure = np.ones(len(spans_s), dtype=bool)
    order = np.argsort(fine.spans_s[:, 0], kind="stable")
    starts, ends, margins = fine.spans_s[order, 0], fine.spans_s[order, 1], fine.margin[order]
    for i, (a, b) in enumerate(spans_s):
        lo, hi = np.searchsorted(starts, [a - 1e-6, b + 1e-6])  # finer windows starting inside
        inside = margins[lo:hi][ends[lo:hi] <= b + 1e-6]
        pure[i] = not (len(inside) and inside.max() > 0 > inside.min())
    return pure


def frame_labels(times: np.ndarray, margin: np.ndarray, best: np.ndarray,
                 config: SegmentationConfig) -> np.ndarray:
    """(T,) host|guest|other per speech frame: Viterbi-smoothed margin, low similarity = other."""
    path = viterbi_two_states(margin, config.switch_penalty)
    names = np.where(path == 0, "host", "guest").astype(object)
    names[best < config.other_threshold] = "other"
    return names


def turns_from_frames(times: np.ndarray, names: np.ndarray, margin: np.ndarray,
                      prob: np.ndarray, vad_frame_s: float,
                      config: SegmentationConfig) -> list[Turn]:
    """Group labelled speech frames into turns; each change of speaker is cut in a pause."""
    if len(times) == 0:
        return []
    half = config.frame_s / 2
    runs: list[tuple[int, int]] = []  # [first, last] frame of each same-speaker run
    start = 0
    for i in range(1, len(names) + 1):
        if i == len(names) or names[i] != names[start]:
            runs.append((start, i - 1))
            start = i
    cuts = [float(times[0] - half)]
    for (_, last), (first, _) in zip(runs[:-1], runs[1:], strict=True):
        end_prev, start_next = times[last] + half, times[first] - half
        if start_next - end_prev >= config.pause_search_s:
            cut = (end_prev + start_next) / 2  # a real silence between the turns: cut inside
        else:
            mid = (end_prev + start_next) / 2
            cut = quietest_point(prob, vad_frame_s, mid - config.pause_search_s,
                                 mid + config.pause_search_s)
        cuts.append(max(cut, cuts[-1]))
    cuts.append(float(times[-1] + half))
    turns = []
    for k, (first, last) in enumerate(runs):
        name = str(names[first])
        if name == "other":
            confidence = 0.0
        else:
            sign = 1.0 if name == "host" else -1.0
            # Margins are ~0.1 for clear speech: tanh(10 x) maps that to ~0.88 agreement.
            agree = 0.5 + 0.5 * np.tanh(10.0 * sign * margin[first:last + 1])
            confidence = float(np.clip(agree.mean(), 0.0, 1.0))
        if cuts[k + 1] > cuts[k]:
            turns.append(Turn(cuts[k], cuts[k + 1], name, confidence))
    return _split_long(turns, prob, vad_frame_s, config.max_clip_s)


def _split_long(turns: Sequence[Turn], prob: np.ndarray, frame_s: float,
                max_clip_s: float) -> list[Turn]:
    out: list[Turn] = []
    pending = list(turns)
    while pending:
        turn = pending.pop(0)
        if turn.duration_s <= max_clip_s:
            out.append(turn)
            continue
        # Cut at the quietest point of the middle half so both parts shrink.
        quarter = turn.duration_s / 4
        cut = quietest_point(prob, frame_s, turn.start_s + quarter, turn.end_s - quarter)
        pending[:0] = [Turn(turn.start_s, cut, turn.speaker, turn.confidence),
                       Turn(cut, turn.end_s, turn.speaker, turn.confidence)]
    return out


@dataclass
class SpeakerModels:
    """The VAD and embedder, loaded once and shared by every video of a build."""

    vad: VoiceActivityDetector
    embedder: SpeakerEmbedder

    @classmethod
    def load(cls) -> SpeakerModels:
        return cls(vad=SileroVAD(), embedder=ResemblyzerEmbedder())


def _embed_scales(wav: np.ndarray, regions: np.ndarray, models: SpeakerModels,
                  config: SegmentationConfig) -> list[tuple[np.ndarray, np.ndarray]]:
    """(spans_s, embeddings) per window length, embedded in one call (shared LSTM prefixes)."""
    spans = [window_spans(regions, w, config.hop_s) for w in config.windows_s]
    every = np.concatenate(spans)
    embeddings = models.embedder.embed_windows(wav, np.round(every * SAMPLE_RATE).astype(int))
    bounds = np.cumsum([0] + [len(x) for x in spans])
    return [(x, embeddings[lo:hi]) for x, lo, hi in zip(spans, bounds[:-1], bounds[1:],
                                                         strict=True)]


def embed_enrollment(wav: np.ndarray, models: SpeakerModels,
                     config: SegmentationConfig) -> np.ndarray:
    """(D,) the host's voice: mean embedding of the speech windows of an enrollment sample."""
    prob = models.vad.speech_probability(wav)
    regions = speech_regions(prob, models.vad.frame_s, config.vad_threshold)
    if len(regions) == 0:
        raise InputError(
            "host enrollment audio contains no speech (silero-vad found none): give a span or "
            "file where the host is talking"
        )
    means = [e.mean(axis=0) for _, e in _embed_scales(wav, regions, models, config)]
    return _unit(np.mean([_unit(m) for m in means], axis=0))


def segment_audio(wav: np.ndarray, enrollment: np.ndarray, models: SpeakerModels,
                  config: SegmentationConfig) -> list[Turn]:
    """Speaker turns of a 16 kHz mono signal, host identified by `enrollment` (D,)."""
    import torch

    torch.set_num_threads(config.torch_threads)
    prob = models.vad.speech_probability(wav)
    regions = speech_regions(prob, models.vad.frame_s, config.vad_threshold)
    if len(regions) == 0:
        return []
    times = np.arange(regions[0, 0], regions[-1, 1], config.frame_s) + config.frame_s / 2
    in_speech = np.zeros(len(times), dtype=bool)
    for a, b in regions:
        in_speech |= (times >= a) & (times < b)
    times = times[in_speech]
    scales = [score_windows(embeddings, spans, _unit(enrollment), config)
              for spans, embeddings in _embed_scales(wav, regions, models, config)]
    # The finest scale votes everywhere; a longer one only through windows that hold one voice.
    fine = scales[int(np.argmin(config.windows_s))]
    total, votes, bests = np.zeros(len(times)), np.zeros(len(times)), []
    for scores in scales:
        voting = None if scores is fine else pure_windows(scores.spans_s, fine)
        margin, best, covered = overlap_add(scores, times, voting)
        total += np.where(covered, margin, 0.0)
        votes += covered
        bests.append(best)
    margin, best = total / np.maximum(votes, 1), np.mean(bests, axis=0)
    names = frame_labels(times, margin, best, config)
    return turns_from_frames(times, names, margin, prob, models.vad.frame_s, config)


# --------------------------------------------------------------------------------------------
# Clips and the stage

DROP_OTHER = "a third voice (neither host nor guest)"


def clip_id(video_id: str, index: int) -> str:
    return ids.clip_id(video_id, index)


def clip_rows(show: str, video_id: str, turns: Sequence[Turn],
              config: SegmentationConfig) -> list[dict[str, object]]:
    """Rows of the `clips` table; third voices and too-short turns are kept but dropped."""
    rows = []
    for index, turn in enumerate(turns):
        reason = None
        if turn.speaker == "other":
            reason = DROP_OTHER
        elif turn.duration_s < config.min_clip_s:
            reason = (f"shorter than min_clip_s ({turn.duration_s:.2f} s < "
                      f"{config.min_clip_s:.2f} s)")
        rows.append({
            "show": show, "video_id": video_id, "clip_id": clip_id(video_id, index),
            "clip_index": index, "start_s": turn.start_s, "end_s": turn.end_s,
            "speaker": turn.speaker, "confidence": turn.confidence, "source": "estimated",
            "kept": reason is None, "drop_reason": reason,
        })
    return rows


def write_clips(show: str, video_id: str, rows: Sequence[dict[str, object]] | object,
                settings: Settings) -> io.WriteResult:
    """The one writer of `clips`: replace one video's speaker turns (this stage owns the table).

    The Synth Show's ground-truth mode writes its known turns through here too.
    """
    return io.write_partition("clips", rows, settings, show=show, video_id=video_id)


_THREAD = threading.local()


def shared_models() -> SpeakerModels:
    """This thread's VAD and embedder (silero keeps state between calls: one per thread)."""
    if getattr(_THREAD, "models", None) is None:
        _THREAD.models = SpeakerModels.load()
    return _THREAD.models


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


def segment_video(show: str, video_id: str, samples: np.ndarray, enrollment_wav: np.ndarray,
                  models: SpeakerModels, config: SegmentationConfig) -> list[dict[str, object]]:
    """The `clips` rows of one video."""
    enrollment = embed_enrollment(enrollment_wav, models, config)
    turns = segment_audio(np.ascontiguousarray(samples, dtype=np.float32), enrollment, models,
                          config)
    return clip_rows(show, video_id, turns, config)


@task(name="segment_speakers", retries=1, retry_delay_seconds=[5],
      **stage_cache(files=("audio_path", "enrollment_path")))
def segment_speakers(show: str, video_id: str, audio_path: str, enrollment_path: str,
                     enrollment_span: tuple[float, float] | None,
                     config: SegmentationConfig, settings: Settings) -> io.WriteResult:
    """Stage: cut one video at every change of speaker -> its `clips` partition."""
    samples = np.load(audio_path, mmap_mode="r")
    rows = segment_video(show, video_id, samples, load_enrollment(enrollment_path,
                                                                  enrollment_span),
                         shared_models(), config)
    result = write_clips(show, video_id, rows, settings)
    kept = [r for r in rows if r["kept"]]
    get_run_logger().info("%s/%s: %d clips (%d host, %d guest kept; %d dropped)", show,
                          video_id, len(rows), sum(r["speaker"] == "host" for r in kept),
                          sum(r["speaker"] == "guest" for r in kept), len(rows) - len(kept))
    return result


# --------------------------------------------------------------------------------------------
# Scoring against a reference (RTTM or a generator's truth): used by tests and the benchmark.


@dataclass(frozen=True)
class ReferenceTurn:
    start_s: float
    end_s: float
    speaker: str


@dataclass(frozen=True)
class SegmentationScore:
    label_accuracy: float
    boundary_precision: float
    boundary_recall: float

    @property
    def boundary_f1(self) -> float:
        p, r = self.boundary_precision, self.boundary_recall
        return 2 * p * r / (p + r) if p + r else 0.0


def read_rttm(path: Path) -> list[ReferenceTurn]:
    """Turns of an RTTM file (SPEAKER lines: onset and duration in fields 4-5, name in 8)."""
    turns = []
    for n, line in enumerate(Path(path).read_text().splitlines(), start=1):
        fields = line.split()
        if not fields or fields[0] != "SPEAKER":
            continue
        try:
            start, duration = float(fields[3]), float(fields[4])
        except (IndexError, ValueError):
            raise InputError(f"{path}:{n}: not an RTTM SPEAKER line: {line!r}") from None
        turns.append(ReferenceTurn(start, start + duration, fields[7]))
    return sorted(turns, key=lambda t: t.start_s)


def reference_changes(reference: Sequence[ReferenceTurn]) -> list[float]:
    """Change-of-speaker times: between consecutive turns of different speakers.

    A turn lying wholly inside another speaker's turn is an interjection over the speaker, not a
    change of turn; where consecutive turns overlap or leave a gap, the change is the middle.
    """
    main = [t for t in reference
            if not any(o is not t and o.speaker != t.speaker and o.start_s <= t.start_s
                       and t.end_s <= o.end_s for o in reference)]
    changes = []
    for prev, nxt in zip(main[:-1], main[1:], strict=True):
        if prev.speaker != nxt.speaker:
            changes.append((prev.end_s + nxt.start_s) / 2)
    return changes


def score_segmentation(turns: Sequence[Turn], reference: Sequence[ReferenceTurn],
                       speaker_names: dict[str, str], tolerance_s: float = 0.5,
                       step_s: float = 0.01) -> SegmentationScore:
    """Frame label accuracy over single-speaker reference speech, and boundary P/R at ±tol.

    `speaker_names` maps reference names to host|guest. Frames in overlapped speech are not
    scored; a frame no turn covers counts as wrong. Boundaries match one-to-one, nearest first.
    """
    end = max([t.end_s for t in reference] + [t.end_s for t in turns] + [0.0])
    times = np.arange(0, end, step_s) + step_s / 2
    truth = np.full(len(times), "", dtype=object)
    count = np.zeros(len(times), dtype=int)
    for t in reference:
        inside = (times >= t.start_s) & (times < t.end_s)
        truth[inside] = speaker_names[t.speaker]
        count[inside] += 1
    guess = np.full(len(times), "none", dtype=object)
    for t in turns:
        guess[(times >= t.start_s) & (times < t.end_s)] = t.speaker
    scored = count == 1
    accuracy = float(np.mean(guess[scored] == truth[scored])) if scored.any() else 0.0

    predicted = [b.start_s for a, b in zip(turns[:-1], turns[1:], strict=True)
                 if a.speaker != b.speaker]
    expected = reference_changes(reference)
    pairs = sorted((abs(p - e), i, j) for i, p in enumerate(predicted)
                   for j, e in enumerate(expected) if abs(p - e) <= tolerance_s)
    used_p, used_e = set(), set()
    for _, i, j in pairs:
        if i not in used_p and j not in used_e:
            used_p.add(i)
            used_e.add(j)
    precision = len(used_p) / len(predicted) if predicted else 0.0
    recall = len(used_e) / len(expected) if expected else 1.0
    return SegmentationScore(accuracy, precision, recall)
