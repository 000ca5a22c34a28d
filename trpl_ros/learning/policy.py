"""Gaussian policies and value networks with the observation normalizer inside.

The normalizer statistics are buffers of the network (as in Brax), so a saved policy always
acts like the trained one; they change only when the trainer calls ``update`` during
collection, so evaluation sees them frozen.

Initialization follows the thesis' code: orthogonal weights, gain sqrt(2) on hidden layers,
0.01 on the mean head (actions start near zero), 1.0 on the value head, zero biases.
Standard deviations are ``softplus(x) + min_std`` so they can never reach zero.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import nn

_ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU, "silu": nn.SiLU}
_COV_TYPES = ("diag", "full")


def _check_last_dim(name: str, x: torch.Tensor, dim: int, what: str) -> None:
    if x.ndim < 1 or x.shape[-1] != dim:
        raise ValueError(f"{name}: expected shape [*batch, {dim}] ({what}), got {tuple(x.shape)}")


class ObsNormalizer(nn.Module):
    """Running mean / variance of observations; ``forward`` standardizes and clips.

    Statistics are float64 buffers merged with Chan et al.'s parallel update, so the result
    does not depend on how the data was split into calls.

    Parameters
    ----------
    obs_dim : int
        Size of the last observation axis.
    clip : float
        Standardized observations are clipped to [-clip, clip].
    enabled : bool
        If False, ``forward`` is the identity and ``update`` does nothing.
    """

    def __init__(self, obs_dim: int, clip: float = 10.0, enabled: bool = True, eps: float = 1e-8):
        super().__init__()
        if obs_dim < 1:
            raise ValueError(f"obs_dim: expected a positive int, got {obs_dim}")
        self.obs_dim, self.clip, self.enabled, self.eps = obs_dim, float(clip), enabled, eps
        self.register_buffer("mean", torch.zeros(obs_dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(obs_dim, dtype=torch.float64))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))

    @torch.no_grad()
    def update(self, obs: torch.Tensor) -> None:
        """Merge a batch of observations ``obs`` [*batch, obs_dim] into the statistics."""
        _check_last_dim("obs", obs, self.obs_dim, "observations")
        if not self.enabled:
            return
        x = obs.reshape(-1, self.obs_dim).to(torch.float64)
        n = x.shape[0]
        if n == 0:
            return
        b_mean = x.mean(0)
        b_var = x.var(0, unbiased=False)
        total = self.count + n
        delta = b_mean - self.mean
        m2 = self.var * self.count + b_var * n + delta.square() * self.count * n / total
        self.mean.add_(delta * n / total)
        self.var.copy_(m2 / total)
        self.count.copy_(total)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Standardized, clipped observations [*batch, obs_dim], in ``obs``' dtype."""
        _check_last_dim("obs", obs, self.obs_dim, "observations")
        if not self.enabled or self.count == 0:
            return obs
        z = (obs.to(torch.float64) - self.mean) / torch.sqrt(self.var + self.eps)
        return z.clamp(-self.clip, self.clip).to(obs.dtype)


def _mlp(in_dim: int, hidden: Sequence[int], activation: str) -> tuple[nn.Sequential, int]:
    if activation not in _ACTIVATIONS:
        raise ValueError(f"activation: expected one of {sorted(_ACTIVATIONS)}, got {activation!r}")
    layers: list[nn.Module] = []
    size = in_dim
    for h in hidden:
        linear = nn.Linear(size, int(h))
        _orthogonal(linear, math.sqrt(2.0))
        layers += [linear, _ACTIVATIONS[activation]()]
        size = int(h)
    return nn.Sequential(*layers), size


def _orthogonal(linear: nn.Linear, gain: float) -> None:
    nn.init.orthogonal_(linear.weight, gain=gain)
    nn.init.zeros_(linear.bias)


def _inv_softplus(y: float) -> float:
    return y + math.log(-math.expm1(-y))


def gaussian_log_prob(actions: torch.Tensor, mean: torch.Tensor, cov: torch.Tensor, diag: bool) -> torch.Tensor:
    """Log-density of ``actions`` under N(mean, cov).

    Parameters
    ----------
    actions, mean : Tensor, shape [*batch, d]
    cov : Tensor, shape [*batch, d] (variances, ``diag``) or [*batch, d, d] (SPD)

    Returns
    -------
    Tensor, shape [*batch]
    """
    d = mean.shape[-1]
    diff = actions - mean
    if diag:
        maha = (diff.square() / cov).sum(-1)
        logdet = torch.log(cov).sum(-1)
    else:
        chol = torch.linalg.cholesky(cov)
        z = torch.linalg.solve_triangular(chol, diff.unsqueeze(-1), upper=False).squeeze(-1)
        maha = z.square().sum(-1)
        logdet = 2.0 * torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1)
    return -0.5 * (maha + logdet + d * math.log(2.0 * math.pi))


