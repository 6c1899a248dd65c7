"""Scoring turns against a reference (an RTTM file or a generator's truth).

Used by the tests and the benchmarks (tests/benchmarks/bench_speakers*.py).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from storage_schemas.core.errors import InputError
from tasks.audio.speakers.turns import Turn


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
