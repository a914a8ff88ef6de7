"""Per-channel range normaliser: maps each channel's training range onto [-1, 1].

Fitted once on the training windows, before the first step, and stored as buffers of the policy, so a
checkpoint carries it (safetensors) and inference uses exactly the training statistics. A channel whose
range is (almost) zero, such as the relative channels of the latest observation, is only centred.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

MIN_HALF_RANGE = 1e-4


class RangeNormalizer(nn.Module):
    def __init__(self, channels: int):
        super().__init__()
        self.register_buffer("center", torch.zeros(channels))
        self.register_buffer("half_range", torch.ones(channels))
        self.register_buffer("fitted", torch.zeros((), dtype=torch.bool))

    @torch.no_grad()
    def fit(self, samples: np.ndarray) -> None:
        """samples: (..., channels); every axis but the last is pooled."""
        flat = np.asarray(samples, dtype=np.float64).reshape(-1, self.center.numel())
        if flat.shape[0] == 0:
            raise ValueError("cannot fit a normaliser on zero samples")
        low, high = flat.min(axis=0), flat.max(axis=0)
        half = (high - low) / 2
        half = np.where(half < MIN_HALF_RANGE, 1.0, half)
        self.center.copy_(torch.from_numpy((high + low) / 2))
        self.half_range.copy_(torch.from_numpy(half))
        self.fitted.fill_(True)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.center) / self.half_range

    def unnormalize(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.half_range + self.center
