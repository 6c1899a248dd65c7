"""Tracking: stable identities, host/guest by side, swaps repaired and flagged, re-found people."""

from __future__ import annotations

import numpy as np
import pytest

from storage_schemas.core.errors import ConfigError
from tasks.pose.person_tracks import MISSING, TrackingConfig, assign_roles
from tests.tasks.pose.fakes import frame, person

ASPECT = 9 / 16
CONFIG = TrackingConfig()


def xs(frames, chosen) -> list[float]:
    return [float(f.landmarks[i, :, 0].mean()) if i != MISSING else float("nan")
            for f, i in zip(frames, chosen, strict=True)]


def test_roles_follow_the_host_side_whatever_the_detection_order() -> None:
    frames = [frame(person(0.3), person(0.7)) if t % 3 else frame(person(0.7), person(0.3))
              for t in range(30)]
    left = assign_roles(frames, ASPECT, "left", CONFIG)
    assert np.allclose(xs(frames, left.host), 0.3, atol=0.02)
    assert np.allclose(xs(frames, left.guest), 0.7, atol=0.02)
    assert left.both.all() and not left.swap_repaired.any() and left.n_tracks == 2
    right = assign_roles(frames, ASPECT, "right", CONFIG)
    assert np.allclose(xs(frames, right.host), 0.7, atol=0.02)
    assert right.host_track == left.guest_track


def test_people_who_cross_are_swapped_back_and_flagged() -> None:
    # The host walks right and the guest left; they pass each other at frame 20.25.
    frames = [frame(person(0.3 + 0.01 * t), person(0.705 - 0.01 * t)) for t in range(41)]
    roles = assign_roles(frames, ASPECT, "left", CONFIG)
    host_x, guest_x = np.array(xs(frames, roles.host)), np.array(xs(frames, roles.guest))
    assert (host_x <= guest_x).all(), "the host is on the host side in every frame"
    assert roles.swap_repaired[21:].all() and not roles.swap_repaired[:20].any()


def test_a_person_lost_for_a_while_keeps_the_identity() -> None:
    frames = [frame(person(0.3), person(0.7)) if not 10 <= t < 30 else frame(person(0.3))
              for t in range(50)]
    roles = assign_roles(frames, ASPECT, "left", CONFIG)
    assert roles.n_tracks == 2
    assert roles.both.sum() == 30
    assert (roles.host != MISSING).all()


def test_a_spurious_third_detection_is_not_a_role() -> None:
    frames = [frame(person(0.3), person(0.7)) for _ in range(20)]
    frames[5] = frame(person(0.3), person(0.95))  # the guest missed, something else found
    roles = assign_roles(frames, ASPECT, "left", CONFIG)
    assert roles.n_tracks == 3
    assert roles.guest[5] == MISSING and roles.both.sum() == 19


def test_one_person_and_no_person() -> None:
    alone = assign_roles([frame(person(0.6)) for _ in range(5)], ASPECT, "right", CONFIG)
    assert (alone.host != MISSING).all() and (alone.guest == MISSING).all()
    empty = assign_roles([frame() for _ in range(5)], ASPECT, "left", CONFIG)
    assert empty.n_tracks == 0 and not empty.both.any()
    nothing = assign_roles([], ASPECT, "left", CONFIG)
    assert nothing.host.shape == (0,)


def test_a_jump_beyond_max_jump_starts_a_new_identity() -> None:
    frames = [frame(person(0.2)) for _ in range(5)] + [frame(person(0.8)) for _ in range(5)]
    # never together, far apart: two identities; the longer (first, tie) one named by its side
    roles = assign_roles(frames, ASPECT, "left", TrackingConfig(merge_distance=0.1))
    assert roles.n_tracks == 2


def test_config_is_validated() -> None:
    with pytest.raises(ConfigError):
        TrackingConfig(max_jump=0)
    with pytest.raises(ConfigError):
        assign_roles([], ASPECT, "middle", CONFIG)  # type: ignore[arg-type]
