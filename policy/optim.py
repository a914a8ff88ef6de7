"""AdamW with two parameter groups (vision backbone slower than the rest) and the cosine LR schedule."""

from __future__ import annotations

import math

import torch

from .config import TrainConfig
from .model import DiffusionPolicy


def make_optimizer(policy: DiffusionPolicy, train: TrainConfig) -> torch.optim.AdamW:
    backbone, rest = policy.parameter_groups()
    groups = [
        {"name": "backbone", "params": backbone, "lr": train.backbone_lr, "base_lr": train.backbone_lr},
        {"name": "policy", "params": rest, "lr": train.lr, "base_lr": train.lr},
    ]
    return torch.optim.AdamW(groups, betas=train.betas, weight_decay=train.weight_decay)


def lr_factor(step: int, warmup_steps: int, total_steps: int) -> float:
    """Linear warm-up from 0 to 1 over `warmup_steps`, then a half cosine down to 0 at `total_steps`."""
    if step < warmup_steps:
        return step / max(1, warmup_steps)
    progress = (step - warmup_steps) / max(1, total_steps - warmup_steps)
    return 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))


def set_learning_rates(optimizer: torch.optim.Optimizer, step: int, warmup_steps: int, total_steps: int) -> float:
    """Set every group's lr for optimiser step `step`; returns the factor applied to the base rates."""
    factor = lr_factor(step, warmup_steps, total_steps)
    for group in optimizer.param_groups:
        group["lr"] = group["base_lr"] * factor
    return factor
