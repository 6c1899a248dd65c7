"""Rotation, the three normalisations and their inverses: properties (hypothesis) and edge cases."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from storage_schemas.core.errors import ConfigError, InputError
from storage_schemas.core.skeleton import N_KEYPOINTS, SKELETON
from tasks.gesture import normalize as nz
from tasks.gesture.normalize import (
    DEFAULT_BONE_LENGTHS,
    Flag,
    GlobalStats,
    NormalizeConfig,
    bone_lengths,
    compute_global_stats,
    denormalize_global,
    normalize_frames,
    normalize_global,
    normalize_individual,
    normalize_vector,
    rotate,
    unrotate,
    vectors_to_coordinates,
)

L = SKELETON.index("left_shoulder")
R = SKELETON.index("right_shoulder")
BELLY = SKELETON.index("belly")
NON_ROOT = np.array([p is not None for p in SKELETON.parents])

# Bone directions of a person facing the camera (paper frame: x = their left, z up); hypothesis
# bends every bone by up to +-0.5 per axis, which keeps left and right shoulders apart on x.
TEMPLATE_DIRECTIONS = {
    "belly": (0.0, 0.0, 0.0),
    "chest": (0.0, 0.0, 1.0),
    "neck": (0.0, 0.0, 1.0),
    "head_top": (0.0, 0.0, 1.0),
    "left_shoulder": (1.0, 0.0, 0.2),
    "left_elbow": (0.2, 0.0, -1.0),
    "left_wrist": (0.3, -0.6, -0.6),
    "right_shoulder": (-1.0, 0.0, 0.2),
    "right_elbow": (-0.2, 0.0, -1.0),
    "right_wrist": (-0.3, -0.6, -0.6),
    "left_hip": (0.4, 0.0, -1.0),
    "right_hip": (-0.4, 0.0, -1.0),
}
TEMPLATE = np.array([TEMPLATE_DIRECTIONS[n] for n in SKELETON.names])
TEMPLATE[NON_ROOT] /= np.linalg.norm(TEMPLATE[NON_ROOT], axis=-1, keepdims=True)


def forward_kinematics(directions: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Independent of the code under test: place each keypoint from its parent."""
    K = np.zeros_like(directions)
    for child, parent in enumerate(SKELETON.parent_indices):
        if parent >= 0:
            K[:, child] = K[:, parent] + lengths[:, child, None] * directions[:, child]
    return K


@st.composite
def poses_batch(draw, max_frames: int = 5) -> np.ndarray:
    """(n, 12, 3) random, non-degenerate poses, each turned about z, scaled and moved."""
    n = draw(st.integers(1, max_frames))
    noise = draw(arrays(np.float64, (n, N_KEYPOINTS, 3), elements=st.floats(-0.5, 0.5)))
    lengths = draw(arrays(np.float64, (n, N_KEYPOINTS), elements=st.floats(0.05, 0.6)))
    angles = draw(arrays(np.float64, (n,), elements=st.floats(-np.pi, np.pi)))
    origin = draw(arrays(np.float64, (n, 1, 3), elements=st.floats(-3.0, 3.0)))
    directions = TEMPLATE + noise  # the root's direction is never used
    directions[:, NON_ROOT] /= np.linalg.norm(directions[:, NON_ROOT], axis=-1, keepdims=True)
    K = forward_kinematics(directions, lengths)
    c, s = np.cos(angles)[:, None], np.sin(angles)[:, None]
    x, y = K[..., 0].copy(), K[..., 1].copy()
    K[..., 0], K[..., 1] = c * x - s * y, s * x + c * y
    return K + origin


