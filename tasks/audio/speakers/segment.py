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

from tasks.audio.speakers.clustering import (
    Voices,
    find_voices,
    overlap_add,
    pure_windows,
    scale_centroids,
    unit,
    viterbi,
)
from tasks.audio.speakers.config import SegmentationConfig
from tasks.audio.speakers.embedders import SpeakerModels, embed_scales
from tasks.audio.speakers.speech import speech_regions
from tasks.audio.speakers.turns import Turn, turns_from_frames


@dataclass(frozen=True)
class Segmentation:
    """One signal's turns, its voices and the video-level verdicts."""

    turns: tuple[Turn, ...]
    voices: Voices | None  # None when there is no speech
    verdicts: tuple[str, ...]


def segment_signal(wav: np.ndarray, enrollment: np.ndarray, models: SpeakerModels,
                   config: SegmentationConfig, guests: int = 1) -> Segmentation:
    """Turns, voices and verdicts of a 16 kHz mono signal, host identified by `enrollment`."""
    import torch

    torch.set_num_threads(config.torch_threads)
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
    voices, _ = find_voices(scales[coarse][1], scales[coarse][0], unit(enrollment),
                                      guests, config)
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
    # Per frame: how far the chosen voice leads the next one. Margins are ~0.1 for clear
    # speech: tanh(10 x) maps that to ~0.88 agreement.
    rows = np.arange(len(path))
    if k > 1:
        others = frame_scores.copy()
        others[rows, path] = -np.inf
        lead = frame_scores[rows, path] - others.max(axis=1)
    else:  # one voice: how clearly it is (or is not) the host's
        lead = np.full(len(path), abs(voices.enrollment_similarity[0] - config.host_match))
    agreement = 0.5 + 0.5 * np.tanh(10.0 * lead)
    turns = turns_from_frames(times, names, agreement, prob, models.vad.frame_s, config)
    return Segmentation(tuple(turns), voices, voices.verdicts)


def segment_audio(wav: np.ndarray, enrollment: np.ndarray, models: SpeakerModels,
                  config: SegmentationConfig, guests: int = 1) -> list[Turn]:
    """Speaker turns of a 16 kHz mono signal, host identified by `enrollment` (D,)."""
    return list(segment_signal(wav, enrollment, models, config, guests).turns)
