"""Vlearn maths: the thesis' bandit analysis as exact minimizers, V-trace vs Vlearn (fig. 5.1),
truncated ratios of the *projected* policy, twin critics against their own targets, Polyak
targets, delayed policy updates, pi_old, the replay buffer and bad input."""

import math

import pytest
import torch

from trpl_ros.learning import projections
from trpl_ros.learning.algorithms.vlearn import (ReplayBatch, ReplayBuffer, VlearnConfig, bellman_targets,
                                                 episode_transitions, make_agent, polyak_update, squash,
                                                 truncated_ratios, vlearn_critic_loss, vlearn_policy_loss,
                                                 vtrace_critic_loss, with_layer_norm)
from trpl_ros.learning.policy import GaussianPolicy, gaussian_log_prob

torch.set_num_threads(1)
F64 = torch.float64


def _bandit_sample(n=50, seed=0):
    g = torch.Generator().manual_seed(seed)
    rewards = torch.randn(n, generator=g, dtype=F64) * 2.0 + 1.0
    # Truncated ratios in (0, 1], a third of them exactly at eps_rho = 1.
    ratios = torch.rand(n, generator=g, dtype=F64).clamp(min=0.02)
    ratios[: n // 3] = 1.0
    return rewards, ratios


def _minimizer(loss_of_v):
    """argmin over a scalar V of a loss that is quadratic in V: one Newton step from any V0 is exact."""
    v = torch.tensor(0.7, dtype=F64, requires_grad=True)
    loss = loss_of_v(v)
    (grad,) = torch.autograd.grad(loss, v, create_graph=True)
    (hess,) = torch.autograd.grad(grad, v)
    assert hess > 0
    return float((v - grad / hess).detach())


def test_vlearn_bandit_minimizer_is_the_self_normalized_estimator():
    r, rho = _bandit_sample()
    v_star = _minimizer(lambda v: vlearn_critic_loss(v.expand(len(r)), r, rho))
    expected = float((rho * r).sum() / rho.sum())
    assert v_star == pytest.approx(expected, rel=1e-12, abs=1e-12)
    # ... and it differs from the plain IS estimator sum(rho r) / N of L_base on this sample.
    assert abs(expected - float((rho * r).mean())) > 0.1


def test_vtrace_bandit_minimizer_is_the_squared_self_normalized_estimator():
    r, rho = _bandit_sample(seed=1)
    # Thesis: the V inside the V-trace target is the optimized V itself.
    v_star = _minimizer(lambda v: vtrace_critic_loss(v.expand(len(r)), r, rho, v.expand(len(r))))
    expected = float((rho.square() * r).sum() / rho.square().sum())
    assert v_star == pytest.approx(expected, rel=1e-12, abs=1e-12)
    assert abs(expected - float((rho * r).sum() / rho.sum())) > 1e-3


def test_vtrace_with_a_frozen_target_interpolates_and_its_fixed_point_is_self_normalized():
    r, rho = _bandit_sample(seed=2)
    v_bar = -3.0
    v_star = _minimizer(lambda v: vtrace_critic_loss(v.expand(len(r)), r, rho, torch.full_like(r, v_bar)))
    assert v_star == pytest.approx(float(((1 - rho) * v_bar + rho * r).mean()), rel=1e-12)
    # Iterating V~ <- argmin: V = mean((1 - rho) V + rho r) has the solution sum(rho r) / sum(rho).
    fixed = float((rho * r).sum() / rho.sum())
    v_star = _minimizer(lambda v: vtrace_critic_loss(v.expand(len(r)), r, rho, torch.full_like(r, fixed)))
    assert v_star == pytest.approx(fixed, rel=1e-12)


@pytest.mark.parametrize("rho", [1.0, 0.5, 0.1, 0.01])
def test_figure_5_1_vlearn_keeps_the_bellman_optimum_vtrace_shifts_to_the_target_critic(rho):
    # Thesis fig. 5.1: Bellman target 4, target critic V~(s) = -6.
    y, v_bar = torch.tensor([4.0], dtype=F64), torch.tensor([-6.0], dtype=F64)
    ratios = torch.tensor([rho], dtype=F64)
    v_vlearn = _minimizer(lambda v: vlearn_critic_loss(v.reshape(1), y, ratios))
    v_vtrace = _minimizer(lambda v: vtrace_critic_loss(v.reshape(1), y, ratios, v_bar))
    assert v_vlearn == pytest.approx(4.0, abs=1e-12)
    assert v_vtrace == pytest.approx((1 - rho) * -6.0 + rho * 4.0, abs=1e-12)
    # Vlearn scales the loss by rho; V-trace keeps its scale: at V = 0, rho * 16 vs (0 - target)^2.
    zero = torch.zeros(1, dtype=F64)
    assert float(vlearn_critic_loss(zero, y, ratios)) == pytest.approx(rho * 16.0, rel=1e-12)
    assert float(vtrace_critic_loss(zero, y, ratios, v_bar)) == pytest.approx(((1 - rho) * -6 + rho * 4) ** 2,
                                                                              rel=1e-12)


def test_losses_agree_on_policy():
    r, _ = _bandit_sample(seed=3)
    values, v_bar = torch.randn(len(r), dtype=F64), torch.randn(len(r), dtype=F64)
    ones = torch.ones_like(r)
    torch.testing.assert_close(vlearn_critic_loss(values, r, ones), vtrace_critic_loss(values, r, ones, v_bar),
                               rtol=1e-14, atol=0)


def test_truncated_ratios_and_bellman_targets():
    logp = torch.tensor([0.0, 0.0, -1.0], dtype=F64)
    logb = torch.tensor([math.log(2.0), math.log(0.5), -1.0], dtype=F64)
    torch.testing.assert_close(truncated_ratios(logp, logb, 1.0), torch.tensor([0.5, 1.0, 1.0], dtype=F64))
    torch.testing.assert_close(truncated_ratios(logp, logb, 20.0), torch.tensor([0.5, 2.0, 1.0], dtype=F64))
    y = bellman_targets(torch.tensor([1.0, 2.0]), torch.tensor([10.0, 10.0]), torch.tensor([False, True]), 0.9)
    torch.testing.assert_close(y, torch.tensor([10.0, 2.0]))


@pytest.mark.parametrize("call, name", [
    (lambda: vlearn_critic_loss(torch.zeros(3), torch.zeros(4), torch.ones(3)), "targets"),
    (lambda: vlearn_critic_loss(torch.zeros(3, 1), torch.zeros(3), torch.ones(3)), "values"),
    (lambda: vtrace_critic_loss(torch.zeros(3), torch.zeros(3), torch.ones(3), torch.zeros(2)), "target_values"),
    (lambda: vtrace_critic_loss(torch.zeros(3), torch.zeros(3), torch.ones(2), torch.zeros(3)), "ratios"),
    (lambda: truncated_ratios(torch.zeros(3), torch.zeros(3), 0.0), "truncation"),
    (lambda: ReplayBuffer(4, 2, 1).sample(2), "buffer"),
    (lambda: episode_transitions(torch.zeros(4, 2), torch.zeros(2, 1), torch.zeros(3), torch.zeros(3), True),
     "actions"),
])
def test_bad_input_names_the_argument(call, name):
    with pytest.raises(ValueError, match=name):
        call()


# --------------------------------------------------------------------------- buffer and helpers
def _transitions(n, offset=0, obs_dim=2, act_dim=1):
    k = torch.arange(offset, offset + n, dtype=torch.float32)
    return ReplayBatch(obs=k[:, None].expand(n, obs_dim), actions=-k[:, None].expand(n, act_dim), rewards=k,
                       next_obs=(k + 1)[:, None].expand(n, obs_dim), dones=(k % 2 == 0), log_probs=k / 10)


def test_replay_buffer_ring_order_sampling_and_state():
    buf = ReplayBuffer(5, 2, 1)
    buf.add(_transitions(3))
    buf.add(_transitions(4, offset=3))  # 0..6 into 5 slots: 5, 6 overwrite 0, 1
    assert len(buf) == 5 and buf.position == 2
    assert buf.storage["rewards"].tolist() == [5.0, 6.0, 2.0, 3.0, 4.0]
    batch = buf.sample(200, torch.Generator().manual_seed(0))
    assert set(batch.rewards.tolist()) == {2.0, 3.0, 4.0, 5.0, 6.0}
    # Every field of a sampled row belongs to the same transition.
    torch.testing.assert_close(batch.obs[:, 0], batch.rewards)
    torch.testing.assert_close(batch.next_obs[:, 0], batch.rewards + 1)
    torch.testing.assert_close(batch.log_probs, batch.rewards / 10)
    assert torch.equal(batch.dones, batch.rewards % 2 == 0)
    other = ReplayBuffer(5, 2, 1)
    other.load_state_tensors(buf.state_tensors())
    assert other.position == buf.position and all(torch.equal(other.storage[k], buf.storage[k]) for k in buf.storage)
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(4, 2, 1).load_state_tensors(buf.state_tensors())
    # Into a larger buffer: oldest first, so the next add appends instead of overwriting 2, 3.
    bigger = ReplayBuffer(8, 2, 1)
    bigger.load_state_tensors(buf.state_tensors())
    assert bigger.storage["rewards"][:5].tolist() == [2.0, 3.0, 4.0, 5.0, 6.0] and bigger.position == 5
    bigger.add(_transitions(2, offset=7))
    assert len(bigger) == 7 and bigger.storage["rewards"][:7].tolist() == [2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]


def test_episode_transitions_shift_and_terminal_flag():
    obs = torch.arange(8.0).reshape(4, 2)
    batch = episode_transitions(obs, torch.zeros(3, 1), torch.tensor([1.0, 2.0, 3.0]), torch.zeros(3), True)
    assert torch.equal(batch.obs, obs[:3]) and torch.equal(batch.next_obs, obs[1:])
    assert batch.dones.tolist() == [False, False, True]
    assert episode_transitions(obs, torch.zeros(3, 1), torch.zeros(3), torch.zeros(3), False).dones.tolist() == [False] * 3


def test_squash_maps_into_the_box():
    low, high = torch.tensor([-1.0, 0.0]), torch.tensor([1.0, 4.0])
    u = torch.tensor([[0.0, 0.0], [50.0, -50.0], [math.atanh(0.5), math.atanh(-0.5)]])
    torch.testing.assert_close(squash(u, low, high), torch.tensor([[0.0, 2.0], [1.0, 0.0], [0.5, 1.0]]))


def test_polyak_update_is_an_exact_lerp_and_copies_buffers():
    torch.manual_seed(0)
    source, target = GaussianPolicy(3, 2, (4,)), GaussianPolicy(3, 2, (4,))
    source.obs_normalizer.update(torch.randn(10, 3))
    before = [p.clone() for p in target.parameters()]
    polyak_update(target, source, 0.25)
    for b, s, t in zip(before, source.parameters(), target.parameters()):
        torch.testing.assert_close(t, 0.75 * b + 0.25 * s)
    assert torch.equal(target.obs_normalizer.mean, source.obs_normalizer.mean)


def test_layer_norm_sits_after_the_first_linear():
    trunk = with_layer_norm(GaussianPolicy(3, 2, (8, 8)).trunk)
    assert [type(m).__name__ for m in trunk] == ["Linear", "LayerNorm", "Tanh", "Linear", "Tanh"]
    h = trunk[1](trunk[0](torch.randn(5, 3)))
    torch.testing.assert_close(h.mean(-1), torch.zeros(5), atol=1e-6, rtol=0)


# --------------------------------------------------------------------------- the agent
def _agent(**overrides):
    torch.manual_seed(0)
    cfg = VlearnConfig(**{"mean_bound": 0.05, "cov_bound": 0.01, **overrides})
    policy = GaussianPolicy(3, 2, (16, 16), activation="relu")
    return make_agent(policy, 3, (16, 16), "relu", cfg)


def _batch(agent, n=32, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, 3, generator=g)
    actions, log_probs = agent.act(obs, g)
    # pi_b more likely than pi here (ratios < 1), so the truncation does not zero the policy gradient.
    return ReplayBatch(obs=obs, actions=actions, rewards=torch.randn(n, generator=g), next_obs=torch.randn(n, 3, generator=g),
                       dones=torch.rand(n, generator=g) < 0.2, log_probs=log_probs + 0.5 * torch.rand(n, generator=g))


def test_importance_weights_use_the_projected_policy():
    agent = _agent()
    batch = _batch(agent)
    with torch.no_grad():  # move pi_phi far outside the trust region around pi_old
        agent.policy.mean_head.bias += 1.0
        agent.policy.cov_param += 0.5
    ratios = agent.importance_ratios(batch)
    with torch.no_grad():
        mean, cov = agent.policy.distribution(batch.obs)
        old_mean, old_cov = agent.old_policy.distribution(batch.obs)
        pm, pc = projections.project("kl", mean.double(), cov.double(), old_mean.double(), old_cov.double(),
                                     0.05, 0.01, diag=True)
        projected = torch.exp(gaussian_log_prob(batch.actions.double(), pm, pc, True) - batch.log_probs.double()).clamp(max=1)
        raw = torch.exp(gaussian_log_prob(batch.actions.double(), mean.double(), cov.double(), True)
                        - batch.log_probs.double()).clamp(max=1)
    torch.testing.assert_close(ratios.double(), projected, rtol=1e-6, atol=1e-7)
    assert (ratios.double() - raw).abs().max() > 0.1


@pytest.mark.parametrize("critic_loss", ["vlearn", "vtrace"])
def test_twin_critics_each_regress_on_their_own_target(critic_loss):
    agent = _agent(critic_loss=critic_loss)
    batch = _batch(agent)
    ratios = agent.importance_ratios(batch)
    expected = []
    with torch.no_grad():
        for critic, target in zip(agent.critics, agent.target_critics):
            y = batch.rewards + 0.99 * (~batch.dones).float() * target(batch.next_obs)
            v = critic(batch.obs)
            if critic_loss == "vlearn":
                expected.append(float((ratios * (v - y) ** 2).mean()))
            else:
                expected.append(float(((v - ((1 - ratios) * target(batch.obs) + ratios * y)) ** 2).mean()))
    assert expected[0] != pytest.approx(expected[1], rel=1e-3)  # independent initializations
    metrics = agent.update(batch)
    assert metrics["losses/critic"] == pytest.approx(expected[0], rel=1e-5)
    assert metrics["losses/critic_2"] == pytest.approx(expected[1], rel=1e-5)


def test_polyak_targets_delayed_policy_updates_and_pi_old():
    agent = _agent(polyak=0.1, policy_update_interval=2)
    policy0 = [p.clone() for p in agent.policy.parameters()]
    old0 = {k: v.clone() for k, v in agent.old_policy.state_dict().items()}
    targets0 = [p.clone() for p in agent.target_critics.parameters()]
    metrics = agent.update(_batch(agent, seed=1))
    for t0, c, t in zip(targets0, agent.critics.parameters(), agent.target_critics.parameters()):
        torch.testing.assert_close(t, 0.9 * t0 + 0.1 * c)
    assert any(not torch.equal(c, t) for c, t in zip(agent.critics.parameters(), agent.target_critics.parameters()))
    assert "losses/policy" not in metrics  # critic update 1 of 2: no policy step
    assert all(torch.equal(a, b) for a, b in zip(policy0, agent.policy.parameters()))
    metrics = agent.update(_batch(agent, seed=2))
    assert "losses/policy" in metrics and int(agent.policy_updates) == 1 and int(agent.critic_updates) == 2
    assert any(not torch.equal(a, b) for a, b in zip(policy0, agent.policy.parameters()))
    # pi_old is the trust-region centre of the whole epoch: untouched until end_epoch.
    assert all(torch.equal(old0[k], v) for k, v in agent.old_policy.state_dict().items())
    agent.end_epoch()
    policy_state = agent.policy.state_dict()
    assert all(torch.equal(policy_state[k], v) for k, v in agent.old_policy.state_dict().items())


def test_policy_loss_value_and_no_gradient_through_truncated_ratios():
    n, d = 4, 2
    mean = torch.zeros(n, d, dtype=F64, requires_grad=True)
    var = torch.ones(n, d, dtype=F64)
    actions = torch.full((n, d), 0.5, dtype=F64)
    logp = gaussian_log_prob(actions, mean.detach(), var, True)
    behaviour = logp - torch.log(torch.tensor([0.5, 0.8, 2.0, 3.0], dtype=F64))  # ratios 0.5, 0.8, 2, 3
    adv = torch.tensor([1.0, -2.0, 3.0, 4.0], dtype=F64)
    cfg = VlearnConfig(truncation=1.0)
    loss, terms = vlearn_policy_loss(mean, var, mean, var, actions, behaviour, adv, cfg, diag=True)
    # The projection is the identity here (pi~ = pi), so the trust-region term is 0.
    assert float(terms["losses/trust_region"]) == pytest.approx(0.0, abs=1e-14)
    assert float(loss.detach()) == pytest.approx(-(0.5 * 1 + 0.8 * -2 + 1 * 3 + 1 * 4) / 4, rel=1e-12)
    loss.backward()
    # d ratio / d mu = ratio * (a - mu) / sigma^2 for the untruncated rows, 0 for the truncated ones.
    expected = torch.zeros(n, d, dtype=F64)
    expected[0], expected[1] = -0.5 * 1 * 0.5 / n, -0.8 * -2 * 0.5 / n
    torch.testing.assert_close(mean.grad, expected, rtol=1e-12, atol=1e-14)
