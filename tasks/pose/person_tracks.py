"""Stable identities across a clip's frames, host/guest by screen side, identity swaps repaired.

1. Frame to frame, detections are matched to the tracks seen in the last few frames by the
   position of the torso centre (optimal assignment against a constant-velocity prediction),
   never farther than `max_jump`; a detection left over starts a new track.
2. Tracks that never share a frame and lie on the same spot are one person lost for a while and
   found again: they are merged (largest first), so a blink of the detector does not split a
   person into two identities.
3. The two largest identities are the two people. The one on the manifest's host side (the
   side it takes in most frames they share) is the host.
4. A frame where the host identity stands on the guest's side is an identity swap of the
   tracker (people passing close to each other): the two are swapped back and the frame is
   flagged (`swap_repaired`), so in every written frame the host is on the host's side.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from storage_schemas.core.errors import ConfigError
from storage_schemas.core.vocab import HOST
from tasks.gesture.keypoints import landmark_index
from tasks.pose.estimator import Detections

HostSide = Literal["left", "right"]
HOST_SIDES: tuple[str, ...] = ("left", "right")

_TORSO = tuple(
    landmark_index(n) for n in ("left_shoulder", "right_shoulder", "left_hip", "right_hip")
)
MISSING = -1


@dataclass(frozen=True)
class TrackingConfig:
    """How far a person may move between frames and how long a lost person keeps its id."""

    # Largest torso-centre move between consecutive frames, in frame widths (a seated person
    # moves < 2% per frame at 25 fps; people are > 25% apart in a two-shot).
    max_jump: float = 0.1
    # A person missed by the detector this many frames can still be matched frame to frame.
    max_gap_frames: int = 5
    # Tracks that never overlap in time and whose mean torso centres are closer than this
    # (frame widths) are the same person found again.
    merge_distance: float = 0.15
    # An identity whose median torso is smaller than this fraction of the largest regular
    # identity's (present in >= 20% of frames) is a background figure (audience, passers-by):
    # it is never the host or the guest and never counts as a third person.
    background_size_ratio: float = 0.5

    def __post_init__(self) -> None:
        if not 0 < self.max_jump <= 1:
            raise ConfigError(f"max_jump must lie in (0, 1] frame widths, got {self.max_jump}")
        if self.max_gap_frames < 0:
            raise ConfigError(f"max_gap_frames must be >= 0, got {self.max_gap_frames}")
        if not 0 <= self.merge_distance <= 1:
            raise ConfigError(f"merge_distance must lie in [0, 1], got {self.merge_distance}")
        if not 0 <= self.background_size_ratio <= 1:
            raise ConfigError(f"background_size_ratio must lie in [0, 1], got "
                              f"{self.background_size_ratio}")


@dataclass(frozen=True)
class RoleTracks:
    """Per frame of a clip: which detection is the host / the guest (MISSING if absent)."""

    host: np.ndarray  # (T,) int, index into that frame's Detections or MISSING
    guest: np.ndarray  # (T,) int
    host_track: int  # tracker identity of the host (after merging), MISSING if none
    guest_track: int
    swap_repaired: np.ndarray  # (T,) bool: host and guest were swapped back in this frame
    n_tracks: int  # identities found (more than 2: extra people or spurious detections)
    # Per frame, the host's / guest's identity (unique across the clip's shots); None: the
    # constant host_track / guest_track (one shot)
    host_tracks: np.ndarray | None = None
    guest_tracks: np.ndarray | None = None

    def track_of(self, role: str) -> np.ndarray:
        """(T,) the identity of `role` in every frame."""
        per_frame = self.host_tracks if role == HOST else self.guest_tracks
        if per_frame is not None:
            return per_frame
        constant = self.host_track if role == HOST else self.guest_track
        return np.full(len(self.host), constant, dtype=np.int64)

    @property
    def both(self) -> np.ndarray:
        """(T,) bool: both people present."""
        return (self.host != MISSING) & (self.guest != MISSING)


def torso_sizes(found: Detections, aspect: float) -> np.ndarray:
    """(P,) shoulder-midpoint to hip-midpoint distance in frame widths: how big a person looks."""
    scale = np.array([1.0, aspect], np.float32)
    shoulders = found.landmarks[:, [_TORSO[0], _TORSO[1]]].mean(axis=1) * scale
    hips = found.landmarks[:, [_TORSO[2], _TORSO[3]]].mean(axis=1) * scale
    return np.linalg.norm(shoulders - hips, axis=-1)


def background_people(ids: list[np.ndarray], sizes: list[np.ndarray], ratio: float
                      ) -> set[int]:
    """Identities much smaller than the main people (median torso < ratio x the largest)."""
    frames_of: dict[int, int] = {}
    seen: dict[int, list[float]] = {}
    for frame_ids, frame_sizes in zip(ids, sizes, strict=True):
        for k, size in zip(frame_ids.tolist(), frame_sizes.tolist(), strict=True):
            frames_of[k] = frames_of.get(k, 0) + 1
            seen.setdefault(k, []).append(size)
    if not seen:
        return set()
    median = {k: float(np.median(v)) for k, v in seen.items()}
    regular = [k for k in seen if frames_of[k] >= 0.2 * len(ids)] or list(seen)
    largest = max(median[k] for k in regular)
    return {k for k in seen if median[k] < ratio * largest}


def torso_centres(found: Detections, aspect: float) -> np.ndarray:
    """(P, 2) torso centres in frame widths (y scaled by aspect = height / width)."""
    centre = found.landmarks[:, _TORSO].mean(axis=1)  # (P, 2)
    return centre * np.array([1.0, aspect], np.float32)


def link_tracks(
    frames: list[Detections], aspect: float, config: TrackingConfig
) -> list[np.ndarray]:
    """Per frame, a (P,) array of track ids for that frame's detections (frame-to-frame step)."""
    ids: list[np.ndarray] = []
    # track -> (frame last seen, centre there, velocity per frame): a constant-velocity
    # prediction keeps two people apart when they pass each other
    last_seen: dict[int, tuple[int, np.ndarray, np.ndarray]] = {}
    next_id = 0
    # Imported here: scipy.optimize takes ~0.5 s to import, and a cached build never links.
    from scipy.optimize import linear_sum_assignment

    for t, found in enumerate(frames):
        centres = torso_centres(found, aspect)
        live = [k for k, (seen, _, _) in last_seen.items()
                if t - seen <= config.max_gap_frames + 1]
        predicted = {k: last_seen[k][1] + last_seen[k][2] * (t - last_seen[k][0]) for k in live}
        assigned = np.full(found.count, MISSING, dtype=np.int64)
        if live and found.count:
            cost = np.array([[np.linalg.norm(c - predicted[k]) for k in live] for c in centres])
            rows, cols = linear_sum_assignment(cost)
            for r, c in zip(rows, cols, strict=True):
                if cost[r, c] <= config.max_jump:
                    assigned[r] = live[c]
        for p in range(found.count):
            velocity = np.zeros(2, np.float32)
            if assigned[p] == MISSING:
                assigned[p] = next_id
                next_id += 1
            else:
                seen, centre, _ = last_seen[int(assigned[p])]
                velocity = (centres[p] - centre) / (t - seen)
                speed = float(np.linalg.norm(velocity))
                if speed > config.max_jump:
                    velocity = velocity * (config.max_jump / speed)
            last_seen[int(assigned[p])] = (t, centres[p], velocity)
        ids.append(assigned)
    return ids


