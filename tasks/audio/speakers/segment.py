"""One signal's speaker turns: speech, embeddings, voices, smoothed labels, cuts (paper IV-A)."""

from __future__ import annotations

import numpy as np

from tasks.audio.speakers.clustering import (
    frame_labels,
    overlap_add,
    pure_windows,
    score_windows,
    unit,
)
from tasks.audio.speakers.config import SegmentationConfig
from tasks.audio.speakers.embedders import SpeakerModels, embed_scales
from tasks.audio.speakers.speech import speech_regions
from tasks.audio.speakers.turns import Turn, turns_from_frames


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
    scales = [score_windows(embeddings, spans, unit(enrollment), config)
              for spans, embeddings in embed_scales(wav, regions, models, config)]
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
