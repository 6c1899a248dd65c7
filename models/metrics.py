"""The paper's evaluation metrics L (eq. 4) and S_c (eq. 5), overall and per keypoint vector.

Definitions (one sample = one 7-step window; only its valid, unpadded steps count):

- l (eq. 3): mean over the sample's valid steps of the Euclidean norm of the 360-D step error.
- L (eq. 4): mean of l over the m test samples.
- S_c (eq. 5): mean over the m samples of cos(y_gt, y_pred), where y_gt and y_pred are the
  sample's valid steps concatenated into ONE vector of n_valid x 360 values (n_valid x 10
  frames x 12 keypoints x 3 coordinates), in the normalised representation the model was
  trained on. The cosine is undefined when either vector is exactly zero; such samples are
  left out of the mean and counted in `Scores.undefined_cosines`.
- Per keypoint vector (Table IV): the same two formulas restricted to one keypoint's 3
  coordinates: l_j uses the 30-D (10 frames x 3) error norm per step, and the cosine is over
  the sample's n_valid x 30 values of keypoint j. Under vector normalisation the belly is the
  zero vector by construction, so its cosine is undefined (NaN), reported as "n/a".

Caveat, also in the README: for coordinates normalised into [0, 1] every vector is positive,
so S_c is close to 1 for any plausible pose (the paper's 0.97-0.99). That is why each number
is reported beside baselines computed on the same test set.

Step layout: a 360-D step is 10 consecutive 36-D frames, and a frame is the 12 keypoints in
SKELETON order with (x, y, z) each, i.e. a (12, 3) array flattened row by row.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from models.losses import per_sample_loss

COORDS = 3  # x, y, z


def keypoint_view(steps: Tensor, n_keypoints: int) -> Tensor:
    """(B, T, S) steps -> (B, T, F, K, 3): frames, keypoints in skeleton order, xyz.

    S = F x K x 3; the paper's step is F = 10 frames of K = 12 keypoints (S = 360).
    """
    per_frame = n_keypoints * COORDS
    if steps.shape[-1] % per_frame:
        raise ValueError(f"a step of {steps.shape[-1]} values is not whole frames of "
                         f"{n_keypoints} keypoints x {COORDS} coordinates")
    return steps.reshape(*steps.shape[:-1], steps.shape[-1] // per_frame, n_keypoints, COORDS)


def cosine_per_sample(pred: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """cos between the flattened valid steps of pred and target: (B, T, D) x2, (B, T) -> (B,).

    NaN where either flattened vector is exactly zero (the cosine is undefined there).
    """
    weights = mask.to(pred.dtype).unsqueeze(-1)  # (B, T, 1)
    a = (pred * weights).flatten(1).double()  # (B, T*D)
    b = (target * weights).flatten(1).double()  # (B, T*D)
    norms = torch.linalg.vector_norm(a, dim=1) * torch.linalg.vector_norm(b, dim=1)  # (B,)
    dots = (a * b).sum(dim=1)  # (B,)
    return torch.where(norms > 0, dots / norms.clamp(min=torch.finfo(norms.dtype).tiny),
                       torch.full_like(norms, float("nan")))


def per_keypoint_losses(pred: Tensor, target: Tensor, mask: Tensor, n_keypoints: int) -> Tensor:
    """l_j per sample and keypoint: (B, T, 360) x2, (B, T) -> (B, 12)."""
    p = keypoint_view(pred, n_keypoints).transpose(2, 3).flatten(3)  # (B, T, 12, 30)
    t = keypoint_view(target, n_keypoints).transpose(2, 3).flatten(3)  # (B, T, 12, 30)
    per_keypoint = [per_sample_loss(p[:, :, j], t[:, :, j], mask) for j in range(n_keypoints)]
    return torch.stack(per_keypoint, dim=1)  # (B, 12)


def per_keypoint_cosines(pred: Tensor, target: Tensor, mask: Tensor, n_keypoints: int) -> Tensor:
    """cos_j per sample and keypoint: (B, T, 360) x2, (B, T) -> (B, 12), NaN if undefined."""
    p = keypoint_view(pred, n_keypoints).transpose(2, 3).flatten(3)  # (B, T, 12, 30)
    t = keypoint_view(target, n_keypoints).transpose(2, 3).flatten(3)  # (B, T, 12, 30)
    per_keypoint = [cosine_per_sample(p[:, :, j], t[:, :, j], mask) for j in range(n_keypoints)]
    return torch.stack(per_keypoint, dim=1)  # (B, 12)


@dataclass(frozen=True)
class Scores:
    """L, S_c and their per-keypoint-vector versions over one set of samples."""

    L: float
    S_c: float
    samples: int
    undefined_cosines: int
    keypoint_L: tuple[float, ...]  # (12,) in SKELETON order
    keypoint_S_c: tuple[float, ...]  # (12,) NaN where undefined for every sample


def score(pred: Tensor, target: Tensor, mask: Tensor, n_keypoints: int) -> Scores:
    """All metrics for predictions (B, T, 360) against targets (B, T, 360) with mask (B, T).

    `n_keypoints` (12 in the paper) splits each frame into keypoints for the per-vector scores.
    """
    if pred.shape != target.shape or pred.shape[:2] != mask.shape:
        raise ValueError(f"shapes differ: pred {tuple(pred.shape)}, target "
                         f"{tuple(target.shape)}, mask {tuple(mask.shape)}")
    if pred.shape[0] == 0:
        raise ValueError("no samples to score")
    pred, target = pred.double(), target.double()
    cosines = cosine_per_sample(pred, target, mask)  # (B,)
    return Scores(
        L=float(per_sample_loss(pred, target, mask).mean()),
        S_c=float(torch.nanmean(cosines)),
        samples=int(pred.shape[0]),
        undefined_cosines=int(torch.isnan(cosines).sum()),
        keypoint_L=tuple(per_keypoint_losses(pred, target, mask, n_keypoints).mean(dim=0)
                         .tolist()),
        keypoint_S_c=tuple(torch.nanmean(per_keypoint_cosines(pred, target, mask, n_keypoints),
                                         dim=0).tolist()),
    )
