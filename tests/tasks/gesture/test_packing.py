"""Packing 36-D frames into 360-D steps (paper V) and back."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from storage_schemas.core.errors import InputError
from storage_schemas.core.skeleton import FRAME_DIM, FRAMES_PER_STEP, MAX_STEPS, STEP_DIM
from tasks.gesture.packing import pack_steps, unpack_steps

values = st.floats(-10, 10, allow_nan=False, width=32)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, MAX_STEPS * FRAMES_PER_STEP).flatmap(
    lambda t: arrays(np.float32, (t, FRAME_DIM), elements=values)))
def test_round_trip(frames) -> None:
    steps, mask = pack_steps(frames)
    assert steps.shape == (MAX_STEPS, STEP_DIM) and steps.dtype == np.float32
    assert mask.shape == (MAX_STEPS,) and mask.dtype == bool
    n_steps = -(-len(frames) // FRAMES_PER_STEP)
    assert mask.tolist() == [i < n_steps for i in range(MAX_STEPS)]
    back = unpack_steps(steps, mask)
    assert back.shape == (n_steps * FRAMES_PER_STEP, FRAME_DIM)
    np.testing.assert_array_equal(back[: len(frames)], frames)
    np.testing.assert_array_equal(back[len(frames):], 0.0)  # padding of the last step
    np.testing.assert_array_equal(steps[~mask], 0.0)


def test_layout_is_frame_after_frame() -> None:
    frames = np.arange(25 * FRAME_DIM, dtype=np.float32).reshape(25, FRAME_DIM)
    steps, mask = pack_steps(frames)
    assert mask.tolist() == [True, True, True, False, False, False, False]
    # step 1 holds frames 10..19, frame 13 at offset 3 * 36
    np.testing.assert_array_equal(steps[1, 3 * FRAME_DIM: 4 * FRAME_DIM], frames[13])
    np.testing.assert_array_equal(steps[2, 5 * FRAME_DIM:], 0.0)


def test_other_step_shapes() -> None:
    frames = np.ones((9, FRAME_DIM))
    steps, mask = pack_steps(frames, max_steps=3, frames_per_step=4)
    assert steps.shape == (3, 4 * FRAME_DIM) and mask.tolist() == [True, True, True]
    assert unpack_steps(steps, mask).shape == (12, FRAME_DIM)


def test_errors_name_the_problem() -> None:
    with pytest.raises(InputError, match="do not fit"):
        pack_steps(np.zeros((71, FRAME_DIM)))
    with pytest.raises(InputError, match=r"\(T, 36\)"):
        pack_steps(np.zeros((10, 35)))
    with pytest.raises(InputError, match="NaN"):
        pack_steps(np.full((3, FRAME_DIM), np.nan))
    with pytest.raises(InputError, match="prefix"):
        unpack_steps(np.zeros((MAX_STEPS, STEP_DIM)), np.array([1, 0, 1, 0, 0, 0, 0], bool))
    with pytest.raises(InputError, match="mask"):
        unpack_steps(np.zeros((MAX_STEPS, STEP_DIM)), np.ones(3, bool))
