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


def test_mirrored_detections_swap_sides_and_undo_themselves() -> None:
    from tasks.gesture.keypoints import landmark_index

    found = frame(person(0.3), person(0.7, facing=False))
    found.landmarks[0, landmark_index("left_wrist")] = (0.4, 0.6)
    found.world[0, landmark_index("left_wrist")] = (0.3, 0.1, -0.2)
    back = found.mirrored()
    # the left wrist at x = 0.4 of the frame is the right wrist at 0.6 of the mirrored frame
    assert np.allclose(back.landmarks[0, landmark_index("right_wrist")], (0.6, 0.6))
    assert np.allclose(back.world[0, landmark_index("right_wrist")], (-0.3, 0.1, -0.2))
    for a, b in ((back.landmarks, found.landmarks), (back.world, found.world)):
        assert not np.allclose(a, b)
    twice = back.mirrored()
    assert np.allclose(twice.landmarks, found.landmarks, atol=1e-6)
    assert np.array_equal(twice.world, found.world)
    assert np.array_equal(twice.visibility, found.visibility)


@pytest.mark.slow
def test_a_mirrored_frame_gives_the_same_people(basketball2: np.ndarray) -> None:
    """The mirrored second opinion (tasks/pose/plausibility.py), mapped back, agrees with the
    frame on the real people it finds: every elbow and wrist within half a shoulder width. (It
    finds one of the two here: MediaPipe's detector is not left-right symmetric.)"""
    from tasks.gesture.keypoints import landmarks_to_keypoints
    from tasks.pose.plausibility import mirror_disagreements

    with open_estimator(EstimatorConfig()) as estimator:
        found = estimator.estimate(basketball2, 0)
    with open_estimator(EstimatorConfig()) as estimator:
        mirrored = estimator.estimate(np.ascontiguousarray(basketball2[:, ::-1]), 0).mirrored()
    assert found.count == 2 and mirrored.count >= 1
    aspect = basketball2.shape[0] / basketball2.shape[1]
    for j in range(mirrored.count):
        i = int(np.argmin(np.abs(found.landmarks[:, 11, 0] - mirrored.landmarks[j, 11, 0])))
        ours, _ = landmarks_to_keypoints(found.landmarks[i:i + 1], found.visibility[i:i + 1])
        theirs, _ = landmarks_to_keypoints(mirrored.landmarks[j:j + 1],
                                           mirrored.visibility[j:j + 1])
        assert mirror_disagreements(ours, theirs, aspect)[0] < 0.5
        # not mapped back (no left/right swap), the same detection is far off
        unswapped = theirs.copy()
        unswapped[0, [4, 5, 6, 7, 8, 9]] = theirs[0, [7, 8, 9, 4, 5, 6]]
        assert mirror_disagreements(ours, unswapped, aspect)[0] > 0.5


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


def test_a_redetection_adds_the_lost_person_never_a_tracked_one_again() -> None:
    from tasks.pose.estimator import add_missing

    host, guest = person(0.3), person(0.7)
    tracked = frame(host)
    again = frame(person(0.301, visibility=1.0), guest)  # the host found again, and the guest
    added = add_missing(tracked, again, 9 / 16, 0.3, 2)
    assert added.count == 2
    assert np.array_equal(added.landmarks[0], host[0])  # the tracked host kept, not replaced
    assert np.allclose(added.landmarks[1], guest[0])
    assert add_missing(tracked, frame(person(0.301)), 9 / 16, 0.3, 2) is tracked
    assert add_missing(frame(host, guest), frame(person(0.5)), 9 / 16, 0.3, 2).count == 2
    with pytest.raises(ConfigError, match="redetect_pause"):
        EstimatorConfig(redetect_pause=-1)


@pytest.mark.slow
def test_a_redetection_finds_both_people_the_tracker_lost(basketball2: np.ndarray) -> None:
    """The tracking landmarker given one person (the other "lost"): the IMAGE-mode
    re-detection adds the other and keeps the tracked one as it was."""
    from tasks.pose.batch import Redetection
    from tasks.pose.bundle import ensure_pose_bundle
    from tasks.pose.estimator import MediaPipePoseEstimator

    config = EstimatorConfig()
    with open_estimator(config) as estimator:
        both = estimator.estimate(basketball2, 0)
    assert both.count == 2
    lost = both.take([0])
    with MediaPipePoseEstimator(config, ensure_pose_bundle(), video=False) as image:
        redetect = Redetection(image, config)
        found = redetect(0, basketball2, lost)
        assert found.count == 2 and redetect.redetected == 1
        assert np.array_equal(found.landmarks[0], lost.landmarks[0])
        assert np.abs(found.landmarks[1, 11, 0] - both.landmarks[1, 11, 0]) < 0.05
        # with both tracked nothing is re-detected
        assert redetect(1, basketball2, both) is both and redetect.tried == 1
