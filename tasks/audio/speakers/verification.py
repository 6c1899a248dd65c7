"""Is the voice nearest the enrollment the enrolled person at all? (paper IV-A: the host's clips)

`clustering.find_voices` names the host by a *margin*: the voice nearest the enrollment, by
`host_margin` over the next. An enrollment of someone absent (a stranger, a wrong file) is
often nearer one voice by that much, most of all a voice of the same sex, and that voice would
be taken for the host. The margin compares voices with each other; this test compares the
enrollment with the video's own evidence of what "the same person" and "another person" look
like, in the video's own noise and channel:

- *same person*: pieces of the chosen voice's own speech, each as long as the enrollment's
  speech and embedded as the enrollment is (the mean of its windows at every scale), against
  the voice's centroid without that piece;
- *another person*: pieces of every other voice of the video, the same length, against the
  chosen voice's centroid.

The enrollment itself is first laid in the video's own background (`enrollment.
in_the_videos_noise`): a clean enrollment against a noisy video scores low against every
voice, below the video's other person even when it is the host's. Its similarity to the
centroid is then placed on that scale,
`(s - another) / (same - another)`: about 1 for the enrolled person (less for a short or
differently recorded enrollment), about 0 or below for a stranger, who resembles the chosen
voice no more than the other people of the video do. Below `host_evidence` the host is not
found. Medians over the pieces keep one odd piece (a laugh, a cough) from deciding.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tasks.audio.speakers.clustering import unit


@dataclass(frozen=True)
class HostEvidence:
    """Where the enrollment lies between another person (0) and the chosen voice itself (1)."""

    relative: float  # (s - another) / (same - another)
    similarity: float  # the enrollment's cosine to the chosen voice's centroid
    same: float  # median cosine of the voice's own enrollment-length pieces
    another: float  # median cosine of the other voices' pieces to the chosen voice
    pieces: int  # the chosen voice's own pieces measured


def _pieces(spans: tuple[np.ndarray, ...], embeddings: tuple[np.ndarray, ...],
            rows: np.ndarray, per_piece: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """(coarse rows, embedding) of consecutive runs of `per_piece` coarse windows among
    `rows`, each starting a quarter of a piece after the last, each embedded as the
    enrollment is: the unit mean of the unit means of its windows at every scale (the coarse
    windows' time span picks the others)."""
    coarse_spans, coarse = spans[-1], embeddings[-1]
    out = []
    step = max(per_piece // 4, 1)
    for k in range(0, len(rows) - per_piece + 1, step):
        piece = rows[k:k + per_piece]
        lo, hi = coarse_spans[piece[0], 0], coarse_spans[piece[-1], 1]
        means = [unit(coarse[piece].mean(axis=0))]
        for s, e in zip(spans[:-1], embeddings[:-1], strict=True):
            inside = (s[:, 0] >= lo - 1e-6) & (s[:, 1] <= hi + 1e-6)
            if inside.any():
                means.append(unit(e[inside].mean(axis=0)))
        out.append((piece, unit(np.mean(means, axis=0))))
    return out


def host_evidence(scales: list[tuple[np.ndarray, np.ndarray]], path: np.ndarray, host: int,
                  enrollment: np.ndarray, enrollment_speech_s: float,
                  hop_s: float) -> HostEvidence | None:
    """The enrollment against voice `host` (index into the voices of `path`, the coarse
    windows' voices); `scales` as `embedders.embed_scales` gives them, shortest window first
    and the coarse (clustered) length last. None when the video holds too little speech of
    the chosen voice or of the others to measure it (then the margin alone decides)."""
    order = np.argsort([s[:, 1].mean() - s[:, 0].mean() if len(s) else 0 for s, _ in scales])
    spans = tuple(scales[i][0] for i in order)
    embeddings = tuple(scales[i][1] for i in order)
    coarse = embeddings[-1]
    per_piece = max(2, int(round(enrollment_speech_s / hop_s)))
    mine = np.flatnonzero(path == host)
    total = coarse[mine].sum(axis=0)
    same = [float(p @ unit(total - coarse[rows].sum(axis=0)))
            for rows, p in _pieces(spans, embeddings, mine, per_piece)]
    centroid = unit(total)
    another = [float(p @ centroid) for j in np.unique(path) if j != host
               for _, p in _pieces(spans, embeddings, np.flatnonzero(path == j), per_piece)]
    if len(same) < 2 or len(another) < 2:
        return None
    similarity = float(unit(enrollment) @ centroid)
    same_m, another_m = float(np.median(same)), float(np.median(another))
    relative = (similarity - another_m) / max(same_m - another_m, 1e-3)
    return HostEvidence(relative, similarity, same_m, another_m, len(same))
