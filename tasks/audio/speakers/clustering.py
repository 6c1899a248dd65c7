"""Who speaks: the voices of a video found by clustering, the host named, labels smoothed in time.

Decisions rest on relative evidence only (paper IV-A; docs/design.md "Speaker change"):

- **How many voices** is read off the clustering itself: the normalised maximum eigengap of a
  pruned window-affinity graph (Park et al., "Auto-Tuning Spectral Clustering for Speaker
  Diarization Using Normalized Maximum Eigengap", 2019), never from how far a voice lies from
  the enrollment. Noise and a different microphone make every window of a video look alike
  (absolute similarities rise or fall together), but each window's nearest neighbours stay
  windows of its own voice, which is what the pruned graph keeps.
- **The host** is the voice closest to the enrollment, by a margin over the next voice
  (`host_margin`); the host's voice is then estimated from the video's own windows (the
  enrollment only names it), so the channel and the noise of the video are in the model.
- Voices beyond the host and the manifest's `guests` are third voices (`other`).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from storage_schemas.core.vocab import (
    GUEST,
    GUESTS,
    HOST,
    HOST_NOT_FOUND,
    MORE_VOICES,
    ONE_VOICE,
    OTHER,
)
from tasks.audio.speakers.config import SegmentationConfig


def unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-9)


def unit_rows(m: np.ndarray) -> np.ndarray:
    return m / np.maximum(np.linalg.norm(m, axis=1, keepdims=True), 1e-9)


def _pruned(affinity: np.ndarray, p: int) -> np.ndarray:
    """Each row's p nearest neighbours (1) and nothing else, symmetrised."""
    nearest = np.argpartition(-affinity, p - 1, axis=1)[:, :p]
    mask = np.zeros_like(affinity)
    np.put_along_axis(mask, nearest, 1.0, axis=1)
    return (mask + mask.T) / 2


def count_voices(embeddings: np.ndarray, max_voices: int) -> tuple[int, np.ndarray, float]:
    """(number of voices, the pruned affinity it was read from, eigengap ratio).

    NME-SC: for each pruning p (neighbours kept per window), the Laplacian's largest gap among
    its smallest `max_voices + 1` eigenvalues gives a count; the p with the smallest ratio of
    p to that gap (the sharpest separation for the least pruning) wins.
    """
    from scipy.linalg import eigh

    n = len(embeddings)
    affinity = embeddings @ embeddings.T
    if n < 8:
        return 1, np.ones((n, n)), 0.0
    best: tuple[float, int, np.ndarray] | None = None
    for p in sorted({max(2, int(round(n * f))) for f in np.linspace(0.02, 0.25, 10)}):
        if p >= n:
            continue
        graph = _pruned(affinity, p)
        laplacian = np.diag(graph.sum(axis=1)) - graph
        k = min(max_voices, n - 2)
        values = eigh(laplacian, eigvals_only=True, subset_by_index=[0, k])
        gaps = np.diff(values)
        # Normalised by the degree: the eigenvalues of a binarised graph scale with p.
        gap = float(gaps.max()) / p
        ratio = (p / n) / max(gap, 1e-9)
        if best is None or ratio < best[0]:
            best = (ratio, int(np.argmax(gaps)) + 1, graph)
    assert best is not None
    return best[1], best[2], best[0]


def cluster_voices(embeddings: np.ndarray, max_voices: int, seed: int = 0) -> np.ndarray:
    """(N,) voice labels 0..K-1, K estimated from the windows (`count_voices`)."""
    from sklearn.cluster import SpectralClustering

    n_voices, graph, _ = count_voices(embeddings, max_voices)
    if n_voices == 1:
        return np.zeros(len(embeddings), dtype=int)
    model = SpectralClustering(n_clusters=n_voices, affinity="precomputed", random_state=seed,
                               assign_labels="cluster_qr")
    with warnings.catch_warnings():
        # Voices that never resemble each other give a graph in pieces: the easy case.
        warnings.filterwarnings("ignore", message="Graph is not fully connected")
        return model.fit_predict(graph)


