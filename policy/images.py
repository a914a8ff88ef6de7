"""The image pipeline, in one place: uint8 RGB frames -> what the encoder expects.

Order: to float in [0, 1] -> resize to the encoder's square input -> (training only) per-image colour
jitter and per-camera dropout to black -> normalise with the encoder's own pretrained mean/std (CLIP's
for the paper preset, never a hard-coded ImageNet one). Jitter and dropout follow `nn.Module.training`,
so `policy.eval()` switches them off. A black frame (dropped, hidden or dead camera) stays black under
jitter, which is what the robot gives at run time.

Workers only decode JPEGs and stack uint8 tensors; this pipeline runs batched on the training device.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from .config import AugmentConfig

# RGB -> YIQ; hue jitter rotates the chroma plane (I, Q) of each image.
_RGB_TO_YIQ = torch.tensor([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]])
_GRAY = torch.tensor([0.299, 0.587, 0.114])


def color_jitter(images: torch.Tensor, augment: AugmentConfig, generator: torch.Generator | None = None) -> torch.Tensor:
    """Independent random brightness, contrast, saturation and hue per image. images: (N, 3, H, W) in [0, 1]."""
    n = images.shape[0]
    device = images.device

    def factor(amount: float) -> torch.Tensor:
        u = torch.rand(n, 1, 1, 1, generator=generator, device=device)
        return 1.0 + amount * (2.0 * u - 1.0)

    gray_weights = _GRAY.to(device).view(1, 3, 1, 1)
    x = images * factor(augment.brightness)
    mean = (x * gray_weights).sum(1, keepdim=True).mean((2, 3), keepdim=True)
    x = (x - mean) * factor(augment.contrast) + mean
    gray = (x * gray_weights).sum(1, keepdim=True)
    x = (x - gray) * factor(augment.saturation) + gray
    if augment.hue > 0:
        to_yiq = _RGB_TO_YIQ.to(device)
        yiq = torch.einsum("ij,njhw->nihw", to_yiq, x)
        angle = (2.0 * torch.rand(n, generator=generator, device=device) - 1.0) * augment.hue * 2.0 * math.pi
        cos, sin = torch.cos(angle).view(n, 1, 1), torch.sin(angle).view(n, 1, 1)
        i, q = yiq[:, 1], yiq[:, 2]
        yiq = torch.stack([yiq[:, 0], cos * i - sin * q, sin * i + cos * q], dim=1)
        x = torch.einsum("ij,njhw->nihw", torch.linalg.inv(to_yiq), yiq)
    return x.clamp(0.0, 1.0)


class ImagePipeline(nn.Module):
    def __init__(self, input_size: int, mean: tuple[float, float, float], std: tuple[float, float, float], augment: AugmentConfig):
        super().__init__()
        self.input_size = int(input_size)
        self.augment = augment
        self.register_buffer("mean", torch.tensor(mean, dtype=torch.float32).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(std, dtype=torch.float32).view(1, 3, 1, 1))

    def camera_dropout_mask(self, batch: int, cameras: int, device, generator: torch.Generator | None = None) -> torch.Tensor:
        """(batch, cameras) bool, True = keep. A dropped camera is dropped for the whole window."""
        return torch.rand(batch, cameras, generator=generator, device=device) >= self.augment.camera_dropout

    def forward(self, frames: torch.Tensor, keep: torch.Tensor | None = None, generator: torch.Generator | None = None) -> torch.Tensor:
        """frames: (..., 3, H, W) uint8 RGB; keep: bool broadcastable to frames.shape[:-3] (False = black frame,
        applied in training only). Returns float (..., 3, S, S) normalised for the encoder."""
        lead = frames.shape[:-3]
        x = frames.reshape(-1, *frames.shape[-3:]).float().div_(255.0)
        if x.shape[-2:] != (self.input_size, self.input_size):
            x = F.interpolate(x, size=(self.input_size, self.input_size), mode="bilinear", antialias=True, align_corners=False)
        if self.training:
            x = color_jitter(x, self.augment, generator)
            if keep is not None:
                keep_flat = keep.expand(lead).reshape(-1, 1, 1, 1).to(x.dtype)
                x = x * keep_flat
        x = (x - self.mean) / self.std
        return x.reshape(*lead, *x.shape[-3:])
