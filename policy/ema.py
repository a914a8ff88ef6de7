"""Exponential moving average of the policy weights, used for evaluation and deployment.

Decay after `step` optimiser steps: 0 at step 0 (the average starts as a copy), then
1 - (1 + step) ** -power, capped at max_decay (paper: power 0.75, max 0.9999). A short run therefore
averages over a window that grows with training instead of being frozen near its random start.
"""

from __future__ import annotations

import copy

import torch
from torch import nn


def ema_decay(step: int, power: float, max_decay: float) -> float:
    if step <= 0:
        return 0.0
    return min(max_decay, max(0.0, 1.0 - (1.0 + step) ** -power))


class EMA:
    def __init__(self, model: nn.Module, power: float = 0.75, max_decay: float = 0.9999, step: int = 0):
        self.model = copy.deepcopy(model).eval().requires_grad_(False)
        self.power = power
        self.max_decay = max_decay
        self.step = step

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        decay = ema_decay(self.step, self.power, self.max_decay)
        for averaged, current in zip(self.model.parameters(), model.parameters()):
            averaged.lerp_(current.detach(), 1.0 - decay)
        # Buffers (normaliser statistics, image mean/std) are not averaged: they are copied.
        for averaged, current in zip(self.model.buffers(), model.buffers()):
            averaged.copy_(current)
        self.step += 1