def viterbi(scores: np.ndarray, switch_penalty: float) -> np.ndarray:
    """(N,) state path maximising sum of scores[t, state] minus `switch_penalty` per switch."""
    n, k = scores.shape
    if n == 0:
        return np.zeros(0, dtype=int)
    total = scores[0].copy()
    back = np.zeros((n, k), dtype=int)
    cost = switch_penalty * (1 - np.eye(k))
    for t in range(1, n):
        candidates = total[:, None] - cost  # (from, to)
        back[t] = np.argmax(candidates, axis=0)
        total = candidates[back[t], np.arange(k)] + scores[t]
    path = np.zeros(n, dtype=int)
    path[-1] = int(np.argmax(total))
    for t in range(n - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return path


def viterbi_two_states(score: np.ndarray, switch_penalty: float) -> np.ndarray:
    """(N,) 0/1 path maximising sum of +score (state 0) / -score (state 1) minus switch costs."""
    return viterbi(np.stack([score, -score], axis=1), switch_penalty)


@dataclass(frozen=True)
class Voices:
    """The voices of one video, as centroids of its coarse windows, and their roles."""

    centroids: np.ndarray  # (K, D) unit vectors, at the scale they were clustered on
    roles: tuple[str, ...]  # host | guest | guest2 ... | other, per voice
    seconds: tuple[float, ...]  # speech per voice, by the clustered windows
    enrollment_similarity: tuple[float, ...]
    verdicts: tuple[str, ...]  # the video-level verdicts (may be empty)


def guest_role(index: int) -> str:
    """The role of the index-th guest (0-based, by speech time): guest, guest2, guest3..."""
    return GUESTS[min(index, len(GUESTS) - 1)]


def find_voices(embeddings: np.ndarray, spans_s: np.ndarray, enrollment: np.ndarray,
                guests: int, config: SegmentationConfig) -> tuple[Voices, np.ndarray]:
    """Cluster the windows into voices and name them; (voices, (N,) voice per window)."""
    n = len(embeddings)
    sample = np.unique(np.linspace(0, n - 1, config.max_cluster_windows).astype(int)) \
        if n > config.max_cluster_windows else np.arange(n)
    max_voices = 1 + guests + config.extra_voices
    labels = cluster_voices(embeddings[sample], max_voices)
    k = int(labels.max()) + 1 if len(labels) else 1
    centroids = np.stack([unit(embeddings[sample][labels == j].mean(axis=0)) for j in range(k)])
    # Re-estimate every voice from the smoothed labels of all windows: windows that straddle a
    # change (clustered by accident) stop pulling the centroids.
    path = np.zeros(n, dtype=int)
    for _ in range(2):
        path = viterbi(2 * embeddings @ centroids.T, config.switch_penalty)
        used = [j for j in range(len(centroids)) if np.any(path == j)]
        centroids = np.stack([unit(embeddings[path == j].mean(axis=0)) for j in used])
    path = viterbi(2 * embeddings @ centroids.T, config.switch_penalty)
    durations = _seconds(spans_s, path, len(centroids))
    # A voice with too little speech to be a person (a laugh, a cough, a backchannel split
    # off) joins the voice it is closest to.
    while len(centroids) > 1 and min(durations) < config.min_voice_s:
        small = int(np.argmin(durations))
        sims = centroids @ centroids[small]
        sims[small] = -np.inf
        path = np.where(path == small, int(np.argmax(sims)), path)
        keep = [j for j in range(len(centroids)) if j != small]
        remap = {old: new for new, old in enumerate(keep)}
        path = np.array([remap[j] for j in path], dtype=int)
        centroids = np.stack([unit(embeddings[path == j].mean(axis=0)) for j in range(len(keep))])
        durations = _seconds(spans_s, path, len(centroids))
    return _name(centroids, durations, enrollment, guests, config), path


def _seconds(spans_s: np.ndarray, path: np.ndarray, k: int) -> list[float]:
    """Speech per voice: each window counts up to where the next one starts (no overlap)."""
    length = spans_s[:, 1] - spans_s[:, 0]
    share = length.copy()
    if len(spans_s) > 1:
        share[:-1] = np.minimum(length[:-1], np.maximum(spans_s[1:, 0] - spans_s[:-1, 0], 0))
    return [float(share[path == j].sum()) for j in range(k)]


def _name(centroids: np.ndarray, durations: list[float], enrollment: np.ndarray, guests: int,
          config: SegmentationConfig) -> Voices:
    sims = centroids @ enrollment
    k = len(centroids)
    verdicts: list[str] = []
    roles = [OTHER] * k
    if k == 1:
        # One voice: the only question left is whose. No second voice to compare with, so
        # here (and only here) the enrollment's similarity decides.
        verdicts.append(ONE_VOICE)
        roles[0] = HOST if sims[0] >= config.one_voice_host_match else GUEST
        return Voices(centroids, tuple(roles), tuple(durations), tuple(map(float, sims)),
                      tuple(verdicts))
    order = np.argsort(-sims)
    host = int(order[0])
    main = guests
    if sims[order[0]] - sims[order[1]] >= config.host_margin:
        roles[host] = HOST
    else:
        # No voice is clearly the enrolled one: the host is absent (or the enrollment is
        # someone else's). The voices are still told apart, as guests; the stage drops them.
        verdicts.append(HOST_NOT_FOUND)
        host, main = -1, guests + 1
    rest = sorted((j for j in range(k) if j != host), key=lambda j: -durations[j])
    for index, j in enumerate(rest[:main]):
        roles[j] = guest_role(index)
    if len(rest) > main:
        verdicts.append(MORE_VOICES)
    return Voices(centroids, tuple(roles), tuple(durations), tuple(map(float, sims)),
                  tuple(verdicts))


def without_host(voices: Voices, guests: int) -> Voices:
    """The same voices with no host: `host not found`, every main voice a guest by speech time
    (`guests` + 1 of them: the host's place is free), the rest `other`."""
    k = len(voices.roles)
    rest = sorted(range(k), key=lambda j: -voices.seconds[j])
    roles = [OTHER] * k
    for index, j in enumerate(rest[:guests + 1]):
        roles[j] = guest_role(index)
    verdicts = [HOST_NOT_FOUND] + ([MORE_VOICES] if k > guests + 1 else [])
    return Voices(voices.centroids, tuple(roles), voices.seconds, voices.enrollment_similarity,
                  tuple(verdicts))


def cluster_into(embeddings: np.ndarray, k: int, seed: int = 0) -> np.ndarray:
    """(N,) labels 0..k-1 by spectral clustering of each window's nearest neighbours."""
    from sklearn.cluster import SpectralClustering

    n = len(embeddings)
    if k == 1 or n < 2 * k + 2:
        return np.zeros(n, dtype=int)
    affinity = np.clip(embeddings @ embeddings.T, 0.0, 1.0)
    # Keep each window's nearest neighbours only: the pruned graph separates voices better
    # than the dense one, where every window is fairly similar to every other.
    p = max(5, n // 5)
    nearest = np.argpartition(-affinity, p - 1, axis=1)[:, :p]
    mask = np.zeros_like(affinity, dtype=bool)
    np.put_along_axis(mask, nearest, True, axis=1)
    pruned = np.where(mask | mask.T, affinity, 0.0)
    model = SpectralClustering(n_clusters=k, affinity="precomputed", random_state=seed,
                               assign_labels="cluster_qr")
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Graph is not fully connected")
        return model.fit_predict(pruned)


def scale_centroids(embeddings: np.ndarray, voices: np.ndarray, switch_penalty: float,
                    max_windows: int) -> np.ndarray:
    """(K, D) the voices at another window length, in the order of `voices` (K, D).

    The windows of this length are clustered on their own (into K), refined by two Viterbi
    passes and matched one to one to the voices found at the clustered length: a short window
    sees a short "Hello?" that the long ones straddle, so its own clusters place it better than
    labels borrowed from the long windows.
    """
    from scipy.optimize import linear_sum_assignment

    k, n = len(voices), len(embeddings)
    sample = np.unique(np.linspace(0, n - 1, max_windows).astype(int)) if n > max_windows \
        else np.arange(n)
    labels = cluster_into(embeddings[sample], k)
    fallback = unit(embeddings.mean(axis=0))
    centroids = np.stack([unit(embeddings[sample][labels == j].mean(axis=0))
                          if np.any(labels == j) else fallback for j in range(k)])
    for _ in range(2):
        path = viterbi(2 * embeddings @ centroids.T, switch_penalty)
        centroids = np.stack([unit(embeddings[path == j].mean(axis=0)) if np.any(path == j)
                              else centroids[j] for j in range(k)])
    _, match = linear_sum_assignment(-(voices @ centroids.T))
    return centroids[match]


def overlap_add(spans_s: np.ndarray, scores: np.ndarray, times: np.ndarray,
                voting: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(T, K) triangle-weighted window scores at `times`, and (T,) coverage by voting windows."""
    voting = np.ones(len(spans_s), dtype=bool) if voting is None else voting
    num = np.zeros((len(times), scores.shape[1]))
    den = np.zeros(len(times))
    for (a, b), row, votes in zip(spans_s, scores, voting, strict=True):
        if not votes:
            continue
        lo, hi = np.searchsorted(times, [a, b])
        # A window says most about its middle: weight by a triangle, never quite zero.
        weight = np.maximum(1 - np.abs((times[lo:hi] - (a + b) / 2) / ((b - a) / 2)), 0.05)
        num[lo:hi] += weight[:, None] * row[None, :]
        den[lo:hi] += weight
    return num / np.maximum(den, 1e-9)[:, None], den > 0


def pure_windows(spans_s: np.ndarray, fine_spans_s: np.ndarray,
                 fine_labels: np.ndarray) -> np.ndarray:
    """(N,) True for each window of `spans_s` that holds one voice by the finer scale's verdict.

    A window longer than a turn straddles the change and speaks for the longer side: a 1.6 s
    window over a 0.5 s "Hello?" and the other voice's reply says "the other voice". It is
    impure when the finer windows lying inside it disagree on who speaks (different best
    voices); it then keeps no vote, and the finer scale decides there.
    """
    pure = np.ones(len(spans_s), dtype=bool)
    order = np.argsort(fine_spans_s[:, 0], kind="stable")
    starts, ends = fine_spans_s[order, 0], fine_spans_s[order, 1]
    labels = fine_labels[order]
    for i, (a, b) in enumerate(spans_s):
        lo, hi = np.searchsorted(starts, [a - 1e-6, b + 1e-6])  # finer windows starting inside
        inside = labels[lo:hi][ends[lo:hi] <= b + 1e-6]
        pure[i] = len(set(inside.tolist())) <= 1
    return pure