def gaussian_sample(mean: torch.Tensor, cov: torch.Tensor, diag: bool,
                    generator: torch.Generator | None = None) -> torch.Tensor:
    """Draw one sample [*batch, d] from N(mean, cov); randomness only from ``generator``."""
    eps = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=mean.device)
    if diag:
        return mean + torch.sqrt(cov) * eps
    return mean + (torch.linalg.cholesky(cov) @ eps.unsqueeze(-1)).squeeze(-1)


class GaussianPolicy(nn.Module):
    """pi(a | s) = N(mu(s), Sigma(s)) with an MLP mean and a diagonal or full covariance.

    Parameters
    ----------
    obs_dim, act_dim : int
        Observation and action sizes.
    hidden : sequence of int
        Hidden layer widths of the mean (and contextual covariance) network.
    activation : {"tanh", "relu", "elu", "silu"}
    cov_type : {"diag", "full"}
        ``diag``: ``distribution`` returns variances [*batch, d]; ``full``: SPD [*batch, d, d]
        built from a Cholesky factor whose diagonal is ``softplus(.) + min_std``.
    contextual_std : bool
        If True the covariance is a head on the shared trunk; else a free parameter.
    init_std, min_std : float
        Initial and smallest standard deviation (per action dimension).
    normalize_obs : bool, obs_clip : float
        Settings of the internal ``ObsNormalizer``.
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int] = (256, 256),
                 activation: str = "tanh", cov_type: str = "diag", contextual_std: bool = False,
                 init_std: float = 1.0, min_std: float = 1e-5, normalize_obs: bool = True,
                 obs_clip: float = 10.0):
        super().__init__()
        if act_dim < 1:
            raise ValueError(f"act_dim: expected a positive int, got {act_dim}")
        if cov_type not in _COV_TYPES:
            raise ValueError(f"cov_type: expected one of {_COV_TYPES}, got {cov_type!r}")
        if not init_std > min_std >= 0:
            raise ValueError(f"init_std, min_std: expected init_std > min_std >= 0, got {init_std}, {min_std}")
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.cov_type, self.contextual_std, self.min_std = cov_type, contextual_std, min_std
        self.obs_normalizer = ObsNormalizer(obs_dim, obs_clip, enabled=normalize_obs)
        self.trunk, width = _mlp(obs_dim, hidden, activation)
        self.mean_head = nn.Linear(width, act_dim)
        _orthogonal(self.mean_head, 0.01)

        self._std_bias = _inv_softplus(init_std - min_std)
        n_off = act_dim * (act_dim - 1) // 2 if cov_type == "full" else 0
        n_cov = act_dim + n_off
        if contextual_std:
            self.cov_head = nn.Linear(width, n_cov)
            _orthogonal(self.cov_head, 0.01)
            with torch.no_grad():
                self.cov_head.bias[:act_dim] = self._std_bias
        else:
            init = torch.zeros(n_cov)
            init[:act_dim] = self._std_bias
            self.cov_param = nn.Parameter(init)
        self.register_buffer("_tril", torch.tril_indices(act_dim, act_dim, offset=-1), persistent=False)

    @property
    def diag(self) -> bool:
        return self.cov_type == "diag"

    def distribution(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean [*batch, d] and covariance ([*batch, d] variances or [*batch, d, d]) at ``obs``.

        ``obs`` [*batch, obs_dim] are raw observations; normalization happens here.
        """
        _check_last_dim("obs", obs, self.obs_dim, "observations")
        features = self.trunk(self.obs_normalizer(obs))
        mean = self.mean_head(features)
        if self.contextual_std:
            raw = self.cov_head(features)
        else:
            raw = self.cov_param.expand(*mean.shape[:-1], self.cov_param.shape[0])
        d = self.act_dim
        std = nn.functional.softplus(raw[..., :d]) + self.min_std
        if self.diag:
            return mean, std.square()
        chol = torch.diag_embed(std)
        if d > 1:
            lower = torch.zeros_like(chol)
            lower[..., self._tril[0], self._tril[1]] = raw[..., d:]
            chol = chol + lower
        return mean, chol @ chol.transpose(-1, -2)

    def distribution_rows(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``distribution(obs)``, evaluated one observation at a time: the floats of each row do
        not depend on the rest of the batch.

        CPU float32 matrix products sum in an order that depends on the batch size (a batch of
        one takes another kernel than a batch of several), so the batched ``distribution`` of an
        observation can differ from its distribution alone in the last bits (about 1e-7
        relative). Acting goes through this method: a planner node evaluates one episode per
        call, in-process rollouts all running episodes at once, and both must give the same
        weights bit for bit. Training (log-probs, update) keeps the batched ``distribution``.
        """
        _check_last_dim("obs", obs, self.obs_dim, "observations")
        flat = obs.reshape(-1, self.obs_dim)
        if flat.shape[0] <= 1:
            mean, cov = self.distribution(flat)
        else:
            rows = [self.distribution(flat[i:i + 1]) for i in range(flat.shape[0])]
            mean, cov = torch.cat([m for m, _ in rows]), torch.cat([c for _, c in rows])
        batch = obs.shape[:-1]
        return mean.reshape(*batch, *mean.shape[1:]), cov.reshape(*batch, *cov.shape[1:])

    def log_prob(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """log pi(actions | obs), shape [*batch]; ``actions`` [*batch, act_dim]."""
        _check_last_dim("actions", actions, self.act_dim, "actions")
        mean, cov = self.distribution(obs)
        return gaussian_log_prob(actions, mean, cov, self.diag)

    def sample(self, obs: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """One action per observation, [*batch, act_dim], drawn with ``generator``."""
        mean, cov = self.distribution(obs)
        return gaussian_sample(mean, cov, self.diag, generator)

    def mode(self, obs: torch.Tensor) -> torch.Tensor:
        """The mean action [*batch, act_dim] (deterministic evaluation), per observation
        independent of the batch (``distribution_rows``)."""
        return self.distribution_rows(obs)[0]


class ValueNetwork(nn.Module):
    """V(s): an MLP with its own observation normalizer; returns values [*batch].

    Parameters
    ----------
    obs_dim : int
    hidden : sequence of int
    activation : str
    normalize_obs : bool
    obs_clip : float
    normalize_targets : bool
        Predict in standardized units: V(s) = mu + sigma * f(s), where (mu, sigma) are set from
        the value targets by ``fit_target_scale`` before each fit, and the head is rescaled so
        that every prediction is unchanged by the new statistics (the output-preserving step of
        PopArt, van Hasselt et al. 2016). Without it the network must reach the targets' scale
        through its last layer: segment returns of about -200 leave a unit-gain head at lr 3e-4
        explaining none of the variance after thousands of Adam steps.
    """

    def __init__(self, obs_dim: int, hidden: Sequence[int] = (256, 256), activation: str = "tanh",
                 normalize_obs: bool = True, obs_clip: float = 10.0, normalize_targets: bool = False):
        super().__init__()
        self.obs_dim = obs_dim
        self.obs_normalizer = ObsNormalizer(obs_dim, obs_clip, enabled=normalize_obs)
        self.trunk, width = _mlp(obs_dim, hidden, activation)
        self.head = nn.Linear(width, 1)
        _orthogonal(self.head, 1.0)
        self.normalize_targets = bool(normalize_targets)
        if self.normalize_targets:
            self.register_buffer("target_mean", torch.zeros((), dtype=torch.float64))
            self.register_buffer("target_std", torch.ones((), dtype=torch.float64))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Values [*batch] of raw observations ``obs`` [*batch, obs_dim]."""
        _check_last_dim("obs", obs, self.obs_dim, "observations")
        out = self.head(self.trunk(self.obs_normalizer(obs))).squeeze(-1)
        if self.normalize_targets:
            out = out * self.target_std.to(out.dtype) + self.target_mean.to(out.dtype)
        return out

    @torch.no_grad()
    def fit_target_scale(self, targets: torch.Tensor, min_std: float = 1e-3) -> None:
        """Set (mu, sigma) to the mean and std of ``targets`` [n] (sigma >= ``min_std``) and
        rescale the head so that V(s) stays the same for every s. No-op when disabled."""
        if not self.normalize_targets or targets.numel() == 0:
            return
        t = targets.detach().to(torch.float64).reshape(-1)
        if not torch.isfinite(t).all():
            raise ValueError("targets: expected finite value targets, got NaN or inf")
        mean, std = t.mean(), t.std(unbiased=False).clamp_min(min_std)
        old_mean, old_std = self.target_mean.clone(), self.target_std.clone()
        w, b = self.head.weight, self.head.bias
        w.copy_((w.double() * old_std / std).to(w.dtype))
        b.copy_(((b.double() * old_std + old_mean - mean) / std).to(b.dtype))
        self.target_mean.copy_(mean)
        self.target_std.copy_(std)
