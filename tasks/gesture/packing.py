"""Feature packing (paper V): 36-D frames -> 360-D steps of 10 frames, at most 7, with a mask.

A frame is one flattened (12, 3) keypoint matrix in `SKELETON.names` order (36 floats). Ten
consecutive frames (0.4 s at 25 fps, about one spoken word) are concatenated frame after frame
into one 360-D step, so ``steps[s, 36 * f : 36 * (f + 1)]`` is frame ``10 * s + f``. Up to
`MAX_STEPS` steps form one sample (70 frames / 7 words, paper VI-A). Missing steps are zeros
with ``mask = False``; a last step with fewer than 10 frames is zero-padded at its end and counts
as present (``mask = True``), so `unpack_steps` returns ``n_steps * 10`` frames whose tail may be
those padding zeros.
"""

from __future__ import annotations

import numpy as np

from storage_schemas.core.errors import InputError
from storage_schemas.core.skeleton import FRAME_DIM, FRAMES_PER_STEP, MAX_STEPS


def pack_steps(
    frames: np.ndarray, max_steps: int = MAX_STEPS, frames_per_step: int = FRAMES_PER_STEP
) -> tuple[np.ndarray, np.ndarray]:
    """(T, 36) frames -> (max_steps, 36 * frames_per_step) float32 steps and (max_steps,) mask."""
    frames = np.asarray(frames)
    if frames.ndim != 2 or frames.shape[1] != FRAME_DIM:
        raise InputError(f"frames must have shape (T, {FRAME_DIM}), got {frames.shape}")
    if max_steps < 1 or frames_per_step < 1:
        raise InputError(
            f"max_steps and frames_per_step must be >= 1, got {max_steps}, {frames_per_step}"
        )
    capacity = max_steps * frames_per_step
    if len(frames) > capacity:
        raise InputError(
            f"{len(frames)} frames do not fit {max_steps} steps of {frames_per_step} frames "
            f"({capacity} frames): cut the window before packing"
        )
    if not np.isfinite(frames).all():
        raise InputError("frames hold NaN/inf: normalise them first (tasks.gesture.normalize "
                         "flags and "
                         "zeroes degenerate frames)")
    padded = np.zeros((capacity, FRAME_DIM), dtype=np.float32)
    padded[: len(frames)] = frames
    n_steps = -(-len(frames) // frames_per_step)  # ceil
    mask = np.arange(max_steps) < n_steps
    return padded.reshape(max_steps, frames_per_step * FRAME_DIM), mask


def unpack_steps(steps: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(S, 36 * k) steps + (S,) mask -> (n_steps * k, 36) frames of the leading present steps."""
    steps = np.asarray(steps)
    mask = np.asarray(mask, dtype=bool)
    if steps.ndim != 2 or steps.shape[1] % FRAME_DIM or mask.shape != steps.shape[:1]:
        raise InputError(
            f"steps must have shape (S, 36 * k) with a mask of shape (S,), got {steps.shape} "
            f"and {mask.shape}"
        )
    n_steps = int(mask.sum())
    if not mask[:n_steps].all():
        raise InputError(f"mask {mask.tolist()} must be True for a prefix of the steps only")
    return steps[:n_steps].reshape(-1, FRAME_DIM)
