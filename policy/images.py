"""The image pipeline, in one place: uint8 RGB frames -> what the encoder expects.

Order: to float in [0, 1] -> resize to the encoder's square input -> (training only) per-image random
shift, colour jitter and per-camera dropout to black -> normalise with the encoder's own pretrained mean/std (CLIP's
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


def jitter_transforms(mean_rgb: torch.Tensor, augment: AugmentConfig, generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-image colour transforms x -> M x + o, (N, 3, 3) and (N, 3), composing random brightness,
    contrast (about the image's mean grey), saturation (about each pixel's grey) and hue (a rotation
    in YIQ). Every step is affine in RGB, so the whole jitter is one matrix per image: one pass over
    the pixels instead of one per step. mean_rgb: (N, 3), each image's mean colour."""
    n, device = mean_rgb.shape[0], mean_rgb.device

    def factor(amount: float) -> torch.Tensor:
        u = torch.rand(n, generator=generator, device=device)
        return 1.0 + amount * (2.0 * u - 1.0)

    eye = torch.eye(3, device=device).expand(n, 3, 3)
    gray = _GRAY.to(device)
    brightness, contrast, saturation = factor(augment.brightness), factor(augment.contrast), factor(augment.saturation)
    # brightness then contrast: c * b * x + (1 - c) * mean grey of (b * x)
    matrix = (contrast * brightness)[:, None, None] * eye
    offset = ((1.0 - contrast) * brightness * (mean_rgb @ gray))[:, None].expand(n, 3)
    # saturation: s * y + (1 - s) * grey(y), applied to y = matrix x + offset
    blend = saturation[:, None, None] * eye + (1.0 - saturation)[:, None, None] * gray.expand(3, 3)[None]
    matrix, offset = blend @ matrix, (blend @ offset[..., None])[..., 0]
    if augment.hue > 0:
        to_yiq = _RGB_TO_YIQ.to(device)
        angle = (2.0 * torch.rand(n, generator=generator, device=device) - 1.0) * augment.hue * 2.0 * math.pi
        rotation = eye.clone()
        rotation[:, 1, 1], rotation[:, 1, 2] = torch.cos(angle), -torch.sin(angle)
        rotation[:, 2, 1], rotation[:, 2, 2] = torch.sin(angle), torch.cos(angle)
        hue = torch.linalg.inv(to_yiq) @ rotation @ to_yiq
        matrix, offset = hue @ matrix, (hue @ offset[..., None])[..., 0]
    return matrix, offset


def color_jitter(images: torch.Tensor, augment: AugmentConfig, generator: torch.Generator | None = None) -> torch.Tensor:
    """Independent random brightness, contrast, saturation and hue per image. images: (N, 3, H, W) in [0, 1]."""
    matrix, offset = jitter_transforms(images.mean((2, 3)), augment, generator)
    flat = images.flatten(2)
    return torch.baddbmm(offset[..., None], matrix, flat).clamp_(0.0, 1.0).view_as(images)


def random_shift(images: torch.Tensor, pixels: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """Each image translated by its own whole-pixel offset in [-pixels, pixels] on both axes, the edge
    rows and columns repeated into the gap (DrQ's shift; diffusion_policy's random crop does the same job
    for a from-scratch encoder on few demonstrations). images: (N, C, H, W)."""
    if pixels <= 0:
        return images
    n, channels, height, width = images.shape
    padded = F.pad(images, (pixels,) * 4, mode="replicate")
    dy, dx = (torch.randint(0, 2 * pixels + 1, (2, n), generator=generator, device=images.device))
    # One flat index per output pixel, shared by the channels: a gather, 4x faster on the CPU than
    # indexing rows and columns (which also leaves the channels last).
    rows = dy[:, None, None] + torch.arange(height, device=images.device)[:, None]
    cols = dx[:, None, None] + torch.arange(width, device=images.device)
    index = (rows * (width + 2 * pixels) + cols).view(n, 1, height * width)
    return padded.flatten(2).gather(2, index.expand(n, channels, height * width)).view(n, channels, height, width)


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
        x = frames.reshape(-1, *frames.shape[-3:]).float().mul_(1.0 / 255.0)
        if x.shape[-2:] != (self.input_size, self.input_size):
            x = F.interpolate(x, size=(self.input_size, self.input_size), mode="bilinear", antialias=True, align_corners=False)
        if self.training:
            x = random_shift(x, round(self.augment.shift * self.input_size), generator)
            x = color_jitter(x, self.augment, generator)
            if keep is not None:
                x.mul_(keep.expand(lead).reshape(-1, 1, 1, 1).to(x.dtype))
        x = x.sub_(self.mean).div_(self.std)
        return x.reshape(*lead, *x.shape[-3:])
