"""Clip filters: each reason on hand-made clips, the order of the rules, config validation."""

from __future__ import annotations

import numpy as np
import pytest

from storage_schemas.core.errors import ConfigError
from tasks.pose import filters
from tasks.pose.filters import ClipFilterConfig, clip_motion, judge_clip
from tests.tasks.pose.fakes import person

SIZE = (640, 360)
CONFIG = ClipFilterConfig()
RNG = np.random.default_rng(0)
MOVING = RNG.integers(0, 255, (50, 9, 16), dtype=np.uint8)


def two_people(n: int, **guest: object) -> tuple[np.ndarray, np.ndarray]:
    """(n, 2, 33, 2) landmarks and (n, 2, 33) visibility: a normal host, a guest as given."""
    host = person(0.3)
    other = person(0.7, **guest)  # type: ignore[arg-type]
    lm = np.stack([np.stack([host[0], other[0]])] * n)
    vis = np.stack([np.stack([host[2], other[2]])] * n)
    return lm, vis


def test_a_good_clip_is_kept() -> None:
    lm, vis = two_people(50)
    verdict = judge_clip(50, lm, vis, MOVING, SIZE, CONFIG)
    assert verdict.kept and verdict.drop_reason is None and verdict.two_person_fraction == 1.0


def test_not_two_people() -> None:
    lm, vis = two_people(40)
    assert judge_clip(50, lm, vis, MOVING, SIZE, CONFIG).drop_reason == filters.NOT_TWO_PEOPLE
    assert judge_clip(50, lm, vis, MOVING, SIZE,
                      ClipFilterConfig(min_two_person_fraction=0.8)).kept
    empty = judge_clip(0, lm[:0], vis[:0], MOVING[:0], SIZE, CONFIG)
    assert empty.drop_reason == filters.TOO_SHORT and empty.two_person_fraction == 0.0
    # fewer frames than one step of the models (10) come before every other rule
    assert judge_clip(9, lm[:9], vis[:9], MOVING[:9], SIZE, CONFIG).drop_reason == \
        filters.TOO_SHORT
    assert judge_clip(9, lm[:9], vis[:9], MOVING[:9], SIZE, ClipFilterConfig(min_frames=5)).kept


def test_person_too_small() -> None:
    lm, vis = two_people(50, width=0.03)  # 19 px at 640 wide
    assert judge_clip(50, lm, vis, MOVING, SIZE, CONFIG).drop_reason == filters.TOO_SMALL
    assert judge_clip(50, lm, vis, MOVING, (1280, 720), CONFIG).kept  # 38 px in a 720p video


def test_back_facing() -> None:
    lm, vis = two_people(50)
    lm[:20, 1] = person(0.7, facing=False)[0]  # 40% of frames
    verdict = judge_clip(50, lm, vis, MOVING, SIZE, CONFIG)
    assert verdict.drop_reason == filters.BACK_FACING
    assert verdict.measures["back_facing_fraction"] == pytest.approx(0.4)


def test_arms_missing() -> None:
    lm, vis = two_people(50)
    vis[:30, 0, filters._ARMS[4]] = 0.1  # the host's right elbow hidden in 60% of frames
    assert judge_clip(50, lm, vis, MOVING, SIZE, CONFIG).drop_reason == filters.ARMS_MISSING


def test_still_picture() -> None:
    lm, vis = two_people(50)
    still = np.full((50, 9, 16), 128, np.uint8)
    assert judge_clip(50, lm, vis, still, SIZE, CONFIG).drop_reason == filters.STILL_PICTURE
    assert clip_motion(still) == 0.0 and clip_motion(MOVING) > 50


def test_first_broken_rule_is_the_reason() -> None:
    lm, vis = two_people(50, width=0.02, facing=False)
    assert judge_clip(50, lm, vis, MOVING, SIZE, CONFIG).drop_reason == filters.TOO_SMALL


def test_config_is_validated() -> None:
    with pytest.raises(ConfigError, match="min_two_person_fraction"):
        ClipFilterConfig(min_two_person_fraction=1.5)
    with pytest.raises(ConfigError, match="min_shoulder_width_px"):
        ClipFilterConfig(min_shoulder_width_px=-1)
