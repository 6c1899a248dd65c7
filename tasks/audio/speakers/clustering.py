"""Who speaks: windows clustered into voices, the host named by the enrollment, labels smoothed.

(paper IV-A; docs/design.md "Speaker change".)
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from tasks.audio.speakers.config import SegmentationConfig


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


def unit(v: np.ndarray) -> np.ndarray:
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
    centroids = [unit(embeddings[sample][labels == k].mean(axis=0)) if np.any(labels == k)
                 else unit(embeddings.mean(axis=0)) for k in (0, 1)]
    host = int(np.argmax([c @ enrollment for c in centroids]))
    host_c, guest_c = centroids[host], centroids[1 - host]
    # Two refinement passes: re-estimate both voices from the smoothed labels, so windows that
    # straddle a change (and were clustered by accident) stop pulling the centroids.
    for _ in range(2):
        path = viterbi_two_states(embeddings @ host_c - embeddings @ guest_c,
                                  config.switch_penalty)
        if np.all(path == path[0]):
            break
        host_c = unit(embeddings[path == 0].mean(axis=0))
        guest_c = unit(embeddings[path == 1].mean(axis=0))
    if (host_c @ enrollment >= config.host_match) == (guest_c @ enrollment >= config.host_match):
        # Both voices sound like the host (a monologue) or neither does (the host is silent):
        # two-way clustering has split one voice in two. Score the video as one voice.
        voice = unit(embeddings.mean(axis=0))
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
