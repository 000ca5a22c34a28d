"""MP3 samples: one (s_t, w_t, R_t^k, done) per planning segment (thesis sec. 4.2, eqs. 4.1-4.7).

A rollout calls the ``SegmentSampler`` once per replanning instant for all running episodes;
it draws w ~ pi_old(. | s) and records what the update needs (mean, covariance, log-prob).
``mp3_batch`` then turns the rollout's segments into the learning core's ``OnPolicyBatch``:

- with a critic: GAE over segments, delta = R_t^k + gamma^k V(s_{t+k}) - V(s_t) (eq. 4.2 treats a
  segment as one step discounted by gamma^k). The segment return R_t^k is the rollout's
  undiscounted sum of the segment's rewards, i.e. eq. 4.1 with gamma = 1 inside a segment, which
  is exact for the thesis' MP3 setting (gamma = 1.0, table B.2). k = T (MP3-BB) leaves one
  segment per episode and A = R - V(c).
- without a critic: A = G - mean(G) over the batch (G the return-to-go in segments; for MP3-BB
  the episode return), the constant baseline of black-box policy search; the value targets are G.

Episodes may end early (divergence, invalid trajectories); their later segment slots do not
exist and are never sampled.
"""

from __future__ import annotations

from typing import Optional

import numpy as np
import torch
from torch import nn

from trpl_ros.learning.algorithms.batch import OnPolicyBatch
from trpl_ros.learning.algorithms.gae import gae
from trpl_ros.learning.mp3_skill import policy_input
from trpl_ros.learning.policy import GaussianPolicy, gaussian_log_prob, gaussian_sample


