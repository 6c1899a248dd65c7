"""The MediaPipe estimator on real photos (basketball2: two people, astronaut: one), its config,
de-duplication, timestamps and closing."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from storage_schemas.core.errors import ConfigError, GesturebotError, InputError
from tasks.pose.estimator import (
    Detections,
    EstimatorConfig,
    open_estimator,
    remove_duplicates,
)
from tests.helpers import shared_fixture
from tests.tasks.pose.fakes import frame, person


@pytest.fixture(scope="module")
def basketball2() -> np.ndarray:
    bgr = cv2.imread(str(shared_fixture("images/basketball2.png")))
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def test_config_is_validated() -> None:
    with pytest.raises(ConfigError, match="num_poses"):
        EstimatorConfig(num_poses=0)
    with pytest.raises(ConfigError, match="min_detection_confidence"):
        EstimatorConfig(min_detection_confidence=1.2)
    with pytest.raises(ConfigError, match="inference_width"):
        EstimatorConfig(inference_width=10)


def test_duplicates_keep_the_more_visible_detection() -> None:
    a = person(0.3, visibility=0.6)
    b = person(0.302, visibility=0.9)  # the same person a second time, more visible
    c = person(0.7)
    kept = remove_duplicates(frame(a, b, c), 9 / 16, 0.3)
    assert kept.count == 2
    assert np.allclose(sorted(kept.landmarks[:, 0, 0]), [0.302, 0.7])
    assert remove_duplicates(frame(a, c), 9 / 16, 0.3).count == 2
    assert remove_duplicates(frame(a, b), 9 / 16, 0.0).count == 2  # 0 turns it off


@pytest.mark.slow
def test_basketball2_has_exactly_two_people(basketball2: np.ndarray) -> None:
    with open_estimator(EstimatorConfig()) as estimator:
        found = estimator.estimate(basketball2, 0)
    assert found.count == 2
    assert found.landmarks.shape == (2, 33, 2) and found.world.shape == (2, 33, 3)
    assert found.visibility.min() >= 0 and found.visibility.max() <= 1
    # one person on each side, world landmarks in metres (shoulders 0.2-0.6 m apart)
    assert sorted(np.round(found.landmarks[:, 11:13, 0].mean(axis=1), 1)) == [0.1, 0.9]
    shoulders = np.linalg.norm(found.world[:, 11] - found.world[:, 12], axis=-1)
    assert ((shoulders > 0.2) & (shoulders < 0.6)).all()


@pytest.mark.slow
def test_astronaut_is_one_person() -> None:
    data = pytest.importorskip("skimage.data")
    with open_estimator(EstimatorConfig()) as estimator:
        assert estimator.estimate(data.astronaut(), 0).count == 1


@pytest.mark.slow
def test_a_real_double_detection_is_removed(basketball2: np.ndarray) -> None:
    with open_estimator(EstimatorConfig()) as estimator:
        found = estimator.estimate(basketball2, 0)
    twice = Detections(
        np.concatenate([found.landmarks, found.landmarks[:1] + 0.004]),
        np.concatenate([found.world, found.world[:1]]),
        np.concatenate([found.visibility, found.visibility[:1] * 0.9]),
    )
    assert remove_duplicates(twice, 480 / 640, EstimatorConfig().duplicate_distance).count == 2


@pytest.mark.slow
def test_timestamps_must_increase_and_the_landmarker_is_closed(basketball2: np.ndarray) -> None:
    with open_estimator(EstimatorConfig()) as estimator:
        estimator.estimate(basketball2, 40)
        with pytest.raises(InputError, match="strictly increase"):
            estimator.estimate(basketball2, 40)
        with pytest.raises(InputError, match="RGB uint8"):
            estimator.estimate(basketball2[..., 0], 80)
    with pytest.raises(GesturebotError, match="closed"):
        estimator.estimate(basketball2, 120)
    estimator.close()  # closing twice is harmless
