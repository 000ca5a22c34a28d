"""Entropy control (thesis sec. 3.3.2 and Algorithm 3, lines 10-13; Akrour et al. 2019).

A target ``beta_i = kappa + (H_0 - kappa) tau^(10 i / N)`` decays from the initial entropy
``H_0`` to ``kappa``. A Gaussian whose entropy ``H`` is below ``beta`` gets its standard deviation
scaled by ``c = exp((beta - H) / d)``, i.e. its covariance by ``c^2``, which raises the entropy by
``d log c = beta - H`` to exactly ``beta``. (Algorithm 3 line 13 writes ``Sigma~ = c Sigma~``; that
would only reach ``(beta + H) / 2``, so we follow the text, which scales the std.) The equality
variant rescales every state, up or down, to ``H = beta``.
"""

from __future__ import annotations

import torch

from trpl_ros.learning.projections import _checks
from trpl_ros.learning.projections.distances import entropy64


def target_entropy(iteration: int, total_iterations: int, initial_entropy: float,
                   final_entropy: float, temperature: float) -> float:
    """``beta_i = kappa + (H_0 - kappa) tau^(10 i / N)`` in nats.

    Parameters
    ----------
    iteration, total_iterations : int
        ``i`` and ``N`` (epochs), ``0 <= i <= N``, ``N >= 1``.
    initial_entropy, final_entropy : float
        ``H_0`` and the target ``kappa``, nats.
    temperature : float
        ``tau`` in (0, 1].
    """
    if total_iterations < 1:
        raise ValueError(f"total_iterations: expected >= 1, got {total_iterations}")
    if not 0 <= iteration <= total_iterations:
        raise ValueError(f"iteration: expected 0 <= i <= {total_iterations}, got {iteration}")
    if not 0.0 < temperature <= 1.0:
        raise ValueError(f"temperature: expected tau in (0, 1], got {temperature}")
    decay = temperature ** (10.0 * iteration / total_iterations)
    return final_entropy + (initial_entropy - final_entropy) * decay


def entropy_control(cov: torch.Tensor, target, diag: bool = True,
                    equality: bool = False) -> torch.Tensor:
    """Scale each state's covariance so its entropy is at least (``equality``: exactly) ``target``.

    Parameters
    ----------
    cov : Tensor, shape [*B, d] (variances, diag=True) or [*B, d, d] (SPD, diag=False)
        Usually the projected covariance.
    target : float or Tensor broadcastable to [*B]
        ``beta`` in nats, e.g. from :func:`target_entropy`.
    diag : bool
    equality : bool
        Rescale every state to ``H = beta`` instead of only those below it.

    Returns
    -------
    Tensor, same shape and dtype as ``cov``; differentiable. States already at or above the
    target (inequality variant) come back bit-identical.
    """
    cov = _checks._check_tensor("cov", cov)
    if cov.dim() < 1 or (not diag and (cov.dim() < 2 or cov.shape[-1] != cov.shape[-2])):
        raise ValueError(f"cov: expected {'[*B, d]' if diag else '[*B, d, d]'}, got {tuple(cov.shape)}")
    dim = cov.shape[-1]
    batch_shape = cov.shape[:-1] if diag else cov.shape[:-2]
    beta = torch.as_tensor(target, dtype=torch.float64, device=cov.device)
    try:
        beta = torch.broadcast_to(beta, batch_shape)
    except RuntimeError:
        raise ValueError(f"target: expected a float or shape broadcastable to {tuple(batch_shape)}, "
                         f"got {tuple(beta.shape)}") from None
    cov64 = cov.to(torch.float64)
    entropy = entropy64(cov64, diag)
    apply = torch.ones_like(entropy, dtype=torch.bool) if equality else entropy < beta
    gain = torch.where(apply, beta - entropy, torch.zeros_like(entropy))
    var_scale = torch.exp(2.0 * gain / dim)  # std scale c = exp(gain / d), cov scale c^2
    scaled = cov64 * var_scale.reshape(batch_shape + (1,) * (1 if diag else 2))
    mask = apply.reshape(batch_shape + (1,) * (1 if diag else 2))
    return torch.where(mask, scaled.to(cov.dtype), cov)
