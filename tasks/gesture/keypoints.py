"""MediaPipe's 33 pose landmarks -> the paper's 12 keypoints, and the one coordinate convention.

Coordinate frames
-----------------
MediaPipe world landmarks (metres, origin between the hips), checked on real photos (the
skimage astronaut and messi5, docs/design.md; re-checked by tests/tasks/gesture/test_keypoints.py):

* x points to the image's right: a person facing the camera has the LEFT shoulder at larger x;
* y points DOWN: the nose is ~0.6 m above the hips, i.e. at y ~ -0.6;
* z points AWAY from the camera: the nose has smaller z than the shoulders.

The paper's frame (IV-D, eq. 1-2) has z UP and rotates about z. We map MediaPipe's (x, y, z) to
the paper's (x, z, -y):

* paper x = MediaPipe x  (towards the image's right, the facing person's left),
* paper y = MediaPipe z  (depth, away from the camera),
* paper z = -MediaPipe y (up).

This is a proper rotation (determinant +1, a quarter turn about x), so handedness, lengths and
angles are preserved; rotation about the paper's z is then a turn about the vertical axis.

Keypoints (docs/design.md "33 landmarks -> 12 keypoints")
-----------------------------------------------------
Direct: shoulders, elbows, wrists, hips. Derived (Human3.6M style), with S = shoulder mid,
H = hip mid, M = mouth mid, E = eye mid:
``chest = S + (M-S)/4``, ``neck = S + 3(M-S)/4``, ``belly = (S+H)/2``,
``head_top = E + 1.5(E-M)``. Every keypoint is an affine combination of landmarks (weights sum
to 1), so the same weights hold for 2D pixel coordinates and for 3D metres, and the mapping
commutes with any rigid motion or uniform scaling. A derived keypoint's visibility is the
minimum of its source landmarks' visibilities (it is no more certain than its weakest source).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from storage_schemas.core.errors import InputError
from storage_schemas.core.skeleton import N_KEYPOINTS, SKELETON

# MediaPipe Pose landmark names, in MediaPipe's index order (PoseLandmark enum).
MEDIAPIPE_LANDMARKS: tuple[str, ...] = (
    "nose",
    "left_eye_inner",
    "left_eye",
    "left_eye_outer",
    "right_eye_inner",
    "right_eye",
    "right_eye_outer",
    "left_ear",
    "right_ear",
    "mouth_left",
    "mouth_right",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_pinky",
    "right_pinky",
    "left_index",
    "right_index",
    "left_thumb",
    "right_thumb",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
    "left_heel",
    "right_heel",
    "left_foot_index",
    "right_foot_index",
)
N_LANDMARKS = len(MEDIAPIPE_LANDMARKS)  # 33


def landmark_index(name: str) -> int:
    """Index of a MediaPipe landmark by name."""
    try:
        return MEDIAPIPE_LANDMARKS.index(name)
    except ValueError:
        raise KeyError(f"unknown MediaPipe landmark {name!r}") from None


def _mid(a: str, b: str) -> dict[str, float]:
    return {a: 0.5, b: 0.5}


def _combine(*terms: tuple[float, Mapping[str, float]]) -> dict[str, float]:
    """Sum of weight * (landmark combination); zero weights are dropped."""
    out: dict[str, float] = {}
    for weight, combo in terms:
        for name, w in combo.items():
            out[name] = out.get(name, 0.0) + weight * w
    return {name: w for name, w in out.items() if w != 0.0}


_S = _mid("left_shoulder", "right_shoulder")
_H = _mid("left_hip", "right_hip")
_M = _mid("mouth_left", "mouth_right")
_E = _mid("left_eye", "right_eye")

# Each paper keypoint as landmark weights (docs/design.md formulas expanded; each sums to 1).
KEYPOINT_RECIPES: dict[str, dict[str, float]] = {
    "belly": _combine((0.5, _S), (0.5, _H)),
    "chest": _combine((0.75, _S), (0.25, _M)),  # S + (M - S) / 4
    "neck": _combine((0.25, _S), (0.75, _M)),  # S + 3 (M - S) / 4
    "head_top": _combine((2.5, _E), (-1.5, _M)),  # E + 1.5 (E - M)
    **{
        name: {name: 1.0}
        for name in (
            "left_shoulder",
            "left_elbow",
            "left_wrist",
            "right_shoulder",
            "right_elbow",
            "right_wrist",
            "left_hip",
            "right_hip",
        )
    },
}


def _recipe_matrix() -> tuple[np.ndarray, np.ndarray]:
    """(12, 33) weights and (12, 33) source mask, rows in SKELETON.names order."""
    weights = np.zeros((N_KEYPOINTS, N_LANDMARKS), dtype=np.float64)
    for row, name in enumerate(SKELETON.names):
        for landmark, w in KEYPOINT_RECIPES[name].items():
            weights[row, landmark_index(landmark)] = w
    return weights, weights != 0.0


_WEIGHTS, _SOURCES = _recipe_matrix()


def landmarks_to_keypoints(
    landmarks: np.ndarray, visibility: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(..., 33, C) landmarks + (..., 33) visibility -> (..., 12, C) keypoints, (..., 12) vis.

    C is 2 (image coordinates) or 3 (world metres). Keypoints follow `SKELETON.names`. NaN in a
    source landmark yields NaN in the keypoints built from it (flagged later by
    `tasks.gesture.normalize`); the dtype is float32 for float32 input, float64 otherwise.
    """
    landmarks = np.asarray(landmarks)
    visibility = np.asarray(visibility)
    if landmarks.ndim < 2 or landmarks.shape[-2] != N_LANDMARKS or landmarks.shape[-1] not in (
        2,
        3,
    ):
        raise InputError(
            f"landmarks must have shape (..., {N_LANDMARKS}, 2|3), got {landmarks.shape}; "
            "pass MediaPipe pose landmarks in PoseLandmark order"
        )
    if visibility.shape != landmarks.shape[:-1]:
        raise InputError(
            f"visibility must have shape {landmarks.shape[:-1]} to match landmarks "
            f"{landmarks.shape}, got {visibility.shape}"
        )
    dtype = np.float32 if landmarks.dtype == np.float32 else np.float64
    keypoints = np.matmul(_WEIGHTS.astype(dtype), landmarks.astype(dtype, copy=False))
    # min over each keypoint's sources: (..., 1, 33) masked by (12, 33) -> (..., 12)
    vis = visibility.astype(dtype, copy=False)[..., None, :]
    masked = np.where(_SOURCES, vis, np.inf)
    return keypoints, masked.min(axis=-1)


# Rows map MediaPipe (x, y, z) to paper (x, z, -y); see the module docstring.
MEDIAPIPE_TO_PAPER = np.array(
    [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]], dtype=np.float64
)


def mediapipe_world_to_paper(xyz: np.ndarray) -> np.ndarray:
    """MediaPipe world coordinates (..., 3) -> the paper's frame (x, z, -y), z up."""
    xyz = np.asarray(xyz)
    if xyz.shape[-1:] != (3,):
        raise InputError(f"world coordinates must have shape (..., 3), got {xyz.shape}")
    out = np.empty_like(xyz, dtype=np.result_type(xyz.dtype, np.float32))
    out[..., 0] = xyz[..., 0]
    out[..., 1] = xyz[..., 2]
    out[..., 2] = -xyz[..., 1]
    return out
