"""Labelled frames grouped into turns, each change of speaker cut in a pause (paper IV-A)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from storage_schemas.core.vocab import OTHER
from tasks.audio.speakers.config import SegmentationConfig
from tasks.audio.speakers.speech import quietest_point

OVERLAP = "overlap"
NON_SPEECH = "non-speech"


@dataclass(frozen=True)
class Turn:
    """One clip's worth of audio: who speaks from start_s to end_s, and how sure we are."""

    start_s: float
    end_s: float
    speaker: str  # host | guest | guest2 ... | other
    confidence: float
    # Why this stretch is not to be learnt from: `OVERLAP` (two people speak at once at a
    # change of speaker; `speaker` is whose turn it is) or `NON_SPEECH` (loud sound that is
    # not speech inside a turn or between two: laughter, applause, music; `speaker` is
    # other); None for an ordinary turn.
    reason: str | None = None

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s


def turns_from_frames(times: np.ndarray, names: np.ndarray, agreement: np.ndarray,
                      prob: np.ndarray, vad_frame_s: float, config: SegmentationConfig,
                      sounds: np.ndarray | None = None) -> list[Turn]:
    """Group labelled speech frames into turns; each change of speaker is cut in a pause.

    `agreement` (T,) in [0, 1] is how sure each frame's label is; a turn's confidence is its
    mean (0 for `other`). `sounds` (S, 2): spans of loud non-speech (`loud_non_speech`), cut
    out of the turns as turns of their own (`NON_SPEECH`).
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
    paused = [True]  # per cut: is there a pause at it (silence between the two voices)?
    silence = max(config.vad_threshold - 0.15, 0.01)  # silero's own end-of-speech level
    for (_, last), (first, _) in zip(runs[:-1], runs[1:], strict=True):
        end_prev, start_next = times[last] + half, times[first] - half
        if start_next - end_prev >= config.pause_search_s:
            cut = (end_prev + start_next) / 2  # a real silence between the turns: cut inside
            paused.append(True)
        else:
            mid = (end_prev + start_next) / 2
            cut = quietest_point(prob, vad_frame_s, mid - config.pause_search_s,
                                 mid + config.pause_search_s)
            lo = max(int(np.floor((mid - config.pause_search_s) / vad_frame_s)), 0)
            hi = min(int(np.ceil((mid + config.pause_search_s) / vad_frame_s)), len(prob))
            paused.append(hi <= lo or float(prob[lo:hi].min()) < silence)
        cuts.append(max(cut, cuts[-1]))
    cuts.append(float(times[-1] + half))
    turns = []
    for k, (first, last) in enumerate(runs):
        name = str(names[first])
        if name == OTHER:
            confidence = 0.0
        else:
            confidence = float(np.clip(agreement[first:last + 1].mean(), 0.0, 1.0))
        if cuts[k + 1] > cuts[k]:
            turns.append(Turn(cuts[k], cuts[k + 1], name, confidence))
        else:
            paused[k + 1] = True  # no turn here: no change of speaker to guard
    overlapped = {round(cuts[k], 6) for k in range(1, len(runs)) if not paused[k]}
    turns = _guard_overlaps(turns, overlapped, config.overlap_guard_s)
    if sounds is not None and len(sounds):
        turns = _sound_onsets_to_sounds(_carve_sounds(turns, sounds), config.min_unknown_s)
    return _split_long(turns, prob, vad_frame_s, config.max_clip_s)


def _carve_sounds(turns: list[Turn], sounds: np.ndarray) -> list[Turn]:
    """Cut each span of loud non-speech out of the turns it falls in; it becomes a turn of
    speaker `other` with reason `NON_SPEECH` (the spans hold no speech frame, so no one's
    speech is lost)."""
    out: list[Turn] = []
    for turn in turns:
        pieces = [turn]
        for a, b in sounds:
            nxt = []
            for p in pieces:
                lo, hi = max(a, p.start_s), min(b, p.end_s)
                if hi <= lo or p.reason == NON_SPEECH:
                    nxt.append(p)
                    continue
                if lo > p.start_s:
                    nxt.append(Turn(p.start_s, lo, p.speaker, p.confidence, p.reason))
                nxt.append(Turn(lo, hi, "other", 0.0, NON_SPEECH))
                if p.end_s > hi:
                    nxt.append(Turn(hi, p.end_s, p.speaker, p.confidence, p.reason))
            pieces = nxt
        out.extend(pieces)
    merged: list[Turn] = []
    for t in out:  # a sound that spans a cut is one turn, not two
        if merged and t.reason == NON_SPEECH and merged[-1].reason == NON_SPEECH \
                and abs(merged[-1].end_s - t.start_s) < 1e-9:
            merged[-1] = Turn(merged[-1].start_s, t.end_s, "other", 0.0, NON_SPEECH)
        else:
            merged.append(t)
    return merged


def _sound_onsets_to_sounds(turns: list[Turn], max_s: float) -> list[Turn]:
    """A short stretch between a change of speaker and a loud sound, given to the speaker on
    the sound's other side, is the sound's own edge: it joins the sound's `NON_SPEECH` turn.

    silero-vad calls the onset of laughter or applause (and its tail) speech; those frames
    are nearer one voice than the other only by chance, and the voice after the sound takes
    them: the change of speaker then sits at the sound's edge instead of across it, and a
    clip of the sound's onset is kept. Shorter than `max_s` only (`min_unknown_s`: what is too
    short to be judged `other` by its voice); a stretch of a third speaker, or of the speaker
    on its own side, stays.
    """
    out = list(turns)
    k = 1
    while k < len(out) - 1:
        sliver = out[k]
        if sliver.reason is None and sliver.speaker != OTHER and sliver.duration_s < max_s:
            before, after = out[k - 1], out[k + 1]
            for sound, away, across in ((after, before, k + 2), (before, after, k - 2)):
                if (sound.reason == NON_SPEECH and away.reason is None
                        and away.speaker != sliver.speaker and 0 <= across < len(out)
                        and out[across].speaker == sliver.speaker):
                    lo, hi = min(sound.start_s, sliver.start_s), max(sound.end_s, sliver.end_s)
                    j = k + 1 if sound is after else k - 1
                    out[min(j, k):max(j, k) + 1] = [Turn(lo, hi, OTHER, 0.0, NON_SPEECH)]
                    k = max(min(j, k), 1) - 1
                    break
        k += 1
    return out


def _guard_overlaps(turns: list[Turn], cuts: set[float], guard_s: float) -> list[Turn]:
    """At each change of speaker between two people with no pause at it (`cuts`), `guard_s`
    either side of the cut becomes a turn of its own with reason `OVERLAP`.

    Without a pause, both voices are likely to be heard around the change (a reply that
    starts before the question ends, cross-talk); a kept clip must hold one person's speech.
    A turn keeps at least half of itself on each guarded side.
    """
    if guard_s <= 0 or not cuts:
        return turns
    out: list[Turn] = []
    for k, turn in enumerate(turns):
        head = tail = 0.0
        if k > 0 and round(turn.start_s, 6) in cuts and OTHER not in (
                turn.speaker, turns[k - 1].speaker):
            head = min(guard_s, turn.duration_s / 2)
        if k + 1 < len(turns) and round(turn.end_s, 6) in cuts and OTHER not in (
                turn.speaker, turns[k + 1].speaker):
            tail = min(guard_s, turn.duration_s / 2)
        if head:
            out.append(Turn(turn.start_s, turn.start_s + head, turn.speaker, turn.confidence,
                            OVERLAP))
        out.append(Turn(turn.start_s + head, turn.end_s - tail, turn.speaker, turn.confidence))
        if tail:
            out.append(Turn(turn.end_s - tail, turn.end_s, turn.speaker, turn.confidence,
                            OVERLAP))
    return [t for t in out if t.end_s > t.start_s]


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
        pending[:0] = [Turn(turn.start_s, cut, turn.speaker, turn.confidence, turn.reason),
                       Turn(cut, turn.end_s, turn.speaker, turn.confidence, turn.reason)]
    return out
