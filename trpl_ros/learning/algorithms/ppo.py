"""PPO's clipped surrogate (Schulman et al., 2017)."""

from __future__ import annotations

import torch

from trpl_ros.learning.algorithms.batch import OnPolicyBatch
from trpl_ros.learning.algorithms.surrogate import SurrogateOutput
from trpl_ros.learning.policy import gaussian_log_prob


def ppo_surrogate(mean: torch.Tensor, cov: torch.Tensor, batch: OnPolicyBatch, advantages: torch.Tensor,
                  cfg, diag: bool, entropy_target: float | None = None, diagnostics: bool = True) -> SurrogateOutput:
    """L = -E[min(rho A, clip(rho, 1 - c, 1 + c) A)], rho = pi(a|s) / pi_old(a|s).

    Parameters
    ----------
    mean, cov : Tensor, shape [n, d] and [n, d] or [n, d, d]
        The current network's distribution at ``batch.obs``.
    batch : OnPolicyBatch of n samples
    advantages : Tensor, shape [n]
        (Normalized) advantages.
    cfg : AlgorithmConfig
        Uses ``clip_ratio``.
    entropy_target : unused (PPO has no entropy control).
    diagnostics : unused (PPO's metrics are cheap).
    """
    log_prob = gaussian_log_prob(batch.actions, mean, cov, diag)
    log_ratio = log_prob - batch.log_probs
    ratio = torch.exp(log_ratio)
    clipped = ratio.clamp(1.0 - cfg.clip_ratio, 1.0 + cfg.clip_ratio)
    loss = -torch.minimum(ratio * advantages, clipped * advantages).mean()
    with torch.no_grad():
        metrics = {
            "losses/policy": loss.detach(),
            "losses/clipfrac": ((ratio - 1.0).abs() > cfg.clip_ratio).float().mean(),
            # k3 estimator of KL(old || new), non-negative per sample (Schulman's blog).
            "losses/approx_kl": ((ratio - 1.0) - log_ratio).mean(),
        }
    return SurrogateOutput(loss, mean, cov, metrics)
