"""One signal's speaker turns: speech, embeddings, voices, smoothed labels, cuts (paper IV-A).

silero-vad finds speech; the embedder embeds sliding windows of it at each window length; the
longest length's windows are clustered into as many voices as the audio holds
(`clustering.find_voices`) and named (host by the enrollment, guests by speech time, the rest
`other`); every length scores its windows against the voices, the lengths' scores are averaged
(a long window that straddles a change of speaker, by the finer windows' verdict, keeps no
vote), a Viterbi pass over the voices smooths the labels in time, and each change of speaker is
cut in the deepest pause near it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from storage_schemas.core.vocab import HOST, OTHER
from tasks.audio.speakers.clustering import (
    Voices,
    find_voices,
    overlap_add,
    pure_windows,
    scale_centroids,
    unit,
    viterbi,
    without_host,
)
from tasks.audio.speakers.config import SAMPLE_RATE, SegmentationConfig
from tasks.audio.speakers.embedders import SpeakerModels, compute_threads, embed_scales
from tasks.audio.speakers.enrollment import in_the_videos_noise
from tasks.audio.speakers.speech import loud_non_speech, speech_regions
from tasks.audio.speakers.turns import Turn, turns_from_frames
from tasks.audio.speakers.verification import HostEvidence, host_evidence


@dataclass(frozen=True)
class Segmentation:
    """One signal's turns, its voices and the video-level verdicts."""

    turns: tuple[Turn, ...]
    voices: Voices | None  # None when there is no speech
    verdicts: tuple[str, ...]
    # The enrollment against the voice it named (None: not measured: no enrollment audio,
    # one voice, or too little speech).
    evidence: HostEvidence | None = None


def segment_signal(wav: np.ndarray, enrollment: np.ndarray, models: SpeakerModels,
                   config: SegmentationConfig, guests: int = 1,
                   enrollment_wav: np.ndarray | None = None) -> Segmentation:
    """Turns, voices and verdicts of a 16 kHz mono signal, host identified by `enrollment`.

    With the enrollment's audio (`enrollment_wav`, 16 kHz) the voice it names is also
    verified against the video's own evidence (`host_evidence`); without it, the margin
    alone names the host.
    """
    with compute_threads(config.torch_threads):
        return _segment_signal(wav, enrollment, models, config, guests, enrollment_wav)


