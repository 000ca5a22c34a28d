"""Vlearn: off-policy trust-region learning with a state-value critic (thesis ch. 5, Algorithm 1).

Three policies take part (thesis sec. 5.2.3): the network pi_phi that is optimized, pi_old (a
copy of pi_phi from the previous epoch; the trust-region centre) and the behaviour policy pi_b
that produced each replayed action, represented only by the log-density stored with the action.

Per update, on a batch B drawn from the replay buffer (Algorithm 1, lines 7-14):

    pi~       = TRPL(pi_phi, pi_old, eps_mu, eps_Sigma)                      (per state)
    rho       = min(pi~(a|s) / pi_b(a|s), eps_rho)
    critic i  : mean rho (V_i(s) - (r + gamma V~_i(s')))^2                   (eq. 5.4, Vlearn)
           or : mean (V_i(s) - ((1 - rho) V~_i(s) + rho (r + gamma V~_i(s'))))^2   (eq. 5.3, V-trace)
    every k-th: A = r + gamma min_i V_i(s') - min_i V_i(s), normalized,
                policy loss -mean(rho A) + alpha d(pi_phi, stopgrad pi~)
    targets   : V~_i <- tau V_i + (1 - tau) V~_i

Tanh squashing: the Gaussian lives on the pre-squash action u; the env gets
``low + (tanh(u) + 1) (high - low) / 2``. The buffer stores u and log N(u; pi_b). The tanh
Jacobian is the same for every policy at the same u, so pi~(a|s) / pi_b(a|s) equals the ratio
of the Gaussian densities of u exactly, and no Jacobian term is ever needed.

Layer normalization "before the first hidden layer" (thesis sec. 5.3) is read as
Linear -> LayerNorm -> activation in the first layer of every network; the inputs themselves are
already standardized by the observation normalizer, and a LayerNorm across a few raw features
would throw their scale away.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Optional

import torch
from torch import nn

from trpl_ros.learning import projections
from trpl_ros.learning.policy import GaussianPolicy, ValueNetwork, gaussian_log_prob, gaussian_sample

CRITIC_LOSSES = ("vlearn", "vtrace")


@dataclass
class VlearnConfig:
    """The ``algorithm`` section of a Vlearn experiment (defaults: thesis table C.1)."""

    name: str = "vlearn"
    """Selects the off-policy Vlearn trainer (``train`` dispatches on it)."""
    critic_loss: str = "vlearn"
    """Critic objective: vlearn (eq. 5.4, ratio on the loss) | vtrace (eq. 5.3, ratio on the target)."""
    gamma: float = 0.99
    """Discount factor."""
    lr: float = 5e-4
    """Adam learning rate of the policy."""
    critic_lr: float = 5e-4
    """Adam learning rate of the two critics."""
    batch_size: int = 64
    """Transitions per update, drawn uniformly with replacement from the buffer."""
    buffer_size: int = 500_000
    """Replay buffer capacity (transitions); the oldest are overwritten."""
    updates_per_epoch: int = 1000
    """Updates per epoch; one vector-env step (num_envs transitions) precedes each update."""
    learning_starts: int = 0
    """Transitions collected before the first update."""
    policy_update_interval: int = 2
    """The policy is updated after every this many critic updates (delayed policy updates)."""
    polyak: float = 5e-3
    """tau of the target critics: V~ <- tau V + (1 - tau) V~, after every critic update."""
    truncation: float = 1.0
    """eps_rho: importance ratios are truncated at this value."""
    projection: str = "kl"
    """TRPL projection: kl | w2 | frob."""
    mean_bound: float = 0.1
    """eps_mu around pi_old."""
    cov_bound: float = 0.0005
    """eps_Sigma around pi_old."""
    trust_region_coef: float = 10.0
    """alpha: weight of the trust-region regression loss."""
    normalize_advantages: bool = True
    """Standardize the one-step advantages per batch."""
    squash: bool = True
    """Tanh-squash actions into the env's Box bounds (needs finite bounds)."""
    layer_norm: bool = True
    """LayerNorm after the first linear layer of policy and critics."""
    max_grad_norm: Optional[float] = None
    """Global gradient-norm clip per network (not in table C.1); null disables it."""


