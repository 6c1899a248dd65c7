"""Implausible bodies: changing bones, a folded forearm and a jumping wrist are flagged."""

from __future__ import annotations

import numpy as np
import pytest

from storage_schemas.core.errors import ConfigError
from storage_schemas.core.skeleton import SKELETON
from tasks.pose.plausibility import PlausibilityConfig, elbow_angles_deg, implausible_frames

IX = SKELETON.index


def arms(n: int = 60) -> np.ndarray:
    """(n, 12, 3) a person whose arms hang and swing a little (paper frame, metres, z up)."""
    t = np.arange(n) / 25.0
    k = np.zeros((n, 12, 3))
    for side, x in (("left", 0.2), ("right", -0.2)):
        k[:, IX(f"{side}_shoulder")] = (x, 0.0, 0.5)
        swing = 0.05 * np.sin(2 * np.pi * t)
        k[:, IX(f"{side}_elbow")] = np.stack([np.full(n, x), swing, np.full(n, 0.25)], 1)
        k[:, IX(f"{side}_wrist")] = np.stack([np.full(n, x), 0.2 + swing, np.full(n, 0.1)], 1)
    return k


def test_a_plausible_person_is_not_flagged() -> None:
    k = arms()
    assert not implausible_frames(k, np.arange(len(k))).any()
    assert (elbow_angles_deg(k) > 90).all()


def test_folded_forearm_stretched_bone_and_jump_are_flagged() -> None:
    k = arms()
    # frame 10: the right forearm folded back up the upper arm (wrist beside the shoulder)
    k[10, IX("right_wrist")] = k[10, IX("right_shoulder")] + (0.0, 0.02, -0.02)
    # frame 30: the left upper arm 60% longer
    k[30, IX("left_elbow")] = k[30, IX("left_shoulder")] + 1.6 * (
        k[30, IX("left_elbow")] - k[30, IX("left_shoulder")])
    k[30, IX("left_wrist")] = k[30, IX("left_elbow")] + (0.0, 0.2, -0.15)
    # frame 45: the left wrist jumps 0.4 m and is back the next frame (bone kept: the forearm
    # rotates about the elbow)
    elbow = k[45, IX("left_elbow")]
    k[45, IX("left_wrist")] = elbow + (0.0, -0.2, 0.15)
    flagged = implausible_frames(k, np.arange(len(k)))
    assert np.flatnonzero(flagged).tolist() == [10, 30, 45]


def test_disabled_and_config_errors() -> None:
    k = arms()
    k[5, IX("right_wrist")] = k[5, IX("right_shoulder")]
    assert not implausible_frames(k, np.arange(60), PlausibilityConfig(enabled=False)).any()
    with pytest.raises(ConfigError, match="jump_window"):
        PlausibilityConfig(jump_window=4)


def test_degenerate_zero_length_bones_are_left_to_normalisation() -> None:
    assert not implausible_frames(np.zeros((20, 12, 3)), np.arange(20)).any()


def screen(k: np.ndarray) -> np.ndarray:
    """(F, 12, 2) a paper-frame body seen from the front: x right, z up -> image x, y down,
    about a quarter of a 16:9 frame wide."""
    return np.stack([0.5 + 0.5 * k[..., 0], 0.5 - 0.5 * k[..., 2] * 16 / 9], axis=-1)


def test_a_2d_flicker_of_a_wrist_is_flagged_a_gesture_is_not() -> None:
    k = arms()
    image = screen(k)
    # the 3D body is plausible in every frame; the 2D wrist sits 0.5 shoulder widths off in
    # frames 20-21 (a flicker of the estimator) and the elbow 0.2 off in frame 40 (jitter)
    width = 0.5 * 0.4  # shoulder width in frame widths
    image[20:22, IX("right_wrist"), 0] += 0.5 * width
    image[40, IX("left_elbow"), 0] += 0.2 * width
    assert np.flatnonzero(implausible_frames(k, np.arange(60), keypoints_2d=image,
                                             aspect=9 / 16)).tolist() == [20, 21]
    assert not implausible_frames(k, np.arange(60)).any()  # no 2D given: no 2D check
    # a wave of the hand over many frames is no flicker
    waved = screen(k)
    waved[:, IX("left_wrist"), 0] += 0.6 * width * np.sin(np.arange(60) / 60 * np.pi)
    assert not implausible_frames(k, np.arange(60), keypoints_2d=waved, aspect=9 / 16).any()
    with pytest.raises(ConfigError, match="max_step_2d"):
        PlausibilityConfig(max_step_2d=0)


def test_a_mirror_that_disagrees_flags_the_frame_when_the_check_is_on() -> None:
    from tasks.pose.plausibility import mirror_disagreements

    k = arms()
    image = screen(k)
    mirrored = image.copy()
    width = 0.5 * 0.4  # shoulder width in frame widths
    # a steady misplacement: the elbow 0.7 shoulder widths off in frames 10-39, which the
    # mirrored pass does not repeat; 0.3 off (within the limit) in frame 50; unseen in 55
    image[10:40, IX("left_elbow"), 1] -= 0.7 * width * 16 / 9
    mirrored[50, IX("right_wrist"), 0] += 0.3 * width
    mirrored[55] = np.nan
    assert np.allclose(mirror_disagreements(image, mirrored, 9 / 16)[10:40], 0.7)
    assert mirror_disagreements(image, mirrored, 9 / 16)[55] == 0
    on = PlausibilityConfig(mirror_check=True)
    flagged = implausible_frames(k, np.arange(60), on, image, 9 / 16, mirrored)
    assert np.flatnonzero(flagged).tolist() == list(range(10, 40))
    # steady for 30 frames, it is no flicker: without the mirror nothing is flagged
    assert not implausible_frames(k, np.arange(60), PlausibilityConfig(), image, 9 / 16,
                                  mirrored).any()
    with pytest.raises(ConfigError, match="max_mirror_disagreement"):
        PlausibilityConfig(max_mirror_disagreement=0)
