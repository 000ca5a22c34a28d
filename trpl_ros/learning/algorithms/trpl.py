"""TRPL's surrogate: the importance ratio of the *projected* policy plus the trust-region
regression loss (thesis eq. 3.12):

    L = -E[pi~(a|s) / pi_old(a|s) A] + alpha E_s[d(pi_theta(.|s), stopgrad pi~(.|s))],

where pi~ = TRPL(pi_theta, pi_old, eps_mu, eps_Sigma) is projected per state (Algorithm 3).
The projections work in float64 (the bounds are tiny, e.g. eps_Sigma = 5e-5); so do the ratio
and the losses here.
"""

from __future__ import annotations

import torch

from trpl_ros.learning import projections
from trpl_ros.learning.algorithms.batch import OnPolicyBatch
from trpl_ros.learning.algorithms.surrogate import SurrogateOutput
from trpl_ros.learning.policy import gaussian_log_prob


def trpl_surrogate(mean: torch.Tensor, cov: torch.Tensor, batch: OnPolicyBatch, advantages: torch.Tensor,
                   cfg, diag: bool, entropy_target: float | None = None, diagnostics: bool = True
                   ) -> SurrogateOutput:
    """Projected-ratio surrogate plus alpha times the trust-region regression loss.

    Parameters
    ----------
    mean, cov : Tensor, shape [n, d] and [n, d] or [n, d, d]
        The network's (unprojected) distribution at ``batch.obs``.
    batch : OnPolicyBatch of n samples; ``old_mean`` / ``old_cov`` are the trust-region centre.
    advantages : Tensor, shape [n]
    cfg : AlgorithmConfig
        Uses ``projection`` (kl | w2 | frob), ``mean_bound``, ``cov_bound``, ``trust_region_coef``.
    entropy_target : float, optional
        If given, the projected covariance is scaled so its entropy is at least this (nats).
    diagnostics : bool
        Compute the ``policy/*`` and ``projection/*`` metrics (four more distance evaluations);
        ``policy_update`` asks for them only in its final pass over the batch.

    Returns
    -------
    SurrogateOutput
        ``mean`` / ``cov`` are the projected distribution (float64). Metrics:
        ``losses/policy``, ``losses/trust_region``, ``policy/frac_projected`` (states whose mean
        or covariance violated its bound), ``policy/mean_dist_max`` / ``policy/cov_dist_max``
        (largest projected distances, <= the bounds unless entropy control widened Sigma) and
        ``projection/*`` from ``projections.project_with_stats``.
    """
    kind = cfg.projection
    mean64, cov64 = mean.double(), cov.double()
    old_mean, old_cov = batch.old_mean.double(), batch.old_cov.double()
    proj_mean, proj_cov, stats = projections.project_with_stats(
        kind, mean64, cov64, old_mean, old_cov, cfg.mean_bound, cfg.cov_bound, diag=diag)
    if entropy_target is not None:
        proj_cov = projections.entropy_control(proj_cov, entropy_target, diag=diag)
    log_prob = gaussian_log_prob(batch.actions.double(), proj_mean, proj_cov, diag)
    ratio = torch.exp(log_prob - batch.log_probs.double())
    policy_loss = -(ratio * advantages.double()).mean()
    tr_loss = projections.trust_region_loss(kind, mean64, cov64, proj_mean, proj_cov, diag=diag)
    loss = (policy_loss + cfg.trust_region_coef * tr_loss).to(mean.dtype)
    if not diagnostics:
        return SurrogateOutput(loss, proj_mean, proj_cov, {"losses/policy": policy_loss.detach(),
                                                           "losses/trust_region": tr_loss.detach()})
    with torch.no_grad():
        violated = ((projections.mean_distance(kind, mean64, old_mean, old_cov, diag=diag) > cfg.mean_bound)
                    | (projections.cov_distance(kind, cov64, old_cov, diag=diag) > cfg.cov_bound))
        metrics = {
            "losses/policy": policy_loss.detach(),
            "losses/trust_region": tr_loss.detach(),
            "policy/frac_projected": violated.double().mean(),
            "policy/mean_dist_max": projections.mean_distance(kind, proj_mean, old_mean, old_cov, diag=diag).max(),
            "policy/cov_dist_max": projections.cov_distance(kind, proj_cov, old_cov, diag=diag).max(),
            **{k: torch.tensor(v) for k, v in stats.as_dict().items()},
        }
    return SurrogateOutput(loss, proj_mean, proj_cov, metrics)