def _check_vector(name: str, x: torch.Tensor, n: int | None = None) -> int:
    if not isinstance(x, torch.Tensor) or x.ndim != 1 or (n is not None and x.shape[0] != n):
        want = "[B]" if n is None else f"[{n}]"
        got = tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__
        raise ValueError(f"{name}: expected a tensor of shape {want}, got {got}")
    return x.shape[0]


# --------------------------------------------------------------------------- critic losses
def vlearn_critic_loss(values: torch.Tensor, targets: torch.Tensor, ratios: torch.Tensor) -> torch.Tensor:
    """The Vlearn critic objective (thesis eq. 5.4 with truncated ratios): mean rho (V - y)^2.

    Minimizing over a state-independent V on a fixed sample gives the self-normalized
    importance-sampling estimator sum(rho y) / sum(rho) (the thesis' bandit analysis).

    Parameters
    ----------
    values : Tensor, shape [B]
        V_theta(s), with gradient.
    targets : Tensor, shape [B]
        Bellman targets y = r + gamma V~(s') (treated as given; detach them for TD learning).
    ratios : Tensor, shape [B]
        Truncated importance ratios min(pi~/pi_b, eps_rho), >= 0.

    Returns
    -------
    Tensor, shape []
    """
    n = _check_vector("values", values)
    _check_vector("targets", targets, n)
    _check_vector("ratios", ratios, n)
    return (ratios * (values - targets).square()).mean()


def vtrace_critic_loss(values: torch.Tensor, targets: torch.Tensor, ratios: torch.Tensor,
                       target_values: torch.Tensor) -> torch.Tensor:
    """The one-step V-trace critic objective (thesis eq. 5.3): mean (V - ((1 - rho) V~ + rho y))^2.

    With ``target_values`` the optimized V itself (the bandit analysis) the minimizer is
    sum(rho^2 y) / sum(rho^2); with a frozen target network V~ it is the interpolated target.

    Parameters
    ----------
    values : Tensor, shape [B]
        V_theta(s).
    targets : Tensor, shape [B]
        Bellman targets y = r + gamma V~(s').
    ratios : Tensor, shape [B]
        Truncated importance ratios, >= 0.
    target_values : Tensor, shape [B]
        V~(s), the value the target falls back to as rho -> 0.

    Returns
    -------
    Tensor, shape []
    """
    n = _check_vector("values", values)
    _check_vector("targets", targets, n)
    _check_vector("ratios", ratios, n)
    _check_vector("target_values", target_values, n)
    return (values - ((1.0 - ratios) * target_values + ratios * targets)).square().mean()


def bellman_targets(rewards: torch.Tensor, next_values: torch.Tensor, dones: torch.Tensor,
                    gamma: float) -> torch.Tensor:
    """One-step targets r + gamma (1 - done) V(s') [B]; ``dones`` [B] marks true terminations."""
    n = _check_vector("rewards", rewards)
    _check_vector("next_values", next_values, n)
    _check_vector("dones", dones, n)
    return rewards + gamma * (~dones.bool()).to(rewards.dtype) * next_values


def truncated_ratios(log_probs: torch.Tensor, behaviour_log_probs: torch.Tensor, truncation: float) -> torch.Tensor:
    """min(exp(log pi - log pi_b), eps_rho) [B], computed in the inputs' dtype."""
    n = _check_vector("log_probs", log_probs)
    _check_vector("behaviour_log_probs", behaviour_log_probs, n)
    if not truncation > 0:
        raise ValueError(f"truncation: expected eps_rho > 0, got {truncation}")
    return torch.exp(log_probs - behaviour_log_probs).clamp(max=truncation)


def normalize(x: torch.Tensor) -> torch.Tensor:
    """(x - mean) / (std + 1e-8) over [B] (population std); unchanged for B = 1."""
    if x.shape[0] < 2:
        return x
    return (x - x.mean()) / (x.std(unbiased=False) + 1e-8)


