"""Eq. (3) loss, L (eq. 4), S_c (eq. 5) and the per-keypoint-vector metrics of Table IV."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from models.losses import per_sample_loss, seq2seq_loss
from models.metrics import cosine_per_sample, keypoint_view, per_keypoint_losses, score
from storage_schemas.core.skeleton import N_KEYPOINTS, SKELETON
from tasks.gesture.packing import pack_steps


def _mask(lengths, steps=7):
    return torch.arange(steps).unsqueeze(0) < torch.tensor(lengths).unsqueeze(1)


def test_loss_is_the_mean_euclidean_norm_of_valid_step_errors_not_squared():
    target = torch.zeros(1, 7, 360)
    pred = torch.zeros(1, 7, 360)
    pred[0, 0, 0] = 3.0
    pred[0, 0, 1] = 4.0  # step 1 error norm 5
    pred[0, 1, 5] = 1.0  # step 2 error norm 1
    pred[0, 2:, :] = 50.0  # padding: ignored
    mask = _mask([2])
    assert per_sample_loss(pred, target, mask).item() == pytest.approx(3.0)  # (5 + 1) / 2
    assert per_sample_loss(2 * pred, target, mask).item() == pytest.approx(6.0)  # linear


def test_batch_loss_is_the_mean_of_per_sample_losses_eq4():
    g = torch.Generator().manual_seed(0)
    pred, target = torch.rand(3, 7, 360, generator=g), torch.rand(3, 7, 360, generator=g)
    mask = _mask([7, 2, 1])
    per_sample = per_sample_loss(pred, target, mask)
    assert seq2seq_loss(pred, target, mask).item() == pytest.approx(per_sample.mean().item())
    expected = torch.linalg.vector_norm(pred[1, :2] - target[1, :2], dim=-1).mean()
    assert per_sample[1].item() == pytest.approx(expected.item(), rel=1e-6)


def test_cosine_is_over_the_flattened_valid_steps_of_one_sample():
    g = torch.Generator().manual_seed(1)
    target = torch.rand(1, 7, 360, generator=g)
    mask = _mask([3])
    assert cosine_per_sample(target, target, mask).item() == pytest.approx(1.0)
    assert cosine_per_sample(2.5 * target, target, mask).item() == pytest.approx(1.0)
    assert cosine_per_sample(-target, target, mask).item() == pytest.approx(-1.0)
    pred = target.clone()
    pred[0, 3:] = -9.0  # padded steps do not count
    assert cosine_per_sample(pred, target, mask).item() == pytest.approx(1.0)
    b = target[0, :3].flatten().double()
    other = target.clone()
    other[0, 1] = torch.rand(360, generator=g)
    a = other[0, :3].flatten().double()
    expected = float(a @ b / (a.norm() * b.norm()))
    assert cosine_per_sample(other, target, mask).item() == pytest.approx(expected)


def test_cosine_is_undefined_for_a_zero_vector_and_left_out_of_S_c():
    pred = torch.ones(2, 7, 360)
    target = torch.ones(2, 7, 360)
    target[1] = 0.0
    scores = score(pred, target, _mask([7, 7]), N_KEYPOINTS)
    assert scores.S_c == pytest.approx(1.0) and scores.undefined_cosines == 1
    assert math.isnan(cosine_per_sample(pred, target, _mask([7, 7]))[1].item())


def test_keypoint_view_matches_the_packing_layout():
    frames = np.arange(15 * 36, dtype=np.float32).reshape(15, 36)
    steps, mask = pack_steps(frames)
    view = keypoint_view(torch.from_numpy(steps)[None], N_KEYPOINTS)  # (1, 7, 10, 12, 3)
    wrist = SKELETON.index("left_wrist")
    frame = 12  # step 1, frame 2 within it
    np.testing.assert_array_equal(view[0, 1, 2, wrist].numpy(),
                                  frames[frame].reshape(12, 3)[wrist])
    assert mask.tolist() == [True, True] + [False] * 5


def test_per_keypoint_metrics_isolate_the_keypoint_that_is_wrong():
    target = torch.rand(2, 7, 360, generator=torch.Generator().manual_seed(3))
    pred = target.clone()
    view = keypoint_view(pred, N_KEYPOINTS)
    wrist = SKELETON.index("right_wrist")
    view[..., wrist, 1] += 0.5  # every frame's right wrist y is off by 0.5
    mask = _mask([7, 4])
    per_keypoint = per_keypoint_losses(pred, target, mask, N_KEYPOINTS)  # (2, 12)
    expected = math.sqrt(10 * 0.25)  # 10 frames x 0.5 error in one coordinate per step
    torch.testing.assert_close(per_keypoint[:, wrist], torch.full((2,), expected),
                               rtol=1e-5, atol=1e-5)
    others = [j for j in range(12) if j != wrist]
    assert torch.count_nonzero(per_keypoint[:, others]) == 0
    scores = score(pred, target, mask, N_KEYPOINTS)
    assert scores.keypoint_S_c[wrist] < 1.0
    assert scores.keypoint_S_c[SKELETON.index("head_top")] == pytest.approx(1.0)
    # the whole-step error is the norm over the 12 keypoint errors
    overall = scores.L
    assert overall == pytest.approx(expected, rel=1e-5)


def test_score_rejects_mismatched_shapes_and_empty_sets():
    with pytest.raises(ValueError, match="shapes differ"):
        score(torch.zeros(1, 7, 360), torch.zeros(2, 7, 360), _mask([1]), N_KEYPOINTS)
    with pytest.raises(ValueError, match="no samples"):
        score(torch.zeros(0, 7, 360), torch.zeros(0, 7, 360), torch.zeros(0, 7, dtype=bool),
              N_KEYPOINTS)
