"""Counting the people in shot (tasks/pose/crowd.py): config, counted frames, the crowded share."""

from __future__ import annotations

import numpy as np
import pytest

from storage_schemas.core.errors import ConfigError
from tasks.pose.crowd import CrowdConfig, crowded_fraction
from tasks.pose.estimator import EstimatorConfig


def test_config_is_validated() -> None:
    with pytest.raises(ConfigError, match="every_frames"):
        CrowdConfig(every_frames=0)
    with pytest.raises(ConfigError, match="num_poses"):
        CrowdConfig(num_poses=2)
    with pytest.raises(ConfigError, match="min_detection_confidence"):
        CrowdConfig(min_detection_confidence=1.5)


def test_counted_frames_and_the_counting_landmarker() -> None:
    config = CrowdConfig(every_frames=5)
    assert [f for f in range(12) if config.counted(f)] == [0, 5, 10]
    assert not any(CrowdConfig(enabled=False).counted(f) for f in range(12))
    counting = config.estimator(EstimatorConfig(inference_width=320))
    assert (counting.num_poses, counting.min_detection_confidence) == (4, 0.3)
    assert counting.inference_width == 320  # the tracking pass's other settings


def test_crowded_fraction_counts_people_as_big_as_the_two_in_usable_frames() -> None:
    two = np.array([0.15, 0.14], np.float32)
    third = np.array([0.15, 0.14, 0.12], np.float32)
    background = np.array([0.15, 0.14, 0.03, 0.04], np.float32)
    counted = [(0, two), (5, third), (10, third), (15, background), (20, third)]
    usable = {0, 5, 10, 15}  # frame 20 is in a shot left out (a close-up, a short shot)
    assert crowded_fraction(counted, usable, reference=0.145, ratio=0.5) == pytest.approx(0.5)
    assert crowded_fraction(counted, {0, 15}, reference=0.145, ratio=0.5) == 0.0
    assert crowded_fraction([], usable, reference=0.145, ratio=0.5) == 0.0
    assert crowded_fraction(counted, usable, reference=0.0, ratio=0.5) == 0.0