# --------------------------------------------------------------------------- replay buffer
@dataclass
class ReplayBatch:
    """Transitions (s, u, r, s', done, log pi_b(u|s)) drawn from a :class:`ReplayBuffer`.

    Attributes
    ----------
    obs, next_obs : Tensor, shape [B, obs_dim]
        Raw observations before and after the step (``next_obs`` is the final observation of an
        episode that ended at this step).
    actions : Tensor, shape [B, act_dim]
        Pre-squash Gaussian samples u.
    rewards : Tensor, shape [B]
    dones : Tensor of bool, shape [B]
        True terminations (no bootstrap); time-limit truncations are False.
    log_probs : Tensor, shape [B]
        log N(u; pi_b(.|s)), the behaviour density of the mixture component that acted.
    """

    obs: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    next_obs: torch.Tensor
    dones: torch.Tensor
    log_probs: torch.Tensor

    def __post_init__(self) -> None:
        n = self.obs.shape[0] if self.obs.ndim == 2 else -1
        if n < 0:
            raise ValueError(f"obs: expected shape [B, obs_dim], got {tuple(self.obs.shape)}")
        for name in ("actions", "next_obs"):
            x = getattr(self, name)
            if x.ndim != 2 or x.shape[0] != n:
                raise ValueError(f"{name}: expected shape [{n}, dim], got {tuple(x.shape)}")
        if self.next_obs.shape != self.obs.shape:
            raise ValueError(f"next_obs: expected shape {tuple(self.obs.shape)} like obs, got {tuple(self.next_obs.shape)}")
        for name in ("rewards", "dones", "log_probs"):
            _check_vector(name, getattr(self, name), n)

    def __len__(self) -> int:
        return self.obs.shape[0]


def episode_transitions(obs: torch.Tensor, actions: torch.Tensor, rewards: torch.Tensor,
                        log_probs: torch.Tensor, terminated: bool) -> ReplayBatch:
    """The T transitions of one recorded episode (e.g. one ``/learner/episodes`` message).

    Parameters
    ----------
    obs : Tensor, shape [T + 1, obs_dim]
        Observations s_0 .. s_T (s_T: the final observation).
    actions : Tensor, shape [T, act_dim]
        Pre-squash actions u_t of the acting policy.
    rewards : Tensor, shape [T]
    log_probs : Tensor, shape [T]
        log pi_b(u_t | s_t) of the policy version that acted (off-policy data from any stack).
    terminated : bool
        True if s_T is terminal (no bootstrap); False for a time-limit end.

    Returns
    -------
    ReplayBatch of T transitions; only the last can be done.
    """
    if obs.ndim != 2 or obs.shape[0] < 2:
        raise ValueError(f"obs: expected shape [T + 1, obs_dim] with T >= 1, got {tuple(obs.shape)}")
    steps = obs.shape[0] - 1
    if actions.ndim != 2 or actions.shape[0] != steps:
        raise ValueError(f"actions: expected shape [{steps}, act_dim] (one per step), got {tuple(actions.shape)}")
    _check_vector("rewards", rewards, steps)
    _check_vector("log_probs", log_probs, steps)
    dones = torch.zeros(steps, dtype=torch.bool)
    dones[-1] = bool(terminated)
    return ReplayBatch(obs=obs[:-1], actions=actions, rewards=rewards, next_obs=obs[1:], dones=dones,
                       log_probs=log_probs)


