"""Labelled frames grouped into turns, each change of speaker cut in a pause (paper IV-A)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tasks.audio.speakers.config import SegmentationConfig
from tasks.audio.speakers.speech import quietest_point


@dataclass(frozen=True)
class Turn:
    """One clip's worth of audio: who speaks from start_s to end_s, and how sure we are."""

    start_s: float
    end_s: float
    speaker: str  # host | guest | guest2 ... | other
    confidence: float

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s


def turns_from_frames(times: np.ndarray, names: np.ndarray, agreement: np.ndarray,
                      prob: np.ndarray, vad_frame_s: float,
                      config: SegmentationConfig) -> list[Turn]:
    """Group labelled speech frames into turns; each change of speaker is cut in a pause.

    `agreement` (T,) in [0, 1] is how sure each frame's label is; a turn's confidence is its
    mean (0 for `other`).
    """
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
            confidence = float(np.clip(agreement[first:last + 1].mean(), 0.0, 1.0))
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
