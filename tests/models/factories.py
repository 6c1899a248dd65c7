"""Tiny synthetic, learnable `samples` tables for model/training tests (no other stage needed).

The rule is fixed and simple so a small model learns it in a few hundred steps:
- every word of a small vocabulary has a random 360-D vector and a "gesture" pose (36-D);
- speaking: the target step i holds the pose of word i (10 identical frames, a small ramp);
- listening: the speaker's input step i is that speaker's pose for word i; the listener's
  target step is the mirror image of the speaker's step (the synth show's posture mirroring).
Videos v0-v3 are train, v4 val, v5 test.
"""

from __future__ import annotations

import numpy as np

from storage_schemas import io
from storage_schemas.skeleton import (
    FPS,
    FRAMES_PER_STEP,
    MAX_STEPS,
    N_KEYPOINTS,
    SKELETON,
    WORD_DIM,
)
from tasks.settings import Settings

VOCAB = ("hello", "you", "big", "me", "what", "yes")
SPLIT_OF_VIDEO = {"v0": "train", "v1": "train", "v2": "train", "v3": "train", "v4": "val",
                  "v5": "test"}


def _word_tables(seed: int = 7) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    vectors = rng.normal(0, 0.5, (len(VOCAB), WORD_DIM)).astype(np.float32)
    poses = rng.uniform(0.2, 0.8, (len(VOCAB), N_KEYPOINTS, 3)).astype(np.float32)
    return vectors, poses


def mirror_pose(pose: np.ndarray) -> np.ndarray:
    """(..., 12, 3) coordinates in [0, 1]: swap left/right keypoints and flip x about 0.5."""
    mirrored = pose[..., SKELETON.mirror_indices, :].copy()
    mirrored[..., 0] = 1.0 - mirrored[..., 0]
    return mirrored


def _steps(poses: np.ndarray, n_steps: int) -> np.ndarray:
    """(n, 12, 3) one pose per step -> (7, 360) steps with a small within-step ramp."""
    steps = np.zeros((MAX_STEPS, FRAMES_PER_STEP, N_KEYPOINTS, 3), np.float32)
    ramp = np.linspace(-0.02, 0.02, FRAMES_PER_STEP, dtype=np.float32)[:, None, None]
    steps[:n_steps] = poses[:n_steps, None] + ramp
    return steps.reshape(MAX_STEPS, -1)


def make_rows(kind: str, method: str, show: str, video: str, count: int, seed: int):
    vectors, poses = _word_tables()
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(count):
        n = int(rng.integers(1, MAX_STEPS + 1))
        word_ids = rng.integers(0, len(VOCAB), n)
        word_vectors = np.zeros((MAX_STEPS, WORD_DIM), np.float32)
        word_vectors[:n] = vectors[word_ids]
        mask = [j < n for j in range(MAX_STEPS)]
        speaker = _steps(poses[word_ids], n)
        if kind == "speaking":
            inputs, target = None, speaker
        else:
            inputs = speaker
            target = _steps(mirror_pose(poses[word_ids]), n)
        speaker_role = "host" if i % 2 == 0 else "guest"
        listener_role = "guest" if speaker_role == "host" else "host"
        rows.append({
            "method": method, "kind": kind, "show": show, "video_id": video,
            "sample_id": f"{video}-{kind}-{i:04d}", "clip_id": f"{video}-c{i // 10}",
            "start_frame": 70 * i, "start_s": 70 * i / FPS,
            "end_s": (70 * i + FRAMES_PER_STEP * n) / FPS, "split": SPLIT_OF_VIDEO[video],
            "speaker_role": speaker_role,
            "target_role": speaker_role if kind == "speaking" else listener_role,
            "words": [VOCAB[w] for w in word_ids], "n_words": n, "n_words_spoken": n,
            "n_steps": n,
            "word_vectors": word_vectors.ravel().tolist(), "word_mask": mask,
            "oov_mask": [False] * MAX_STEPS,
            "input_steps": None if inputs is None else inputs.ravel().tolist(),
            "target_steps": target.ravel().tolist(), "step_mask": mask,
            "word_model_id": "synthetic",
        })
    return rows


def write_samples(settings: Settings, *, show: str = "tiny", kinds=("speaking", "listening"),
                  method: str = "vector", per_video: int = 16, seed: int = 0) -> None:
    """Write a small learnable samples table into the settings' data root."""
    for kind in kinds:
        for v, video in enumerate(SPLIT_OF_VIDEO):
            rows = make_rows(kind, method, show, video, per_video, seed + 100 * v)
            io.write_partition("samples", rows, settings, method=method, kind=kind, show=show,
                               video_id=video)