def non_degenerate(K: np.ndarray) -> bool:
    """Shoulders apart on XOY, no short bone, a spread on every axis (the properties' domain)."""
    shoulders = np.hypot(*np.moveaxis(K[..., L, :2] - K[..., R, :2], -1, 0))
    extent = K.max(axis=-2) - K.min(axis=-2)
    return bool((shoulders > 0.01).all() and (bone_lengths(K)[..., NON_ROOT] > 0.01).all()
                and (extent > 0.01).all())


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def pose(seed: int = 0, n: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    directions = TEMPLATE + rng.uniform(-0.5, 0.5, size=(n, N_KEYPOINTS, 3))
    directions[:, NON_ROOT] /= np.linalg.norm(directions[:, NON_ROOT], axis=-1, keepdims=True)
    K = forward_kinematics(directions, rng.uniform(0.1, 0.5, size=(n, N_KEYPOINTS)))
    K += rng.uniform(-1, 1, size=(n, 1, 3))
    assert non_degenerate(K)
    return K


# --- properties -------------------------------------------------------------------------------

@settings(max_examples=200, deadline=None)
@given(poses_batch())
def test_rotation_levels_shoulders_left_on_positive_x(K) -> None:
    assume(non_degenerate(K))
    K_rot, theta, flags = rotate(K)
    np.testing.assert_allclose(K_rot[:, L, 1], K_rot[:, R, 1], atol=1e-9)
    assert (K_rot[:, L, 0] > K_rot[:, R, 0]).all()
    np.testing.assert_array_equal(K_rot[..., 2], K[..., 2])  # about z: heights untouched
    assert (flags == 0).all()
    assert ((theta > -np.pi - 1e-12) & (theta <= np.pi + 1e-12)).all()
    # a rotation: each frame is R_z(theta) K, and unrotate undoes it
    for i in range(len(K)):
        np.testing.assert_allclose(K_rot[i], K[i] @ rot_z(theta[i]).T, atol=1e-12)
    np.testing.assert_allclose(unrotate(K_rot, theta), K, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(
    poses_batch(),
    arrays(np.float64, (3,), elements=st.floats(-5, 5)),
    st.floats(0.1, 10.0),
    st.floats(-np.pi, np.pi),
)
def test_vector_normalisation_is_invariant_to_translation_scale_and_z_rotation(
        K, shift, scale, angle) -> None:
    assume(non_degenerate(K))
    moved = scale * K @ rot_z(angle).T + shift
    reference = normalize_frames(K, "vector")
    np.testing.assert_allclose(normalize_frames(moved, "vector").features, reference.features,
                               atol=1e-6)
    assert reference.valid.all()


@settings(max_examples=200, deadline=None)
@given(poses_batch())
def test_vectors_are_unit_and_belly_is_zero(K) -> None:
    assume(non_degenerate(K))
    V, flags = normalize_vector(K)
    lengths = np.linalg.norm(V, axis=-1)
    np.testing.assert_allclose(lengths[:, NON_ROOT], 1.0, atol=1e-12)
    np.testing.assert_array_equal(V[:, BELLY], 0.0)
    assert (flags == 0).all()


@settings(max_examples=200, deadline=None)
@given(poses_batch())
def test_vector_inverse_with_measured_lengths_reproduces_pose_up_to_translation(K) -> None:
    assume(non_degenerate(K))
    V, _ = normalize_vector(K)
    rebuilt = vectors_to_coordinates(V, bone_lengths(K))
    np.testing.assert_allclose(rebuilt, K - K[:, BELLY : BELLY + 1], atol=1e-5)
    np.testing.assert_array_equal(rebuilt[:, BELLY], 0.0)


@settings(max_examples=200, deadline=None)
@given(poses_batch())
def test_individual_normalisation_lies_in_unit_cube_and_spans_it(K) -> None:
    assume(non_degenerate(K))
    for dtype in (np.float64, np.float32):
        Kn, flags = normalize_individual(K.astype(dtype))
        assert Kn.dtype == dtype
        assert Kn.min() >= 0.0 and Kn.max() <= 1.0
        np.testing.assert_allclose(Kn.min(axis=-2), 0.0, atol=1e-6)
        np.testing.assert_allclose(Kn.max(axis=-2), 1.0, atol=1e-6)
        assert (flags == 0).all()


@settings(max_examples=200, deadline=None)
@given(poses_batch(), st.sampled_from([np.float64, np.float32]))
def test_global_normalisation_of_training_frames_lies_in_unit_cube(K, dtype) -> None:
    assume(non_degenerate(K))
    K_rot, _, _ = rotate(K.astype(dtype))
    stats = compute_global_stats(K_rot)
    Kn, flags = normalize_global(K_rot, stats)
    assert Kn.min() >= 0.0 and Kn.max() <= 1.0
    assert (flags == 0).all()
    np.testing.assert_allclose(denormalize_global(Kn, stats), K_rot,
                               atol=1e-12 if dtype == np.float64 else 1e-5)


# --- examples and edge cases ------------------------------------------------------------------

def test_rotation_angle_follows_eq_1_convention() -> None:
    """Left shoulder straight behind the right (+y): turning clockwise by 90 degrees fixes it."""
    K = pose()[0]
    K[R] = [0.0, 0.0, 1.0]
    K[L] = [0.0, 0.4, 1.0]
    K_rot, theta, _ = rotate(K)
    assert theta == pytest.approx(-np.pi / 2)
    np.testing.assert_allclose(K_rot[L] - K_rot[R], [0.4, 0.0, 0.0], atol=1e-12)
    # already level and left at +x: theta 0, unchanged
    level, theta0, _ = rotate(K_rot)
    assert theta0 == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(level, K_rot, atol=1e-12)


def test_non_finite_frame_is_zeroed_and_flagged_neighbours_untouched() -> None:
    K = pose(1, n=3)
    bad = K.copy()
    bad[1, SKELETON.index("left_wrist"), 0] = np.nan
    bad[2, SKELETON.index("neck"), 2] = np.inf
    for method in nz.METHODS:
        stats = compute_global_stats(rotate(K)[0])
        out = normalize_frames(bad, method, stats)
        ref = normalize_frames(K[:1], method, stats)
        assert np.isfinite(out.features).all()
        np.testing.assert_array_equal(out.features[1:], 0.0)
        np.testing.assert_array_equal(out.theta[1:], 0.0)
        np.testing.assert_allclose(out.features[0], ref.features[0])
        # the zeroed frame trips no method flag: NON_FINITE alone says what happened
        assert out.flags.tolist() == [0, Flag.NON_FINITE, Flag.NON_FINITE]
        assert out.valid.tolist() == [True, False, False]


def test_huge_finite_values_are_not_mistaken_for_non_finite() -> None:
    K = pose(2, n=2).astype(np.float32)
    K[1] *= 3e37  # the frame's sum overflows float32; every value is finite
    _, flags = normalize_individual(K)
    assert not (flags & Flag.NON_FINITE).any()


def test_coincident_shoulders_leave_frame_unrotated_and_flagged() -> None:
    K = pose(3)[0]
    K[R] = K[L] + [0.0, 0.0, 0.3]  # one straight above the other: no XOY direction
    K_rot, theta, flags = rotate(K)
    assert theta == 0.0
    np.testing.assert_array_equal(K_rot, K)
    assert flags == Flag.COINCIDENT_SHOULDERS


def test_zero_length_bone_gives_zero_vector_and_flag() -> None:
    K = pose(4)[0]
    wrist, elbow = SKELETON.index("left_wrist"), SKELETON.index("left_elbow")
    K[wrist] = K[elbow]
    V, flags = normalize_vector(K)
    np.testing.assert_array_equal(V[wrist], 0.0)
    assert flags == Flag.ZERO_LENGTH_BONE
    others = NON_ROOT.copy()
    others[wrist] = False
    np.testing.assert_allclose(np.linalg.norm(V[others], axis=-1), 1.0)
    # the inverse puts the wrist on the elbow
    rebuilt = vectors_to_coordinates(V, bone_lengths(K))
    np.testing.assert_allclose(rebuilt[wrist], rebuilt[elbow])


def test_flat_axis_in_individual_normalisation_is_zero_and_flagged() -> None:
    K = pose(5)[0]
    K[:, 1] = 0.25  # all keypoints at the same depth
    Kn, flags = normalize_individual(K)
    np.testing.assert_array_equal(Kn[:, 1], 0.0)
    assert flags == Flag.ZERO_RANGE
    assert Kn[:, 0].max() == 1.0 and Kn[:, 2].max() == 1.0


def test_low_visibility_flags_gesture_keypoints_only() -> None:
    K = pose(6, n=3)
    vis = np.ones((3, N_KEYPOINTS))
    vis[1, SKELETON.index("left_hip")] = 0.1  # seated behind a desk: not a gesture keypoint
    vis[2, SKELETON.index("right_wrist")] = 0.3
    out = normalize_frames(K, "vector", visibility=vis)
    assert out.flags.tolist() == [0, 0, Flag.LOW_VISIBILITY]
    strict = normalize_frames(K, "vector", visibility=vis,
                              config=NormalizeConfig(visibility_keypoints=tuple(SKELETON.names)))
    assert strict.flags.tolist() == [0, Flag.LOW_VISIBILITY, Flag.LOW_VISIBILITY]
    np.testing.assert_array_equal(out.features, strict.features)  # values computed as usual


def test_off_training_frames_may_leave_unit_cube() -> None:
    train = rotate(pose(7, n=4))[0]
    stats = compute_global_stats(train)
    bigger = rotate(2.0 * pose(7, n=4))[0]
    Kn, flags = normalize_global(bigger, stats)
    assert Kn.max() > 1.0 or Kn.min() < 0.0  # not clipped
    assert (flags == 0).all()  # and not flagged


def test_blocks_give_the_same_answer_as_one_pass(monkeypatch) -> None:
    K = pose(8, n=50)
    K[17, 0, 0] = np.nan
    whole = [normalize_frames(K, m, compute_global_stats(rotate(K)[0])) for m in nz.METHODS]
    monkeypatch.setattr(nz, "CHUNK_FRAMES", 7)
    blocks = [normalize_frames(K, m, compute_global_stats(rotate(K)[0])) for m in nz.METHODS]
    for a, b in zip(whole, blocks, strict=True):
        np.testing.assert_array_equal(a.features, b.features)
        np.testing.assert_array_equal(a.theta, b.theta)
        np.testing.assert_array_equal(a.flags, b.flags)


def test_leading_axes_and_dtypes_are_kept() -> None:
    K = pose(9, n=6).reshape(2, 3, N_KEYPOINTS, 3).astype(np.float32)
    K_rot, theta, flags = rotate(K)
    assert K_rot.shape == K.shape and theta.shape == (2, 3) and flags.shape == (2, 3)
    assert K_rot.dtype == np.float32 and theta.dtype == np.float32
    single = rotate(K[1, 2])
    np.testing.assert_allclose(K_rot[1, 2], single[0])
    assert rotate(K[1, 2].astype(np.float64))[0].dtype == np.float64


def test_default_bone_lengths_rebuild_a_plausible_avatar() -> None:
    V, _ = normalize_vector(pose(10))
    avatar = vectors_to_coordinates(V)
    np.testing.assert_allclose(bone_lengths(avatar)[0], DEFAULT_BONE_LENGTHS, atol=1e-12)
    assert DEFAULT_BONE_LENGTHS[BELLY] == 0.0
    mirror = SKELETON.mirror_indices
    np.testing.assert_array_equal(DEFAULT_BONE_LENGTHS, DEFAULT_BONE_LENGTHS[mirror])


def test_vectors_to_coordinates_rescales_approximate_model_output() -> None:
    K = pose(11)
    V, _ = normalize_vector(K)
    noisy = V * 1.3  # a model's output is only roughly unit length
    np.testing.assert_allclose(vectors_to_coordinates(noisy, bone_lengths(K)),
                               K - K[:, BELLY : BELLY + 1], atol=1e-12)


def test_errors_name_the_problem() -> None:
    with pytest.raises(InputError, match=r"\(\.\.\., 12, 3\)"):
        rotate(np.zeros((5, 11, 3)))
    with pytest.raises(InputError, match="lengths"):
        vectors_to_coordinates(np.zeros((12, 3)), np.ones(11))
    with pytest.raises(ConfigError, match="GlobalStats"):
        normalize_frames(pose(), "global")
    with pytest.raises(ConfigError, match="unknown"):
        normalize_frames(pose(), "zscore")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="k_max > k_min"):
        GlobalStats((0.0, 0.0, 0.0), (1.0, 0.0, 1.0))
    with pytest.raises(InputError, match="no usable training frame"):
        compute_global_stats(np.full((2, 12, 3), np.nan))
    with pytest.raises(InputError, match="flat"):
        compute_global_stats(np.zeros((2, 12, 3)))
    with pytest.raises(ConfigError):
        NormalizeConfig(min_visibility=1.5)
    with pytest.raises(KeyError, match="known"):
        NormalizeConfig(visibility_keypoints=("left_knee",))


def test_stats_are_float32_safe_bounds() -> None:
    """Stored as float32, the stats must still enclose every float64 training value."""
    K = rotate(pose(12, n=5))[0]
    stats = compute_global_stats(K)
    k_min32 = np.array(stats.k_min, dtype=np.float32).astype(np.float64)
    k_max32 = np.array(stats.k_max, dtype=np.float32).astype(np.float64)
    assert (k_min32 <= K.min(axis=(0, 1))).all() and (k_max32 >= K.max(axis=(0, 1))).all()
    np.testing.assert_array_equal(k_min32, stats.k_min)  # exactly representable