class ReplayBuffer:
    """A ring buffer of transitions with uniform sampling (with replacement).

    Parameters
    ----------
    capacity : int
        Transitions kept; adding beyond it overwrites the oldest.
    obs_dim, act_dim : int
    """

    _FIELDS = ("obs", "actions", "rewards", "next_obs", "dones", "log_probs")

    def __init__(self, capacity: int, obs_dim: int, act_dim: int):
        if capacity < 1 or obs_dim < 1 or act_dim < 1:
            raise ValueError(f"capacity, obs_dim, act_dim: expected positive ints, got {capacity}, {obs_dim}, {act_dim}")
        self.capacity, self.obs_dim, self.act_dim = int(capacity), obs_dim, act_dim
        self.storage = {
            "obs": torch.zeros(self.capacity, obs_dim), "actions": torch.zeros(self.capacity, act_dim),
            "rewards": torch.zeros(self.capacity), "next_obs": torch.zeros(self.capacity, obs_dim),
            "dones": torch.zeros(self.capacity, dtype=torch.bool), "log_probs": torch.zeros(self.capacity),
        }
        self.position = 0
        """Index the next transition is written to."""
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add(self, batch: ReplayBatch) -> None:
        """Append the transitions of ``batch`` (obs [n, obs_dim], actions [n, act_dim], ...)."""
        if batch.obs.shape[1] != self.obs_dim or batch.actions.shape[1] != self.act_dim:
            raise ValueError(f"batch: expected obs [n, {self.obs_dim}] and actions [n, {self.act_dim}], "
                             f"got {tuple(batch.obs.shape)} and {tuple(batch.actions.shape)}")
        n = len(batch)
        if n > self.capacity:  # only the newest `capacity` survive anyway
            batch = ReplayBatch(**{f: getattr(batch, f)[n - self.capacity:] for f in self._FIELDS})
            n = self.capacity
        idx = (self.position + torch.arange(n)) % self.capacity
        for f in self._FIELDS:
            self.storage[f][idx] = getattr(batch, f).detach().to(self.storage[f].dtype)
        self.position = (self.position + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch_size: int, generator: torch.Generator | None = None) -> ReplayBatch:
        """``batch_size`` transitions drawn uniformly with replacement."""
        if self.size == 0:
            raise ValueError("buffer: cannot sample from an empty replay buffer; add transitions first")
        if batch_size < 1:
            raise ValueError(f"batch_size: expected a positive int, got {batch_size}")
        idx = torch.randint(self.size, (batch_size,), generator=generator)
        return ReplayBatch(**{f: self.storage[f][idx] for f in self._FIELDS})

    def state_tensors(self, prefix: str = "buffer") -> dict[str, torch.Tensor]:
        """The filled part as tensors ``prefix/<field>`` plus ``prefix/position`` (for checkpoints)."""
        out = {f"{prefix}/{f}": self.storage[f][: self.size] for f in self._FIELDS}
        out[f"{prefix}/position"] = torch.tensor(self.position)
        return out

    def load_state_tensors(self, tensors: dict[str, torch.Tensor], prefix: str = "buffer") -> None:
        """Inverse of :meth:`state_tensors`; raises ValueError if the shapes do not fit."""
        size = tensors[f"{prefix}/obs"].shape[0]
        if size > self.capacity:
            raise ValueError(f"{prefix}: {size} stored transitions exceed the capacity {self.capacity}")
        for f in self._FIELDS:
            data = tensors[f"{prefix}/{f}"]
            if data.shape[1:] != self.storage[f].shape[1:] or data.shape[0] != size:
                raise ValueError(f"{prefix}/{f}: expected shape [{size}, *{tuple(self.storage[f].shape[1:])}], "
                                 f"got {tuple(data.shape)}")
        position = int(tensors[f"{prefix}/position"])
        if not 0 <= position <= size:
            raise ValueError(f"{prefix}/position: expected 0 <= position <= {size}, got {position}")
        if size == self.capacity:  # the same ring: rows stay where they were (exact resume)
            order, self.position = torch.arange(size), position % self.capacity
        else:  # a larger buffer than the saved one: oldest first, so the next add appends
            order, self.position = torch.roll(torch.arange(size), -position), size
        for f in self._FIELDS:
            self.storage[f][:size] = tensors[f"{prefix}/{f}"][order]
        self.size = size


# --------------------------------------------------------------------------- networks
def with_layer_norm(trunk: nn.Sequential) -> nn.Sequential:
    """``trunk`` (Linear, act, Linear, act, ...) with a LayerNorm after its first Linear."""
    if len(trunk) == 0 or not isinstance(trunk[0], nn.Linear):
        raise ValueError("trunk: expected an nn.Sequential that starts with an nn.Linear")
    return nn.Sequential(trunk[0], nn.LayerNorm(trunk[0].out_features), *list(trunk)[1:])


