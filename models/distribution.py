"""Distribution metrics of generated motion: Fréchet Gesture Distance, diversity, motion statistics.

L (eq. 4) and S_c (eq. 5) compare each generated window with its own truth. They reward the
average gesture: a model that always returns the mean pose scores a fair L and a near-1 S_c
without ever moving. The gesture-generation field therefore also compares the *distribution*
of generated motion with the distribution of real motion (Yoon et al. 2020, "Speech Gesture
Generation from the Trimodal Context of Text, Audio, and Speaker Identity"; the GENEA
challenges):

- **FGD** (Fréchet Gesture Distance): the Fréchet distance between Gaussians fitted to features
  of real and of generated windows, the features coming from a motion autoencoder trained on
  real motion (`models.fgd.MotionAutoencoder`). 0 means the same feature distribution.
- **diversity**: the mean pairwise distance between windows (the eq. (3) step error norm
  between two windows, averaged over the steps both have). A model that collapses to one
  gesture has diversity near 0; the truth's own diversity is the reference.
- **motion statistics**: per-keypoint speed (|x_{f+1} - x_f| x fps) and acceleration
  (|x_{f+1} - 2 x_f + x_{f-1}| x fps^2) over consecutive frames of a window's valid steps,
  summarised by their means and compared with the truth's by the 1-D Wasserstein distance
  (the area between the two cumulative distributions). A still model has speed 0; a jittery one too
  much acceleration.

Everything here takes steps (B, T, S) with S = F frames x K keypoints x 3 and a step mask
(B, T): the representation the models are trained in. Padded steps never count.

Pure torch (docs/architecture.md, rule 8).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from models.metrics import keypoint_view


def valid_frames(steps: Tensor, mask: Tensor, n_keypoints: int) -> tuple[Tensor, Tensor]:
    """(B, T, S) steps, (B, T) mask -> frames (B, T*F, K, 3) and their mask (B, T*F)."""
    frames = keypoint_view(steps, n_keypoints)  # (B, T, F, K, 3)
    per_step = frames.shape[2]
    frame_mask = mask.unsqueeze(-1).expand(-1, -1, per_step).flatten(1)  # (B, T*F)
    return frames.flatten(1, 2), frame_mask


def speeds_and_accelerations(steps: Tensor, mask: Tensor, n_keypoints: int,
                             fps: float) -> tuple[Tensor, Tensor]:
    """Every valid keypoint speed (units/s) and acceleration (units/s^2) as flat 1-D tensors.

    Differences are taken only between consecutive frames that are both valid (padding at a
    window's tail never makes a jump to zero).
    """
    frames, frame_mask = valid_frames(steps.double(), mask, n_keypoints)  # (B, F', K, 3)
    velocity = (frames[:, 1:] - frames[:, :-1]) * fps  # (B, F'-1, K, 3)
    both = frame_mask[:, 1:] & frame_mask[:, :-1]  # (B, F'-1)
    speed = torch.linalg.vector_norm(velocity, dim=-1)[both]  # (n, K)
    acceleration = (velocity[:, 1:] - velocity[:, :-1]) * fps  # (B, F'-2, K, 3)
    three = both[:, 1:] & both[:, :-1]  # (B, F'-2)
    accel = torch.linalg.vector_norm(acceleration, dim=-1)[three]  # (m, K)
    return speed.flatten(), accel.flatten()


def wasserstein_1d(a: Tensor, b: Tensor) -> float:
    """W1 between two 1-D empirical distributions, exactly: the integral of |F_a - F_b| over
    the merged sorted values (F the empirical CDFs); NaN if either is empty."""
    if a.numel() == 0 or b.numel() == 0:
        return float("nan")
    a, b = a.double().sort().values, b.double().sort().values
    points = torch.cat([a, b]).sort().values  # (n_a + n_b,)
    cdf_a = torch.searchsorted(a, points[:-1], right=True) / a.numel()
    cdf_b = torch.searchsorted(b, points[:-1], right=True) / b.numel()
    return float(((cdf_a - cdf_b).abs() * points.diff()).sum())


def diversity(steps: Tensor, mask: Tensor) -> float:
    """Mean over window pairs (a != b) of the mean step error norm over their common steps.

    The same distance as eq. (3), between two windows instead of a window and its truth.
    """
    steps, weights = steps.double(), mask.double()  # (B, T, S), (B, T)
    count = steps.shape[0]
    if count < 2:
        return float("nan")
    total = torch.zeros(count, count, dtype=torch.float64)
    common = torch.zeros(count, count, dtype=torch.float64)
    for t in range(steps.shape[1]):
        both = weights[:, t, None] * weights[None, :, t]  # (B, B)
        total += torch.cdist(steps[:, t], steps[:, t]) * both
        common += both
    pairs = ~torch.eye(count, dtype=torch.bool) & (common > 0)
    return float((total[pairs] / common[pairs]).mean()) if pairs.any() else float("nan")


def gaussian_statistics(features: Tensor) -> tuple[Tensor, Tensor]:
    """Mean (D,) and covariance (D, D) of features (N, D), in float64."""
    x = features.double()
    mean = x.mean(dim=0)
    centred = x - mean
    return mean, centred.T @ centred / max(x.shape[0] - 1, 1)


def _sqrt_psd(matrix: Tensor) -> Tensor:
    values, vectors = torch.linalg.eigh((matrix + matrix.T) / 2)
    return (vectors * values.clamp(min=0).sqrt()) @ vectors.T


def frechet_distance(mean_a: Tensor, cov_a: Tensor, mean_b: Tensor, cov_b: Tensor) -> float:
    """||mu_a - mu_b||^2 + tr(C_a + C_b - 2 (C_a^1/2 C_b C_a^1/2)^1/2) (Fréchet / FID formula).

    tr((C_a C_b)^1/2) is computed as tr((C_a^1/2 C_b C_a^1/2)^1/2), a symmetric PSD matrix, so
    eigendecompositions suffice (no general matrix square root, no complex parts).
    """
    root_a = _sqrt_psd(cov_a)
    middle = _sqrt_psd(root_a @ cov_b @ root_a)
    value = (mean_a - mean_b).square().sum() + torch.trace(cov_a) + torch.trace(cov_b) \
        - 2 * torch.trace(middle)
    return float(value.clamp(min=0))


def _mean(values: Tensor) -> float:
    return float(values.mean()) if values.numel() else float("nan")


@dataclass(frozen=True)
class MotionStatistics:
    """Speed and acceleration of one set of windows, and their distance to the truth's."""

    speed_mean: float  # units/s (vector normalisation: unit bone vectors)
    acceleration_mean: float  # units/s^2
    speed_w1: float  # W1 to the truth's speed distribution (0 for the truth itself)
    acceleration_w1: float


def motion_statistics(pred: Tensor, target: Tensor, mask: Tensor, n_keypoints: int,
                      fps: float) -> MotionStatistics:
    """Speed/acceleration means of `pred` and their W1 distances to those of `target`."""
    speed, accel = speeds_and_accelerations(pred, mask, n_keypoints, fps)
    true_speed, true_accel = speeds_and_accelerations(target, mask, n_keypoints, fps)
    return MotionStatistics(_mean(speed), _mean(accel), wasserstein_1d(speed, true_speed),
                            wasserstein_1d(accel, true_accel))


@dataclass(frozen=True)
class DistributionScores:
    """The distribution metrics of one predictor's windows on one test set."""

    fgd: float  # Fréchet Gesture Distance to the truth's features (lower is better)
    diversity: float  # mean pairwise window distance (compare with the truth's)
    motion: MotionStatistics

    def as_dict(self) -> dict[str, float]:
        return {"fgd": self.fgd, "diversity": self.diversity,
                "speed_mean": self.motion.speed_mean,
                "acceleration_mean": self.motion.acceleration_mean,
                "speed_w1": self.motion.speed_w1,
                "acceleration_w1": self.motion.acceleration_w1}


def distribution_scores(pred: Tensor, target: Tensor, mask: Tensor, pred_features: Tensor,
                        true_features: Tensor, n_keypoints: int,
                        fps: float) -> DistributionScores:
    """FGD (from autoencoder features (N, D) of `pred` and `target`), diversity and motion
    statistics of predicted windows (N, T, S) against the true windows, with mask (N, T)."""
    fgd = frechet_distance(*gaussian_statistics(true_features),
                           *gaussian_statistics(pred_features))
    return DistributionScores(fgd, diversity(pred, mask),
                              motion_statistics(pred, target, mask, n_keypoints, fps))