def _segment_signal(wav: np.ndarray, enrollment: np.ndarray, models: SpeakerModels,
                    config: SegmentationConfig, guests: int,
                    enrollment_wav: np.ndarray | None = None) -> Segmentation:
    prob = models.vad.speech_probability(wav)
    regions = speech_regions(prob, models.vad.frame_s, config.vad_threshold)
    if len(regions) == 0:
        return Segmentation((), None, ())
    times = np.arange(regions[0, 0], regions[-1, 1], config.frame_s) + config.frame_s / 2
    in_speech = np.zeros(len(times), dtype=bool)
    for a, b in regions:
        in_speech |= (times >= a) & (times < b)
    times = times[in_speech]
    scales = embed_scales(wav, regions, models, config)
    coarse = int(np.argmax(config.windows_s))
    voices, coarse_path = find_voices(scales[coarse][1], scales[coarse][0], unit(enrollment),
                                      guests, config)
    evidence = None
    if enrollment_wav is not None and config.host_evidence is not None and HOST in voices.roles:
        matched = in_the_videos_noise(enrollment_wav, wav, prob, models.vad.frame_s, regions,
                                      models, config)
        if matched is not None:
            evidence = host_evidence(scales, coarse_path, voices.roles.index(HOST), matched[0],
                                     matched[1], config.hop_s)
        if evidence is not None and evidence.relative < config.host_evidence:
            voices = without_host(voices, guests)
    k = len(voices.roles)
    scores = []
    for index, (_, embeddings) in enumerate(scales):
        centroids = voices.centroids if index == coarse else scale_centroids(
            embeddings, voices.centroids, config.switch_penalty, config.max_cluster_windows)
        scores.append(embeddings @ centroids.T)
    # The finest scale votes everywhere; a longer one only through windows that hold one voice.
    fine = int(np.argmin(config.windows_s))
    fine_labels = np.argmax(scores[fine], axis=1)
    total, votes = np.zeros((len(times), k)), np.zeros(len(times))
    for index, (spans, _) in enumerate(scales):
        voting = None if index == fine else pure_windows(spans, scales[fine][0], fine_labels)
        added, covered = overlap_add(spans, scores[index], times, voting)
        total += np.where(covered[:, None], added, 0.0)
        votes += covered
    frame_scores = total / np.maximum(votes, 1)[:, None]
    # Scores are cosines: a switch costs `switch_penalty` of margin x frames (x 2 as two states
    # +-margin did before).
    path = viterbi(2 * frame_scores, config.switch_penalty)
    roles = np.array(voices.roles, dtype=object)
    names = roles[path]
    chosen = frame_scores[np.arange(len(path)), path]
    names[unlike_its_voice(times, chosen, path, config)] = OTHER
    # Per frame: how far the chosen voice leads the next one. Margins are ~0.1 for clear
    # speech: tanh(10 x) maps that to ~0.88 agreement.
    rows = np.arange(len(path))
    if k > 1:
        others = frame_scores.copy()
        others[rows, path] = -np.inf
        lead = frame_scores[rows, path] - others.max(axis=1)
    else:  # one voice: how clearly it is (or is not) the host's
        gate = config.one_voice_host_match
        lead = np.full(len(path), abs(voices.enrollment_similarity[0] - gate))
    agreement = 0.5 + 0.5 * np.tanh(10.0 * lead)
    sounds = loud_non_speech(wav, prob, models.vad.frame_s, config.vad_threshold,
                             SAMPLE_RATE, config.min_sound_s) if config.min_sound_s > 0 else None
    turns = turns_from_frames(times, names, agreement, prob, models.vad.frame_s, config,
                              sounds)
    return Segmentation(tuple(turns), voices, voices.verdicts, evidence)


def unlike_its_voice(times: np.ndarray, chosen: np.ndarray, path: np.ndarray,
                     config: SegmentationConfig) -> np.ndarray:
    """(T,) True where the speech is unlike the voice it was given, for `min_unknown_s` or more.

    Laughter, applause, music and a third voice too close to a main voice to get a cluster of
    its own all pass the VAD, and all score far below how the voice's own frames score. The
    rule is relative to each voice: below its median by `unknown_z` robust deviations (MAD).
    A shorter dip (a breath, a cough, the edge of a turn) stays with its voice.
    """
    unknown = np.zeros(len(path), dtype=bool)
    if config.unknown_z <= 0:
        return unknown
    for j in np.unique(path):
        mine = path == j
        median = float(np.median(chosen[mine]))
        spread = 1.4826 * float(np.median(np.abs(chosen[mine] - median)))
        unknown |= mine & (chosen < median - config.unknown_z * max(spread, 0.01))
    out = np.zeros_like(unknown)
    idx = np.flatnonzero(unknown)
    if len(idx) == 0:
        return out
    breaks = np.flatnonzero((np.diff(idx) > 1) | (np.diff(times[idx]) > 2 * config.frame_s))
    for run in np.split(idx, breaks + 1):
        if times[run[-1]] - times[run[0]] + config.frame_s >= config.min_unknown_s:
            out[run] = True
    return out


def segment_audio(wav: np.ndarray, enrollment: np.ndarray, models: SpeakerModels,
                  config: SegmentationConfig, guests: int = 1) -> list[Turn]:
    """Speaker turns of a 16 kHz mono signal, host identified by `enrollment` (D,)."""
    return list(segment_signal(wav, enrollment, models, config, guests).turns)