class SegmentSampler:
    """The ``policy(obs) -> weights`` callable of one rollout: samples and records each call.

    Parameters
    ----------
    policy : GaussianPolicy
    horizon : int
        Control steps per episode T.
    replan_every : int or None
        k; None is MP3-BB (one call at k = 0).
    append_phase : bool
        Append t_k / T to the observation (``mp3_skill.policy_input``).
    generator : torch.Generator, optional
        Source of the weight samples; None with ``deterministic``.
    deterministic : bool
        Return the mean weights (evaluation) instead of samples.
    update_normalizer : bool
        Merge each call's observations into the policy's normalizer first (collection only).

    Attributes
    ----------
    records : list of dict
        Per call (= per segment slot): ``obs`` [A, obs_dim], ``actions``, ``mean`` [A, P],
        ``cov`` [A, P] or [A, P, P], ``log_probs`` [A], all torch float32 of the policy.
    """

    def __init__(self, policy: GaussianPolicy, horizon: int, replan_every: Optional[int], append_phase: bool,
                 generator: torch.Generator | None = None, deterministic: bool = False,
                 update_normalizer: bool = False):
        self.policy, self.horizon, self.replan_every = policy, int(horizon), replan_every
        self.append_phase, self.generator = append_phase, generator
        self.deterministic, self.update_normalizer = deterministic, update_normalizer
        self.records: list[dict[str, torch.Tensor]] = []

    def step_of_call(self, index: int) -> int:
        """Control step k of the ``index``-th replanning instant (all episodes replan together)."""
        return 0 if self.replan_every is None else index * int(self.replan_every)

    @torch.no_grad()
    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Weights [A, act_dim] (float64 numpy) for task observations ``obs`` [A, obs_dim]."""
        step_k = self.step_of_call(len(self.records))
        x = torch.as_tensor(policy_input(obs, step_k, self.horizon, self.append_phase), dtype=torch.float32)
        if self.update_normalizer:
            self.policy.obs_normalizer.update(x)
        # Row by row: an episode's weights are the same whether it is planned alone (planner_node)
        # or with the other running episodes (RolloutPool, record_episodes).
        mean, cov = self.policy.distribution_rows(x)
        if self.deterministic:
            actions = mean
        else:
            actions = gaussian_sample(mean, cov, self.policy.diag, self.generator)
        log_probs = gaussian_log_prob(actions, mean, cov, self.policy.diag)
        self.records.append({"obs": x, "actions": actions, "mean": mean, "cov": cov, "log_probs": log_probs})
        return actions.double().numpy()


def segment_table(segments, num_episodes: int) -> dict[str, np.ndarray]:
    """The rollout's segments as [S, E] tables (S segment slots, E episodes).

    Parameters
    ----------
    segments : sequence of SegmentBatch-like
        ``.episodes`` [A_s] (int), ``.returns`` [A_s], ``.done`` [A_s] (bool) per slot s.
    num_episodes : int

    Returns
    -------
    dict with ``returns`` [S, E] (0 where absent), ``dones`` [S, E] (True where absent or
    ended) and ``valid`` [S, E] (the sample exists).
    """
    s = len(segments)
    returns, valid = np.zeros((s, num_episodes)), np.zeros((s, num_episodes), bool)
    dones = np.ones((s, num_episodes), bool)
    for i, seg in enumerate(segments):
        episodes = np.asarray(seg.episodes, dtype=int)
        if np.unique(episodes).size != episodes.size:
            raise ValueError(f"segments[{i}].episodes: expected distinct episode indices, got {episodes}")
        returns[i, episodes] = seg.returns
        dones[i, episodes] = seg.done
        valid[i, episodes] = True
    dones[-1] = True  # every episode is over once the last slot has run (time limit = terminal: t/T is observed)
    return {"returns": returns, "dones": dones, "valid": valid}


def segment_advantages(returns: np.ndarray, dones: np.ndarray, valid: np.ndarray, values: Optional[np.ndarray],
                       gamma_segment: float, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """Advantages and value targets [S, E] of segment samples.

    Parameters
    ----------
    returns, dones, valid : arrays, shape [S, E]
        From ``segment_table``.
    values : array, shape [S, E], or None
        V_old(s) of each sample; None uses the batch-mean baseline of the returns-to-go.
    gamma_segment : float
        Discount from one segment to the next, gamma^k.
    lam : float
        GAE lambda (only with ``values``).

    Returns
    -------
    advantages, targets : arrays, shape [S, E]; entries where ``valid`` is False are 0.
    """
    if not (returns.shape == dones.shape == valid.shape) or returns.ndim != 2:
        raise ValueError(f"returns, dones, valid: expected equal shapes [S, E], got "
                         f"{returns.shape}, {dones.shape}, {valid.shape}")
    r = torch.as_tensor(np.where(valid, returns, 0.0), dtype=torch.float64)
    d = torch.as_tensor(dones)
    if values is None:
        # Return-to-go G_s = R_s + gamma^k (1 - done_s) G_{s+1}: GAE with V = 0 and lambda = 1.
        zeros = torch.zeros_like(r)
        _, g = gae(r, zeros, d, torch.zeros(r.shape[1], dtype=torch.float64), gamma_segment, 1.0)
        g = g.numpy()
        adv = np.where(valid, g - g[valid].mean(), 0.0)
        return adv, np.where(valid, g, 0.0)
    if values.shape != returns.shape:
        raise ValueError(f"values: expected shape {returns.shape} ([S, E]), got {values.shape}")
    v = torch.as_tensor(np.where(valid, values, 0.0), dtype=torch.float64)
    adv, targets = gae(r, v, d, torch.zeros(r.shape[1], dtype=torch.float64), gamma_segment, lam)
    return np.where(valid, adv.numpy(), 0.0), np.where(valid, targets.numpy(), 0.0)


def mp3_batch(sampler: SegmentSampler, segments, num_episodes: int, value_fn: Optional[nn.Module],
              gamma: float, lam: float) -> OnPolicyBatch:
    """The ``OnPolicyBatch`` of one MP3 rollout (samples ordered by segment slot, then episode).

    Parameters
    ----------
    sampler : SegmentSampler
        The one the rollout called; ``records[s]`` belongs to ``segments[s]``.
    segments : sequence of SegmentBatch-like (see ``segment_table``)
    num_episodes : int
    value_fn : nn.Module or None
        Critic V(s) [n] of policy inputs [n, obs_dim]; None: batch-mean baseline.
    gamma : float
        Per-step discount; segments are discounted by gamma^k.
    lam : float
        GAE lambda over segments.
    """
    if len(sampler.records) != len(segments):
        raise ValueError(f"segments: expected one per sampler call ({len(sampler.records)}), got {len(segments)}")
    table = segment_table(segments, num_episodes)
    valid = table["valid"]
    values = None
    if value_fn is not None:
        values = np.zeros(valid.shape)
        with torch.no_grad():
            for s, rec in enumerate(sampler.records):
                values[s, np.asarray(segments[s].episodes, dtype=int)] = value_fn(rec["obs"]).double().numpy()
    k = sampler.horizon if sampler.replan_every is None else int(sampler.replan_every)
    adv, targets = segment_advantages(table["returns"], table["dones"], valid, values, gamma ** k, lam)
    cat = lambda key: torch.cat([rec[key] for rec in sampler.records])  # noqa: E731
    rows = [(s, int(e)) for s, seg in enumerate(segments) for e in np.asarray(seg.episodes, dtype=int)]
    pick = lambda table_: torch.tensor([table_[s, e] for s, e in rows], dtype=torch.float32)  # noqa: E731
    return OnPolicyBatch(obs=cat("obs"), actions=cat("actions"), log_probs=cat("log_probs"),
                         advantages=pick(adv), returns=pick(targets), old_mean=cat("mean"), old_cov=cat("cov"),
                         values=None if values is None else pick(values))
