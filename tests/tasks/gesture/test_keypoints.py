"""33 MediaPipe landmarks -> 12 paper keypoints, and the MediaPipe -> paper frame rotation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from storage_schemas.core.errors import InputError
from storage_schemas.core.skeleton import N_KEYPOINTS, SKELETON
from tasks.gesture.keypoints import (
    MEDIAPIPE_LANDMARKS,
    MEDIAPIPE_TO_PAPER,
    landmark_index,
    landmarks_to_keypoints,
    mediapipe_world_to_paper,
)

finite = st.floats(-10, 10, allow_nan=False, width=64)


def lm(name: str) -> int:
    return landmark_index(name)


def kp(name: str) -> int:
    return SKELETON.index(name)


def random_landmarks(rng: np.random.Generator, *batch: int, dim: int = 3) -> np.ndarray:
    return rng.normal(size=(*batch, len(MEDIAPIPE_LANDMARKS), dim))


def test_landmark_names_follow_mediapipe_order() -> None:
    assert len(MEDIAPIPE_LANDMARKS) == 33
    assert len(set(MEDIAPIPE_LANDMARKS)) == 33
    # spot checks against the MediaPipe PoseLandmark enum
    assert lm("nose") == 0
    assert lm("left_eye") == 2
    assert lm("right_eye") == 5
    assert (lm("mouth_left"), lm("mouth_right")) == (9, 10)
    assert (lm("left_shoulder"), lm("right_shoulder")) == (11, 12)
    assert (lm("left_wrist"), lm("right_wrist")) == (15, 16)
    assert (lm("left_hip"), lm("right_hip")) == (23, 24)
    assert lm("right_foot_index") == 32
    with pytest.raises(KeyError):
        lm("tail")


def test_direct_keypoints_are_copied_by_name() -> None:
    landmarks = random_landmarks(np.random.default_rng(0))
    out, _ = landmarks_to_keypoints(landmarks, np.ones(33))
    for name in ("left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
                 "left_wrist", "right_wrist", "left_hip", "right_hip"):
        np.testing.assert_allclose(out[kp(name)], landmarks[lm(name)])


def test_derived_keypoints_follow_design_formulas() -> None:
    landmarks = random_landmarks(np.random.default_rng(1))
    out, _ = landmarks_to_keypoints(landmarks, np.ones(33))
    shoulder_mid = (landmarks[lm("left_shoulder")] + landmarks[lm("right_shoulder")]) / 2
    hip_mid = (landmarks[lm("left_hip")] + landmarks[lm("right_hip")]) / 2
    mouth_mid = (landmarks[lm("mouth_left")] + landmarks[lm("mouth_right")]) / 2
    eye_mid = (landmarks[lm("left_eye")] + landmarks[lm("right_eye")]) / 2
    np.testing.assert_allclose(out[kp("chest")], shoulder_mid + (mouth_mid - shoulder_mid) / 4)
    np.testing.assert_allclose(out[kp("neck")], shoulder_mid + 3 * (mouth_mid - shoulder_mid) / 4)
    np.testing.assert_allclose(out[kp("belly")], (shoulder_mid + hip_mid) / 2)
    np.testing.assert_allclose(out[kp("head_top")], eye_mid + 1.5 * (eye_mid - mouth_mid))


def test_visibility_is_min_of_sources() -> None:
    vis = np.full(33, 0.9)
    vis[lm("right_hip")] = 0.2  # seated behind a desk
    vis[lm("mouth_left")] = 0.5
    _, out = landmarks_to_keypoints(np.zeros((33, 3)), vis)
    assert out[kp("right_hip")] == pytest.approx(0.2)
    assert out[kp("belly")] == pytest.approx(0.2)
    assert out[kp("left_hip")] == pytest.approx(0.9)
    assert out[kp("chest")] == pytest.approx(0.5)
    assert out[kp("neck")] == pytest.approx(0.5)
    assert out[kp("head_top")] == pytest.approx(0.5)
    assert out[kp("left_wrist")] == pytest.approx(0.9)


def test_batched_2d_and_dtype() -> None:
    rng = np.random.default_rng(2)
    landmarks = random_landmarks(rng, 4, 5, dim=2).astype(np.float32)
    vis = rng.uniform(size=(4, 5, 33)).astype(np.float32)
    out, out_vis = landmarks_to_keypoints(landmarks, vis)
    assert out.shape == (4, 5, N_KEYPOINTS, 2)
    assert out_vis.shape == (4, 5, N_KEYPOINTS)
    assert out.dtype == np.float32
    single, _ = landmarks_to_keypoints(landmarks[2, 3], vis[2, 3])
    np.testing.assert_allclose(out[2, 3], single, rtol=1e-6)


@settings(max_examples=50, deadline=None)
@given(
    arrays(np.float64, (33, 3), elements=finite),
    st.floats(0.1, 10),
    arrays(np.float64, (3,), elements=finite),
    st.floats(-np.pi, np.pi),
)
def test_mapping_commutes_with_similarity_transforms(landmarks, scale, shift, angle) -> None:
    """Affine recipes (weights sum to 1): f(s R x + t) = s R f(x) + t."""
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    vis = np.ones(33)
    moved, _ = landmarks_to_keypoints(scale * landmarks @ rot.T + shift, vis)
    base, _ = landmarks_to_keypoints(landmarks, vis)
    np.testing.assert_allclose(moved, scale * base @ rot.T + shift, atol=1e-7 * (1 + scale * 50))


def test_shape_errors_name_the_problem() -> None:
    with pytest.raises(InputError, match="33"):
        landmarks_to_keypoints(np.zeros((17, 3)), np.ones(17))
    with pytest.raises(InputError, match="visibility"):
        landmarks_to_keypoints(np.zeros((33, 3)), np.ones(32))
    with pytest.raises(InputError):
        mediapipe_world_to_paper(np.zeros((4, 2)))


def test_world_to_paper_is_a_proper_rotation() -> None:
    assert np.linalg.det(MEDIAPIPE_TO_PAPER) == pytest.approx(1.0)
    np.testing.assert_allclose(MEDIAPIPE_TO_PAPER @ MEDIAPIPE_TO_PAPER.T, np.eye(3))
    xyz = np.random.default_rng(3).normal(size=(7, 12, 3))
    np.testing.assert_allclose(mediapipe_world_to_paper(xyz), xyz @ MEDIAPIPE_TO_PAPER.T)


def test_world_to_paper_axes() -> None:
    # MediaPipe: y down, z away from the camera. Paper: z up, y = depth.
    up_in_mediapipe = np.array([0.0, -1.0, 0.0])
    away_in_mediapipe = np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(mediapipe_world_to_paper(up_in_mediapipe), [0, 0, 1])
    np.testing.assert_allclose(mediapipe_world_to_paper(away_in_mediapipe), [0, 1, 0])
    np.testing.assert_allclose(mediapipe_world_to_paper(np.array([1.0, 0, 0])), [1, 0, 0])


# --- real photos through the real pose model ---------------------------------------------------

@pytest.fixture(scope="module")
def astronaut_person():
    """MediaPipe's one person in skimage's astronaut photo (facing the camera, upper body)."""
    skimage_data = pytest.importorskip("skimage.data")
    from tasks.pose.estimator import EstimatorConfig, open_estimator

    with open_estimator(EstimatorConfig(num_poses=1)) as estimator:
        found = estimator.estimate(skimage_data.astronaut(), 0)
    assert found.count == 1
    return found


@pytest.mark.slow
def test_mediapipe_world_axes_on_a_real_photo(astronaut_person) -> None:
    """The axis directions the conversion relies on, measured rather than assumed."""
    world = astronaut_person.world[0]
    nose, ls, rs = world[lm("nose")], world[lm("left_shoulder")], world[lm("right_shoulder")]
    hips = (world[lm("left_hip")] + world[lm("right_hip")]) / 2
    assert ls[0] > rs[0]  # x to the image's right: the facing person's left shoulder
    assert astronaut_person.landmarks[0, lm("left_shoulder"), 0] > 0.5  # on the image's right
    assert nose[1] < hips[1] - 0.4  # y down: the nose is ~0.6 m above the hips
    assert nose[2] < min(ls[2], rs[2])  # z away from the camera: the nose is nearest
    np.testing.assert_allclose(hips, 0.0, atol=0.05)  # world landmarks are hip-centred


@pytest.mark.slow
def test_astronaut_after_conversion_and_rotation(astronaut_person) -> None:
    from tasks.gesture.normalize import rotate

    world = mediapipe_world_to_paper(astronaut_person.world[0])
    keypoints, vis = landmarks_to_keypoints(world, astronaut_person.visibility[0])
    K, _, flags = rotate(keypoints)
    assert flags == 0
    left, right = K[kp("left_shoulder")], K[kp("right_shoulder")]
    height = K[:, 2].max() - K[:, 2].min()
    assert left[1] == pytest.approx(right[1], abs=1e-6)  # level in y (eq. 1-2)
    assert abs(left[2] - right[2]) < 0.1 * height  # the paper's level-shoulders hypothesis
    assert left[0] > right[0]
    assert int(np.argmax(K[:, 2])) == kp("head_top")
    # the face landmarks behind the derived keypoints are seen; hips hide below the frame
    assert vis[kp("head_top")] > 0.9 and vis[kp("neck")] > 0.9
    assert vis[kp("left_hip")] < 0.5


@pytest.mark.slow
def test_derived_keypoints_in_the_image_sit_where_a_person_expects(astronaut_person) -> None:
    image, _ = landmarks_to_keypoints(astronaut_person.landmarks[0], astronaut_person.visibility[0])
    y = image[:, 1]  # image y points down
    eyes = astronaut_person.landmarks[0, [lm("left_eye"), lm("right_eye")], 1].mean()
    shoulders = (y[kp("left_shoulder")] + y[kp("right_shoulder")]) / 2
    assert y[kp("head_top")] < eyes < y[kp("neck")] < y[kp("chest")] < shoulders
    assert shoulders < y[kp("belly")]