def squash(actions: torch.Tensor, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
    """Map pre-squash actions u [*B, d] into the box [low, high] [d]: low + (tanh u + 1)(high - low)/2."""
    if actions.shape[-1] != low.shape[-1] or low.shape != high.shape:
        raise ValueError(f"low, high: expected shape [{actions.shape[-1]}] like the last axis of actions, "
                         f"got {tuple(low.shape)}, {tuple(high.shape)}")
    return low + (torch.tanh(actions) + 1.0) * 0.5 * (high - low)


@torch.no_grad()
def polyak_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """theta~ <- tau theta + (1 - tau) theta~ for parameters; buffers (normalizer stats) are copied."""
    if not 0.0 <= tau <= 1.0:
        raise ValueError(f"tau: expected 0 <= tau <= 1, got {tau}")
    for t, s in zip(target.parameters(), source.parameters()):
        t.lerp_(s, tau)
    for t, s in zip(target.buffers(), source.buffers()):
        t.copy_(s)


# --------------------------------------------------------------------------- policy loss
def vlearn_policy_loss(mean: torch.Tensor, cov: torch.Tensor, proj_mean: torch.Tensor, proj_cov: torch.Tensor,
                       actions: torch.Tensor, behaviour_log_probs: torch.Tensor, advantages: torch.Tensor,
                       cfg: VlearnConfig, diag: bool) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Algorithm 1, line 13: -mean(min(pi~/pi_b, eps_rho) A) + alpha d(pi_phi, stopgrad pi~).

    Parameters
    ----------
    mean, cov : Tensor, shape [B, d] and [B, d] or [B, d, d]
        The network's distribution pi_phi at the batch states (with gradient).
    proj_mean, proj_cov : Tensor, same shapes
        pi~ = TRPL(pi_phi, pi_old) (with gradient through the projection).
    actions : Tensor, shape [B, d]
        Pre-squash actions u.
    behaviour_log_probs : Tensor, shape [B]
    advantages : Tensor, shape [B]
        Already normalized if wanted; treated as constants.
    cfg : VlearnConfig
        ``truncation``, ``projection``, ``trust_region_coef``.

    Returns
    -------
    loss : Tensor, shape [] (float64)
    metrics : dict of str to scalar Tensor
        ``losses/policy`` and ``losses/trust_region``.
    """
    n = _check_vector("advantages", advantages)
    if actions.shape != proj_mean.shape or actions.shape[0] != n:
        raise ValueError(f"actions: expected shape {tuple(proj_mean.shape)} like proj_mean, got {tuple(actions.shape)}")
    log_prob = gaussian_log_prob(actions.double(), proj_mean.double(), proj_cov.double(), diag)
    ratios = truncated_ratios(log_prob, behaviour_log_probs.double(), cfg.truncation)
    policy_loss = -(ratios * advantages.detach().double()).mean()
    tr_loss = projections.trust_region_loss(cfg.projection, mean.double(), cov.double(), proj_mean.double(),
                                            proj_cov.double(), diag=diag)
    return policy_loss + cfg.trust_region_coef * tr_loss, {"losses/policy": policy_loss.detach(),
                                                           "losses/trust_region": tr_loss.detach()}


# --------------------------------------------------------------------------- the agent
def _clip_and_step(optimizer: torch.optim.Optimizer, loss: torch.Tensor, groups: list[list[torch.Tensor]],
                   max_grad_norm: Optional[float]) -> float:
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    norms = []
    for params in groups:
        params = [p for p in params if p.grad is not None]
        if max_grad_norm is None:
            norms.append(torch.linalg.vector_norm(torch.stack([p.grad.norm() for p in params])))
        else:
            norms.append(nn.utils.clip_grad_norm_(params, max_grad_norm))
    optimizer.step()
    return float(max(norms))


class VlearnAgent(nn.Module):
    """The learning state of Algorithm 1: pi_phi, pi_old, twin critics, their targets, optimizers.

    Parameters
    ----------
    policy : GaussianPolicy
        pi_phi; pi_old starts as a copy. Use :func:`with_layer_norm` on its trunk beforehand if
        wanted (:func:`make_agent` does).
    critics : sequence of two ValueNetwork
        Independently initialized; the targets start as copies.
    cfg : VlearnConfig
    """

    def __init__(self, policy: GaussianPolicy, critics: list[ValueNetwork], cfg: VlearnConfig):
        super().__init__()
        if cfg.critic_loss not in CRITIC_LOSSES:
            raise ValueError(f"cfg.critic_loss: expected one of {CRITIC_LOSSES}, got {cfg.critic_loss!r}")
        if len(critics) != 2:
            raise ValueError(f"critics: expected two value networks (twin critics), got {len(critics)}")
        if cfg.policy_update_interval < 1:
            raise ValueError(f"cfg.policy_update_interval: expected >= 1, got {cfg.policy_update_interval}")
        self.cfg = cfg
        self.policy = policy
        self.old_policy = copy.deepcopy(policy).requires_grad_(False)
        self.critics = nn.ModuleList(critics)
        self.target_critics = copy.deepcopy(self.critics).requires_grad_(False)
        self.policy_optimizer = torch.optim.Adam(policy.parameters(), lr=cfg.lr)
        self.critic_optimizer = torch.optim.Adam(self.critics.parameters(), lr=cfg.critic_lr)
        self.register_buffer("critic_updates", torch.zeros((), dtype=torch.int64))
        self.register_buffer("policy_updates", torch.zeros((), dtype=torch.int64))

    @torch.no_grad()
    def act(self, obs: torch.Tensor, generator: torch.Generator | None = None
            ) -> tuple[torch.Tensor, torch.Tensor]:
        """Sample pre-squash actions u ~ pi_phi(.|obs) [n, d] and their log-densities [n]."""
        mean, cov = self.policy.distribution(obs)
        actions = gaussian_sample(mean, cov, self.policy.diag, generator)
        return actions, gaussian_log_prob(actions, mean, cov, self.policy.diag)

    def update_normalizers(self, obs: torch.Tensor) -> None:
        """Merge collected observations [n, obs_dim] into the policy's and critics' statistics."""
        self.policy.obs_normalizer.update(obs)
        for critic in self.critics:
            critic.obs_normalizer.update(obs)

    def project(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, dict]:
        """pi_phi at ``obs`` [B, obs_dim] and its projection pi~ onto the trust region of pi_old.

        Returns mean, cov (network, with gradient), proj_mean, proj_cov (float64, with gradient)
        and the ``projection/*`` statistics.
        """
        mean, cov = self.policy.distribution(obs)
        with torch.no_grad():
            old_mean, old_cov = self.old_policy.distribution(obs)
        c = self.cfg
        proj_mean, proj_cov, stats = projections.project_with_stats(
            c.projection, mean.double(), cov.double(), old_mean.double(), old_cov.double(),
            c.mean_bound, c.cov_bound, diag=self.policy.diag)
        return mean, cov, proj_mean, proj_cov, stats.as_dict()

    @torch.no_grad()
    def importance_ratios(self, batch: ReplayBatch) -> torch.Tensor:
        """min(pi~(u|s) / pi_b(u|s), eps_rho) [B] with pi~ the *projected* current policy."""
        _, _, proj_mean, proj_cov, _ = self.project(batch.obs)
        return self._ratios(batch, proj_mean, proj_cov)

    def _ratios(self, batch: ReplayBatch, proj_mean: torch.Tensor, proj_cov: torch.Tensor) -> torch.Tensor:
        log_prob = gaussian_log_prob(batch.actions.double(), proj_mean.detach(), proj_cov.detach(), self.policy.diag)
        return truncated_ratios(log_prob, batch.log_probs.double(), self.cfg.truncation).float()

    def critic_losses(self, batch: ReplayBatch, ratios: torch.Tensor) -> list[torch.Tensor]:
        """Algorithm 1, line 10 for i = 1, 2: each critic against its own target network."""
        losses = []
        for critic, target in zip(self.critics, self.target_critics):
            with torch.no_grad():
                targets = bellman_targets(batch.rewards, target(batch.next_obs), batch.dones, self.cfg.gamma)
            values = critic(batch.obs)
            if self.cfg.critic_loss == "vlearn":
                losses.append(vlearn_critic_loss(values, targets, ratios))
            else:
                with torch.no_grad():
                    target_values = target(batch.obs)
                losses.append(vtrace_critic_loss(values, targets, ratios, target_values))
        return losses

    @torch.no_grad()
    def advantages(self, batch: ReplayBatch) -> torch.Tensor:
        """A = r + gamma (1 - done) min_i V_i(s') - min_i V_i(s) [B] (Algorithm 1, line 12), normalized if set."""
        v = torch.stack([critic(batch.obs) for critic in self.critics]).amin(0)
        v_next = torch.stack([critic(batch.next_obs) for critic in self.critics]).amin(0)
        adv = bellman_targets(batch.rewards, v_next, batch.dones, self.cfg.gamma) - v
        return normalize(adv) if self.cfg.normalize_advantages else adv

    def update(self, batch: ReplayBatch) -> dict[str, float]:
        """One pass of Algorithm 1, lines 8-14 on ``batch``; returns namespaced diagnostics.

        The policy is updated after every ``policy_update_interval``-th critic update, with
        advantages from the critics just updated.
        """
        c = self.cfg
        policy_step = (int(self.critic_updates) + 1) % c.policy_update_interval == 0
        # pi_phi does not change during the critic step, so one projection serves both losses.
        with torch.set_grad_enabled(policy_step):
            mean, cov, proj_mean, proj_cov, stats = self.project(batch.obs)
        ratios = self._ratios(batch, proj_mean, proj_cov)
        losses = self.critic_losses(batch, ratios)
        critic_norm = _clip_and_step(self.critic_optimizer, sum(losses),
                                     [list(critic.parameters()) for critic in self.critics], c.max_grad_norm)
        self.critic_updates += 1
        metrics = {"losses/critic": float(losses[0].detach()), "losses/critic_2": float(losses[1].detach()),
                   "losses/critic_grad_norm": critic_norm, "vlearn/ratio_mean": float(ratios.mean()),
                   "vlearn/ratio_truncated_fraction": float((ratios >= c.truncation).float().mean()),
                   **stats}
        if policy_step:
            adv = self.advantages(batch)
            loss, terms = vlearn_policy_loss(mean, cov, proj_mean, proj_cov, batch.actions, batch.log_probs, adv,
                                             c, self.policy.diag)
            metrics["losses/policy_grad_norm"] = _clip_and_step(self.policy_optimizer, loss,
                                                                [list(self.policy.parameters())], c.max_grad_norm)
            self.policy_updates += 1
            metrics.update({k: float(v) for k, v in terms.items()})
        for critic, target in zip(self.critics, self.target_critics):
            polyak_update(target, critic, c.polyak)
        return metrics

    @torch.no_grad()
    def end_epoch(self) -> None:
        """Algorithm 1, line 15: pi_old <- pi_phi (weights and normalizer statistics)."""
        self.old_policy.load_state_dict(self.policy.state_dict())


def make_agent(policy: GaussianPolicy, obs_dim: int, value_hidden, value_activation: str, cfg: VlearnConfig,
               normalize_obs: bool = True, obs_clip: float = 10.0) -> VlearnAgent:
    """A :class:`VlearnAgent` around ``policy`` with two fresh critics; LayerNorm inserted if ``cfg.layer_norm``."""
    critics = [ValueNetwork(obs_dim, value_hidden, value_activation, normalize_obs, obs_clip) for _ in range(2)]
    if cfg.layer_norm:
        policy.trunk = with_layer_norm(policy.trunk)
        for critic in critics:
            critic.trunk = with_layer_norm(critic.trunk)
    return VlearnAgent(policy, critics, cfg)