def merge_tracks(ids: list[np.ndarray], centres: list[np.ndarray], merge_distance: float
                 ) -> dict[int, int]:
    """Map each track to a person: tracks never seen together, at the same spot, merge."""
    frames_of: dict[int, set[int]] = {}
    points: dict[int, list[np.ndarray]] = {}
    for t, (frame_ids, frame_centres) in enumerate(zip(ids, centres, strict=True)):
        for k, c in zip(frame_ids.tolist(), frame_centres, strict=True):
            frames_of.setdefault(k, set()).add(t)
            points.setdefault(k, []).append(c)
    people: list[tuple[set[int], list[np.ndarray], list[int]]] = []  # frames, points, tracks
    for k in sorted(frames_of, key=lambda k: (-len(frames_of[k]), k)):
        mean = np.mean(points[k], axis=0)
        best, best_distance = None, merge_distance
        for person in people:
            if person[0] & frames_of[k]:
                continue
            distance = float(np.linalg.norm(np.mean(person[1], axis=0) - mean))
            if distance <= best_distance:
                best, best_distance = person, distance
        if best is None:
            people.append((set(frames_of[k]), list(points[k]), [k]))
        else:
            best[0].update(frames_of[k])
            best[1].extend(points[k])
            best[2].append(k)
    # person ids in order of first appearance: stable, readable track ids
    people.sort(key=lambda person: min(person[0]))
    return {k: p for p, person in enumerate(people) for k in person[2]}


