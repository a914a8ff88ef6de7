"""A small convolutional view encoder for policies trained from scratch on few demonstrations
(`model.encoder.name: cnn`, the sim-cnn preset), after diffusion_policy's image encoders: convolutions
with GroupNorm instead of BatchNorm (batch statistics drift between training and rollouts) and a
spatial-softmax head that turns each feature channel into the image position where it fires (robomimic's
keypoints), so that the policy reads *where* things are in a view, not only *whether* they are there.

Output per view: for each of K keypoint channels, its expected x and y in [-1, 1] and its peak logit
(how strongly it fires anywhere, the "is it in view at all" signal): 3K features.
"""

from __future__ import annotations

import torch
from torch import nn


class SpatialSoftmax(nn.Module):
    """(N, C, h, w) feature maps -> (N, 3K): per keypoint channel, softmax-expected (x, y) and peak logit."""

    def __init__(self, channels: int, keypoints: int):
        super().__init__()
        self.project = nn.Conv2d(channels, keypoints, kernel_size=1)
        self.log_temperature = nn.Parameter(torch.zeros(()))
        self.keypoints = keypoints

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        logits = self.project(features)
        n, k, h, w = logits.shape
        logits = logits.flatten(2) / self.log_temperature.exp()
        attention = logits.softmax(dim=-1)
        ys = torch.linspace(-1.0, 1.0, h, device=logits.device, dtype=logits.dtype)
        xs = torch.linspace(-1.0, 1.0, w, device=logits.device, dtype=logits.dtype)
        grid_x = xs.repeat(h)
        grid_y = ys.repeat_interleave(w)
        return torch.cat([attention @ grid_x, attention @ grid_y, logits.amax(dim=-1)], dim=-1)


class ConvEncoder(nn.Module):
    """Strided 3x3 convolutions (the first 5x5), GroupNorm and SiLU, then a spatial softmax.

    `channels` and `strides` give one entry per layer; at 64x64 input, the default reaches 8x8 maps
    with 64 channels in about 5 M multiply-adds per view."""

    def __init__(self, channels: tuple[int, ...] = (16, 32, 64), strides: tuple[int, ...] = (2, 2, 2), keypoints: int = 32, groups: int = 8):
        super().__init__()
        if len(channels) != len(strides) or not channels:
            raise ValueError(f"ConvEncoder: one stride per layer, got channels {channels} and strides {strides}")
        layers: list[nn.Module] = []
        incoming = 3
        for i, (width, stride) in enumerate(zip(channels, strides)):
            kernel = 5 if i == 0 else 3
            layers += [
                nn.Conv2d(incoming, width, kernel, stride, kernel // 2),
                nn.GroupNorm(max(1, min(groups, width // 4)), width),
                nn.SiLU(),
            ]
            incoming = width
        self.trunk = nn.Sequential(*layers)
        self.head = SpatialSoftmax(incoming, keypoints)
        self.num_features = 3 * keypoints

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.head(self.trunk(images))
