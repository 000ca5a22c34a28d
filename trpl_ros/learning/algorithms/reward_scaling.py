"""Reward scaling by the running standard deviation of the discounted return (PPO's
"normalized rewards": r_t / std(R_t), R_t = gamma R_{t-1} + r_t), clipped."""

from __future__ import annotations

import torch
from torch import nn

from trpl_ros.learning.policy import ObsNormalizer


class RewardScaler(nn.Module):
    """Scales rewards [num_envs] by 1 / std of the running discounted return, then clips.

    The statistics are module buffers (checkpointed); the per-env return accumulator is reset
    with ``reset`` whenever the environments are reset.
    """

    def __init__(self, num_envs: int, gamma: float, clip: float = 10.0, eps: float = 1e-8):
        super().__init__()
        self.gamma, self.clip, self.eps = gamma, clip, eps
        self.stats = ObsNormalizer(1)
        self.register_buffer("running_return", torch.zeros(num_envs, dtype=torch.float64), persistent=False)

    def reset(self) -> None:
        self.running_return.zero_()

    @torch.no_grad()
    def forward(self, rewards: torch.Tensor, dones: torch.Tensor) -> torch.Tensor:
        """Scaled rewards [num_envs] for ``rewards`` [num_envs]; ``dones`` [num_envs] ends returns."""
        if rewards.shape != self.running_return.shape:
            raise ValueError(f"rewards: expected shape {tuple(self.running_return.shape)} ([num_envs]), "
                             f"got {tuple(rewards.shape)}")
        self.running_return.mul_(self.gamma).add_(rewards.to(torch.float64))
        self.stats.update(self.running_return.unsqueeze(-1))
        std = torch.sqrt(self.stats.var[0] + self.eps)
        self.running_return.mul_(1.0 - dones.to(torch.float64))
        return (rewards.to(torch.float64) / std).clamp(-self.clip, self.clip).to(rewards.dtype)
