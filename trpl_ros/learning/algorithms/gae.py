"""Generalized advantage estimation (Schulman et al., 2016)."""

from __future__ import annotations

import torch


def gae(rewards: torch.Tensor, values: torch.Tensor, dones: torch.Tensor, last_value: torch.Tensor,
        gamma: float, lam: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Advantages and value targets of a rollout.

    delta_t = r_t + gamma (1 - done_t) V(s_{t+1}) - V(s_t),
    A_t = delta_t + gamma lam (1 - done_t) A_{t+1}.

    ``done_t`` marks that the episode ended at step t (s_{t+1} is a fresh reset state). For a
    time-limit truncation the caller adds gamma V(s_final) to r_t before calling, so that
    ``done`` only cuts the recursion.

    Parameters
    ----------
    rewards, values, dones : Tensor, shape [time, *batch]
        Rewards, V(s_t) and episode-end flags (bool or 0/1).
    last_value : Tensor, shape [*batch]
        V(s_T) of the observation after the last step.
    gamma, lam : float
        Discount in [0, 1] and GAE lambda in [0, 1].

    Returns
    -------
    advantages, returns : Tensor, shape [time, *batch]
        ``returns = advantages + values`` (the TD(lambda) value targets).
    """
    if rewards.ndim < 1 or values.shape != rewards.shape or dones.shape != rewards.shape:
        raise ValueError(f"rewards, values, dones: expected equal shapes [time, *batch], got "
                         f"{tuple(rewards.shape)}, {tuple(values.shape)}, {tuple(dones.shape)}")
    if last_value.shape != rewards.shape[1:]:
        raise ValueError(f"last_value: expected shape {tuple(rewards.shape[1:])} ([*batch]), "
                         f"got {tuple(last_value.shape)}")
    if not (0.0 <= gamma <= 1.0 and 0.0 <= lam <= 1.0):
        raise ValueError(f"gamma, lam: expected values in [0, 1], got {gamma}, {lam}")
    not_done = 1.0 - dones.to(rewards.dtype)
    advantages = torch.zeros_like(rewards)
    next_adv = torch.zeros_like(last_value, dtype=rewards.dtype)
    next_value = last_value.to(rewards.dtype)
    for t in range(rewards.shape[0] - 1, -1, -1):
        delta = rewards[t] + gamma * not_done[t] * next_value - values[t]
        next_adv = delta + gamma * lam * not_done[t] * next_adv
        advantages[t] = next_adv
        next_value = values[t]
    return advantages, advantages + values