def assign_roles(
    frames: list[Detections], aspect: float, host_side: HostSide, config: TrackingConfig
) -> RoleTracks:
    """Track the clip's people and name the host and the guest in every frame."""
    if host_side not in HOST_SIDES:
        raise ConfigError(f"host_side must be one of {list(HOST_SIDES)}, got {host_side!r}")
    n = len(frames)
    host = np.full(n, MISSING, dtype=np.int64)
    guest = np.full(n, MISSING, dtype=np.int64)
    swapped = np.zeros(n, dtype=bool)
    centres = [torso_centres(f, aspect) for f in frames]
    track_ids = link_tracks(frames, aspect, config)
    person_of = merge_tracks(track_ids, centres, config.merge_distance)
    ids = [np.array([person_of[k] for k in frame_ids.tolist()], dtype=np.int64)
           for frame_ids in track_ids]
    counts = np.bincount(np.concatenate([np.zeros(0, np.int64), *ids]))
    n_people = int(counts.size)
    if n_people == 0:
        return RoleTracks(host, guest, MISSING, MISSING, swapped, 0)
    background = background_people(ids, [torso_sizes(f, aspect) for f in frames],
                                   config.background_size_ratio)
    ranked = sorted((p for p in range(n_people) if p not in background),
                    key=lambda p: (-counts[p], p))
    first = ranked[0]
    second = ranked[1] if len(ranked) > 1 else MISSING

    # Which of the two is on the host side, by majority over the frames they share.
    left_votes = 0
    shared = 0
    for frame_ids, frame_centres in zip(ids, centres, strict=True):
        where = {int(k): i for i, k in enumerate(frame_ids.tolist())}
        if first in where and second in where:
            shared += 1
            left_votes += frame_centres[where[first], 0] < frame_centres[where[second], 0]
    if shared:
        first_is_left = left_votes * 2 >= shared
    else:  # never together (or one person): the half of the frame the first one is in
        own = [c[list(i).index(first), 0] for c, i in zip(centres, ids, strict=True) if first in i]
        first_is_left = bool(np.mean(own) < 0.5)
    first_is_host = first_is_left == (host_side == "left")
    host_track, guest_track = (first, second) if first_is_host else (second, first)

    for t, (frame_ids, frame_centres) in enumerate(zip(ids, centres, strict=True)):
        where = {int(k): i for i, k in enumerate(frame_ids.tolist())}
        host[t] = where.get(host_track, MISSING)
        guest[t] = where.get(guest_track, MISSING)
        if host[t] != MISSING and guest[t] != MISSING:
            host_is_left = frame_centres[host[t], 0] < frame_centres[guest[t], 0]
            if host_is_left != (host_side == "left"):
                host[t], guest[t] = guest[t], host[t]
                swapped[t] = True
    return RoleTracks(host, guest, host_track, guest_track, swapped, n_people)


def assign_roles_by_shot(
    frames: list[Detections], runs: list[tuple[int, int]], aspect: float, host_side: HostSide,
    config: TrackingConfig, skip: frozenset[int] = frozenset(),
) -> RoleTracks:
    """`assign_roles` on each shot of a clip on its own: no identity crosses a camera cut.

    runs: the shots as [a, b) positions into `frames` (tasks.pose.shots.shot_runs); runs whose
    position in `runs` is in `skip` (too short to use) get nobody. Identities are numbered
    across the clip (a shot's tracks follow the previous shots').
    """
    n = len(frames)
    host = np.full(n, MISSING, dtype=np.int64)
    guest = np.full(n, MISSING, dtype=np.int64)
    host_tracks = np.full(n, MISSING, dtype=np.int64)
    guest_tracks = np.full(n, MISSING, dtype=np.int64)
    swapped = np.zeros(n, dtype=bool)
    offset = 0
    for position, (a, b) in enumerate(runs):
        if position in skip:
            continue
        piece = assign_roles(frames[a:b], aspect, host_side, config)
        host[a:b], guest[a:b], swapped[a:b] = piece.host, piece.guest, piece.swap_repaired
        for role, out in (("host", host_tracks), ("guest", guest_tracks)):
            track = piece.host_track if role == HOST else piece.guest_track
            out[a:b] = MISSING if track == MISSING else track + offset
        offset += piece.n_tracks
    first_host = host_tracks[host_tracks != MISSING]
    first_guest = guest_tracks[guest_tracks != MISSING]
    return RoleTracks(host, guest, int(first_host[0]) if len(first_host) else MISSING,
                      int(first_guest[0]) if len(first_guest) else MISSING, swapped, offset,
                      host_tracks, guest_tracks)
