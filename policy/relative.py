"""Relative proprioception and actions: pure functions shared by training and inference.

Proprioception and actions are 7-vectors [base length, joint 0 .. joint 5] (`panovine.robot.ACTION_DIM`).
The reference is the latest observed proprioception of the history window. The policy sees, per history
step, the absolute vector (global context) and the vector minus the reference; it predicts the action
chunk minus the reference, and inference adds the same reference back. With `joints_relative=False`
only the base length is made relative and the joint targets stay absolute angles (`model.joint_actions`).
Works on numpy arrays and torch tensors alike (leading batch dimensions are allowed).
"""

from __future__ import annotations

import numpy as np
import torch

from panovine.robot import ACTION_DIM

PROPRIO_FEATURES = 2 * ACTION_DIM  # absolute channels, then relative channels


def reference(proprio_history):
    """(..., T_o, 7) -> (..., 7): the latest observation of the window."""
    return proprio_history[..., -1, :]


def proprio_features(proprio_history):
    """(..., T_o, 7) absolute -> (..., T_o, 14): [absolute, relative to the latest observation]."""
    relative = proprio_history - proprio_history[..., -1:, :]
    if isinstance(proprio_history, torch.Tensor):
        return torch.cat([proprio_history, relative], dim=-1)
    return np.concatenate([proprio_history, relative], axis=-1)


def _offset(ref, joints_relative: bool):
    """What is subtracted from every action of a chunk: the reference, or its base length alone."""
    if joints_relative:
        return ref[..., None, :]
    keep = [1.0] + [0.0] * (ACTION_DIM - 1)
    mask = torch.tensor(keep, dtype=ref.dtype, device=ref.device) if isinstance(ref, torch.Tensor) else np.array(keep, ref.dtype)
    return (ref * mask)[..., None, :]


def actions_to_relative(actions, ref, joints_relative: bool = True):
    """(..., T_p, 7) absolute targets -> relative to `ref` (..., 7)."""
    return actions - _offset(ref, joints_relative)


def actions_to_absolute(relative_actions, ref, joints_relative: bool = True):
    """The inverse of actions_to_relative."""
    return relative_actions + _offset(ref, joints_relative)
