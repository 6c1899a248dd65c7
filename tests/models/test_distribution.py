"""Distribution metrics: Fréchet distance, diversity, speed/acceleration statistics, the FGD
autoencoder's shapes and masking."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from models.distribution import (
    distribution_scores,
    diversity,
    frechet_distance,
    gaussian_statistics,
    motion_statistics,
    speeds_and_accelerations,
    wasserstein_1d,
)
from models.fgd import AutoencoderConfig, MotionAutoencoder, features, windows_as_frames
from storage_schemas.core.skeleton import FPS, N_KEYPOINTS


def _mask(lengths, steps=7):
    return torch.arange(steps).unsqueeze(0) < torch.tensor(lengths).unsqueeze(1)


def test_frechet_distance_of_gaussians_matches_the_closed_form():
    mean_a, mean_b = torch.tensor([0.0, 0.0]), torch.tensor([3.0, 4.0])
    cov_a, cov_b = torch.diag(torch.tensor([1.0, 4.0])), torch.diag(torch.tensor([4.0, 1.0]))
    # diagonal covariances: ||mu||^2 + sum (sqrt(a) - sqrt(b))^2 = 25 + 1 + 1
    assert frechet_distance(mean_a, cov_a, mean_b, cov_b) == pytest.approx(27.0)
    assert frechet_distance(mean_a, cov_a, mean_a, cov_a) == pytest.approx(0.0, abs=1e-9)
    # a general pair against scipy's matrix square root
    from scipy import linalg

    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(200, 5)), rng.normal(size=(150, 5)) @ rng.normal(size=(5, 5))
    ma, ca = gaussian_statistics(torch.from_numpy(x))
    mb, cb = gaussian_statistics(torch.from_numpy(y))
    ca_n, cb_n = ca.numpy(), cb.numpy()
    root = linalg.sqrtm(ca_n @ cb_n).real
    expected = float(((ma - mb) ** 2).sum() + np.trace(ca_n + cb_n - 2 * root))
    assert frechet_distance(ma, ca, mb, cb) == pytest.approx(expected, rel=1e-6)


def test_diversity_is_the_mean_pairwise_step_distance_over_common_steps():
    steps = torch.zeros(3, 7, 360)
    steps[1, :, 0] = 3.0  # distance 3 to window 0 on every step
    steps[2, :2, 0] = 4.0  # window 2 has 2 valid steps; its padding must not count
    steps[2, 2:, 0] = 99.0
    mask = _mask([7, 7, 2])
    # pairs (0,1)=3, (0,2)=4, (1,2)=1; each counted twice -> mean 8/3
    assert diversity(steps, mask) == pytest.approx(8 / 3)
    one_gesture = torch.ones(4, 7, 360)
    assert diversity(one_gesture, _mask([7] * 4)) == pytest.approx(0, abs=1e-6)


def test_speed_and_acceleration_use_consecutive_valid_frames_only():
    frames = torch.zeros(1, 7, 10, N_KEYPOINTS, 3)
    t = torch.arange(70, dtype=torch.float32).reshape(7, 10) / FPS  # seconds
    frames[0, :, :, 0, 0] = 0.5 * t  # keypoint 0 moves at 0.5 units/s along x
    frames[0, :, :, 1, 1] = t ** 2  # keypoint 1 accelerates at 2 units/s^2 along y
    frames[0, 3:] = 7.0  # padding after 3 steps: never a jump
    steps = frames.reshape(1, 7, 360)
    speed, accel = speeds_and_accelerations(steps, _mask([3]), N_KEYPOINTS, FPS)
    assert speed.numel() == 29 * N_KEYPOINTS and accel.numel() == 28 * N_KEYPOINTS
    per_keypoint = speed.reshape(29, N_KEYPOINTS)
    assert torch.allclose(per_keypoint[:, 0], torch.full((29,), 0.5, dtype=torch.float64),
                          atol=1e-5)
    assert torch.allclose(accel.reshape(28, N_KEYPOINTS)[:, 1],
                          torch.full((28,), 2.0, dtype=torch.float64), atol=1e-3)
    assert per_keypoint[:, 2:].abs().max() == 0


def _random_walks(count: int, generator: torch.Generator, scale: float = 0.01):
    """(count, 7, 360) windows whose frames move smoothly (a random walk over 70 frames)."""
    frames = torch.cumsum(torch.randn(count, 70, 36, generator=generator) * scale, dim=1)
    return frames.reshape(count, 7, 360)


def test_motion_statistics_compare_with_the_truth_by_wasserstein_distance():
    g = torch.Generator().manual_seed(0)
    truth = _random_walks(8, g)
    mask = _mask([7] * 8)
    same = motion_statistics(truth, truth, mask, N_KEYPOINTS, FPS)
    assert same.speed_w1 == 0 and same.acceleration_w1 == 0 and same.speed_mean > 0
    first_frame = truth.reshape(8, 70, 36)[:, :1]
    still = first_frame.expand(-1, 70, -1).reshape(8, 7, 360)  # holds its first frame
    stats = motion_statistics(still, truth, mask, N_KEYPOINTS, FPS)
    assert stats.speed_mean == 0 and stats.acceleration_mean == 0
    assert stats.speed_w1 == pytest.approx(same.speed_mean, rel=0.05)
    assert wasserstein_1d(torch.tensor([0.0, 1.0]), torch.tensor([2.0, 3.0])) == pytest.approx(2)
    assert np.isnan(wasserstein_1d(torch.tensor([]), torch.tensor([1.0])))


def test_autoencoder_features_ignore_padded_steps():
    config = AutoencoderConfig(frame_dim=36, frames=70, latent_dim=8, channels=8)
    torch.manual_seed(0)
    model = MotionAutoencoder(config)
    steps = torch.rand(2, 7, 360)
    mask = _mask([3, 7])
    noisy = steps.clone()
    noisy[0, 3:] = 50.0  # what a model emits past the window's end does not count
    assert torch.equal(features(model, steps, mask), features(model, noisy, mask))
    frames, frame_mask = windows_as_frames(steps, mask, 36)
    assert frames.shape == (2, 70, 36) and frame_mask[0].sum() == 30
    assert model(frames).shape == frames.shape


def test_distribution_scores_rank_a_still_pose_below_the_truth():
    g = torch.Generator().manual_seed(1)
    truth = _random_walks(64, g, scale=0.05)
    mask = _mask([7] * 64)
    real = torch.randn(64, 4, generator=g)
    still = torch.zeros(64, 4)  # every window the same feature
    truth_scores = distribution_scores(truth, truth, mask, real, real, N_KEYPOINTS, FPS)
    still_scores = distribution_scores(truth.mean(0, keepdim=True).expand(64, -1, -1), truth,
                                       mask, still, real, N_KEYPOINTS, FPS)
    assert truth_scores.fgd == pytest.approx(0, abs=1e-9)
    assert still_scores.fgd > 1.0 and still_scores.diversity == pytest.approx(0, abs=1e-6)
    assert truth_scores.diversity > 0
    assert set(truth_scores.as_dict()) == {"fgd", "diversity", "speed_mean", "speed_w1",
                                           "acceleration_mean", "acceleration_w1"}
