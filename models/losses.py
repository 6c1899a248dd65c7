"""The paper's training loss, eq. (3), masked for zero padding.

    l = (1/n) * sum_{i=1..n} || y_gt(i) - y_pred(i) ||_2

y(i) is the i-th 360-D step (10 frames x 36 coordinates) of a sample and n is the number of
its valid (unpadded) steps. The paper calls it "MSE" but the formula is the mean Euclidean
norm of the step errors, NOT squared: we implement the formula.
"""

from __future__ import annotations

import torch
from torch import Tensor


def per_sample_loss(pred: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """Eq. (3) per sample: pred/target (B, T, S), mask (B, T) bool -> l (B,).

    A sample with no valid step gets l = 0 (it carries no information); samples always have
    at least one step in the `samples` table (n_steps >= 1).
    """
    errors = torch.linalg.vector_norm(pred - target, dim=-1)  # (B, T)
    weights = mask.to(errors.dtype)  # (B, T)
    return (errors * weights).sum(dim=1) / weights.sum(dim=1).clamp(min=1.0)  # (B,)


def seq2seq_loss(pred: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """The training objective: eq. (3) averaged over the batch (= eq. (4) on the batch)."""
    return per_sample_loss(pred, target, mask).mean()
