"""Tiny synthetic, learnable `samples` tables for model/training tests (no other stage needed).

The rule is fixed and simple so a small model learns it in a few hundred steps:
- every word of a small vocabulary has a random 360-D vector and a "gesture" pose (12 x 3);
- the speaker holds the pose of the sentence's LAST word over all valid steps, plus a small
  ramp that differs per step (speaking: that is the target);
- listening: the speaker's steps are the input; the listener's target is their exact mirror
  image in the method's representation (tasks.learning.evaluate.mirror_steps), so the mimicry
  baseline is perfect there and the model can learn the same mapping.
Videos v0-v3 are train, v4 val, v5 test.
"""

from __future__ import annotations

import numpy as np

from models.seq2seq import Seq2SeqConfig
from storage_schemas import io
from storage_schemas.core.settings import Settings
from storage_schemas.core.skeleton import (
    FPS,
    FRAMES_PER_STEP,
    MAX_STEPS,
    N_KEYPOINTS,
    SKELETON,
    WORD_DIM,
)

WORD_MODEL_ID = "synthetic"  # the word model the samples name (write_word_model saves it)
VOCAB = ("hello", "you", "big", "me", "what", "yes")
SPLIT_OF_VIDEO = {"v0": "train", "v1": "train", "v2": "train", "v3": "train", "v4": "val",
                  "v5": "test"}


def paper_sized(hidden_size: int = 360, num_layers: int = 1) -> Seq2SeqConfig:
    """A model config with the samples' sizes (360-D words and steps, 7 steps)."""
    return Seq2SeqConfig(word_dim=WORD_DIM, step_dim=FRAMES_PER_STEP * N_KEYPOINTS * 3,
                         max_steps=MAX_STEPS, hidden_size=hidden_size, num_layers=num_layers)


def _word_tables(seed: int = 7) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    vectors = rng.normal(0, 0.5, (len(VOCAB), WORD_DIM)).astype(np.float32)
    poses = rng.uniform(0.2, 0.8, (len(VOCAB), N_KEYPOINTS, 3)).astype(np.float32)
    return vectors, poses


def mirror_pose(pose: np.ndarray, method: str) -> np.ndarray:
    """(..., 12, 3): swap left/right keypoints and reflect x (-x for vector, else 1 - x)."""
    mirrored = pose[..., SKELETON.mirror_indices, :].copy()
    mirrored[..., 0] = -mirrored[..., 0] if method == "vector" else 1.0 - mirrored[..., 0]
    return mirrored


def _steps(poses: np.ndarray, n_steps: int) -> np.ndarray:
    """(n, 12, 3) one pose per step -> (7, 360) steps, each with a per-step offset."""
    steps = np.zeros((MAX_STEPS, FRAMES_PER_STEP, N_KEYPOINTS, 3), np.float32)
    offset = np.linspace(-0.1, 0.1, MAX_STEPS, dtype=np.float32)[:n_steps, None, None, None]
    steps[:n_steps] = poses[:n_steps, None] + offset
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
        held = np.repeat(poses[word_ids[-1:]], n, axis=0)  # (n, 12, 3)
        speaker = _steps(held, n)
        if kind == "speaking":
            inputs, target = None, speaker
        else:
            inputs = speaker
            frames = speaker.reshape(MAX_STEPS, FRAMES_PER_STEP, N_KEYPOINTS, 3)
            target = np.zeros_like(frames)
            target[:n] = mirror_pose(frames[:n], method)
            target = target.reshape(MAX_STEPS, -1)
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
            "word_model_id": WORD_MODEL_ID,
        })
    return rows


def write_word_model(settings: Settings, show: str = "tiny") -> str:
    """Save the factory's word vectors as the word model the samples name (a served model
    carries them); returns its folder."""
    import dataclasses
    import json
    from pathlib import Path

    from gensim.models import KeyedVectors

    from storage_schemas import layout
    from tasks.learning import word_vectors

    folder = Path(layout.models_dir(settings, layout.WORD_VECTORS_DIR, WORD_MODEL_ID))
    if (folder / word_vectors.META_FILE).is_file():
        return str(folder)
    folder.mkdir(parents=True, exist_ok=True)
    lookup = KeyedVectors(WORD_DIM)
    lookup.add_vectors(list(VOCAB), _word_tables()[0])
    lookup.save(str(folder / word_vectors.VECTORS_FILE))
    meta = {"model_id": WORD_MODEL_ID, "show": show, "corpus_fingerprint": "synthetic",
            "vocab_size": len(VOCAB), "lookup_size": len(VOCAB), "n_sentences": 0,
            "n_tokens": 0, "train_videos": [v for v, s in SPLIT_OF_VIDEO.items() if s == "train"],
            "n_pretrained_overlap": 0,
            "config": dataclasses.asdict(word_vectors.WordVectorConfig())}
    (folder / word_vectors.META_FILE).write_text(json.dumps(meta))
    return str(folder)


def write_samples(settings: Settings, *, show: str = "tiny", kinds=("speaking", "listening"),
                  method: str = "vector", per_video: int = 16, seed: int = 0) -> None:
    """Write a small learnable samples table (and the word model it names) into the data root."""
    write_word_model(settings, show)
    for kind in kinds:
        for v, video in enumerate(SPLIT_OF_VIDEO):
            rows = make_rows(kind, method, show, video, per_video, seed + 100 * v)
            io.write_partition("samples", rows, settings, method=method, kind=kind, show=show,
                               video_id=video)


def write_words(settings: Settings, *, show: str = "tiny", kind: str = "speaking",
                method: str = "vector", per_video: int = 16, seed: int = 0,
                late: int = 0) -> None:
    """The `words` rows of `write_samples`' windows (same arguments): word j of a window is
    spoken in step j, or `late` steps later where that stays inside the window (the window
    keeps the same words either way)."""
    for v, video in enumerate(SPLIT_OF_VIDEO):
        rows, index = [], {}
        for sample in make_rows(kind, method, show, video, per_video, seed + 100 * v):
            n = sample["n_words"]
            for j, word in enumerate(sample["words"]):
                step = min(j + late, n - 1) if late else j
                mid = sample["start_s"] + (step + 0.5) * FRAMES_PER_STEP / FPS
                clip = sample["clip_id"]
                index[clip] = index.get(clip, -1) + 1
                rows.append({"show": show, "video_id": video, "clip_id": clip,
                             "word_index": index[clip], "word": word, "raw": word,
                             "start_s": mid - 0.1, "end_s": mid + 0.1,
                             "speaker": sample["speaker_role"], "source": "synth",
                             "approximate": False})
        io.write_partition("words", rows, settings, show=show, video_id=video)
