"""The motion autoencoder whose features define the Fréchet Gesture Distance (Yoon et al. 2020).

FGD needs a feature space in which real gesture windows are described well: Yoon et al. train
a convolutional autoencoder on real motion only and take its latent code. Here a window is
T steps x F frames of K keypoints x 3 (the models' representation, 70 frames of 12 x 3); the
encoder is three strided 1-D convolutions over time and a linear map to `latent_dim`, the
decoder a two-layer perceptron back to the window. Padded frames are zero on input and do not
count in the reconstruction loss.

Pure torch (docs/architecture.md, rule 8): training, caching and MLflow logging live in
`tasks/learning/fgd.py`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn


@dataclass(frozen=True)
class AutoencoderConfig:
    """Sizes of the FGD motion autoencoder; the data sizes come from the samples."""

    frame_dim: int  # K x 3 = 36 coordinates per frame
    frames: int  # T x F = 70 frames per window
    # Yoon et al. use a 32-D code; with the few hundred test windows of a small show a larger
    # code's covariance would be estimated from fewer windows than dimensions.
    latent_dim: int = 32
    channels: int = 64

    def __post_init__(self) -> None:
        for name in ("frame_dim", "frames", "latent_dim", "channels"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"AutoencoderConfig.{name} must be a positive integer, "
                                 f"got {value!r}")


class MotionAutoencoder(nn.Module):
    """Window of frames -> latent code -> reconstructed window."""

    def __init__(self, config: AutoencoderConfig) -> None:
        super().__init__()
        self.config = config
        c = config.channels
        self.convs = nn.Sequential(
            nn.Conv1d(config.frame_dim, c, kernel_size=5, stride=2, padding=2),
            nn.LeakyReLU(0.2),
            nn.Conv1d(c, 2 * c, kernel_size=5, stride=2, padding=2),
            nn.LeakyReLU(0.2),
            nn.Conv1d(2 * c, 2 * c, kernel_size=5, stride=2, padding=2),
            nn.LeakyReLU(0.2),
        )
        reduced = config.frames
        for _ in range(3):
            reduced = (reduced - 1) // 2 + 1  # stride 2, kernel 5, padding 2
        self.to_latent = nn.Linear(2 * c * reduced, config.latent_dim)
        self.decoder = nn.Sequential(
            nn.Linear(config.latent_dim, 4 * c),
            nn.LeakyReLU(0.2),
            nn.Linear(4 * c, config.frames * config.frame_dim),
        )

    def encode(self, frames: Tensor) -> Tensor:
        """frames (B, frames, frame_dim) -> features (B, latent_dim)."""
        hidden = self.convs(frames.transpose(1, 2))  # (B, 2C, frames / 8)
        return self.to_latent(hidden.flatten(1))  # (B, latent)

    def forward(self, frames: Tensor) -> Tensor:
        """frames (B, frames, frame_dim) -> reconstruction (B, frames, frame_dim)."""
        code = self.encode(frames)  # (B, latent)
        return self.decoder(code).reshape(frames.shape)


def windows_as_frames(steps: Tensor, mask: Tensor, frame_dim: int) -> tuple[Tensor, Tensor]:
    """(B, T, S) steps, (B, T) mask -> frames (B, T*S/frame_dim, frame_dim) with padding zeroed,
    and the frame mask (B, T*S/frame_dim)."""
    per_step = steps.shape[-1] // frame_dim
    zeroed = steps * mask.unsqueeze(-1).to(steps.dtype)  # (B, T, S)
    frames = zeroed.reshape(steps.shape[0], -1, frame_dim)  # (B, T*F, frame_dim)
    frame_mask = mask.unsqueeze(-1).expand(-1, -1, per_step).flatten(1)  # (B, T*F)
    return frames, frame_mask


def reconstruction_loss(model: MotionAutoencoder, frames: Tensor, frame_mask: Tensor) -> Tensor:
    """Mean squared error over the valid frames' coordinates."""
    error = (model(frames) - frames).square().mean(dim=-1)  # (B, frames)
    weights = frame_mask.to(error.dtype)
    return (error * weights).sum() / weights.sum().clamp(min=1.0)


@torch.inference_mode()
def features(model: MotionAutoencoder, steps: Tensor, mask: Tensor,
             batch_size: int = 1024) -> Tensor:
    """Latent features (B, latent_dim) of windows given as steps (B, T, S) with a mask (B, T)."""
    model.eval()
    frames, _ = windows_as_frames(steps.float(), mask, model.config.frame_dim)
    return torch.cat([model.encode(frames[i:i + batch_size])
                      for i in range(0, len(frames), batch_size)])

