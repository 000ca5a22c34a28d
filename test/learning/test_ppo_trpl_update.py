"""PPO and TRPL: surrogate values by hand, trust-region bounds on every batch, learning on the
contextual bandit (optimum 0), determinism."""

import math

import pytest
import torch

from trpl_ros.learning.algorithms import OnPolicyBatch, ppo_surrogate, value_loss
from trpl_ros.learning.algorithms.trpl import trpl_surrogate
from trpl_ros.learning.config import AlgorithmConfig, load_config
from trpl_ros.learning.policy import gaussian_log_prob
from trpl_ros.learning.trainers.onpolicy import Trainer

torch.set_num_threads(1)

BANDIT = ["env.id=trpl_ros/ContextualBandit-v0", "env.num_envs=8", "trainer.samples_per_iteration=256",
          "policy.hidden=[32,32]", "value.hidden=[32,32]", "algorithm.num_minibatches=4",
          "trainer.eval_every=0", "trainer.eval_episodes=32", "trainer.tensorboard=false"]
TRPL = ["algorithm.surrogate=trpl", "algorithm.mean_bound=0.1", "algorithm.cov_bound=0.01", "algorithm.lr=3e-3",
        "algorithm.trust_region_coef=10"]


def _trainer(*overrides, iterations=20):
    cfg = load_config(None, [*BANDIT, f"trainer.iterations={iterations}", *overrides])
    return Trainer(cfg, default_callbacks=False)


def _batch(mean, var, actions, log_probs, adv):
    n = mean.shape[0]
    return OnPolicyBatch(obs=torch.zeros(n, 1), actions=actions, log_probs=log_probs, advantages=adv,
                         returns=torch.zeros(n), old_mean=mean, old_cov=var)


def test_ppo_surrogate_clips_the_ratio():
    mean, var = torch.zeros(4, 2), torch.ones(4, 2)
    actions = torch.randn(4, 2)
    logp = gaussian_log_prob(actions, mean, var, diag=True)
    adv = torch.tensor([1.0, 2.0, -1.0, -2.0])
    batch = _batch(mean, var, actions, logp - math.log(1.5), adv)  # ratio 1.5 everywhere
    out = ppo_surrogate(mean, var, batch, adv, AlgorithmConfig(clip_ratio=0.2), diag=True)
    # A > 0: min(1.5 A, 1.2 A) = 1.2 A; A < 0: min(1.5 A, 1.2 A) = 1.5 A.
    expected = -(1.2 * 1.0 + 1.2 * 2.0 + 1.5 * -1.0 + 1.5 * -2.0) / 4
    torch.testing.assert_close(out.loss, torch.tensor(expected))
    assert float(out.metrics["losses/clipfrac"]) == 1.0


def test_value_loss_clipping():
    batch = OnPolicyBatch(obs=torch.zeros(2, 1), actions=torch.zeros(2, 1), log_probs=torch.zeros(2),
                          advantages=torch.zeros(2), returns=torch.tensor([1.0, 0.0]),
                          old_mean=torch.zeros(2, 1), old_cov=torch.ones(2, 1), values=torch.tensor([0.0, 0.0]))
    v = torch.tensor([2.0, 0.5])
    # unclipped errors (1, 0.25); clipped predictions (0.2, 0.2) -> errors (0.64, 0.04); max -> (1, 0.25)
    torch.testing.assert_close(value_loss(v, batch, None), torch.tensor(0.5 * 1.25 / 2))
    torch.testing.assert_close(value_loss(v, batch, 0.2), torch.tensor(0.5 * 1.25 / 2))
    v = torch.tensor([0.5, 0.0])  # clipped (0.2, 0) -> errors (0.64, 0) beat (0.25, 0)
    torch.testing.assert_close(value_loss(v, batch, 0.2), torch.tensor(0.5 * 0.64 / 2))


@pytest.mark.parametrize("kind", ["kl", "w2", "frob"])
def test_trpl_surrogate_at_the_old_policy_and_far_from_it(kind):
    cfg = AlgorithmConfig(surrogate="trpl", projection=kind, mean_bound=0.01, cov_bound=0.001)
    torch.manual_seed(0)
    old_mean, old_var = torch.randn(16, 3), torch.rand(16, 3) + 0.5
    actions = old_mean + old_var.sqrt() * torch.randn(16, 3)
    logp = gaussian_log_prob(actions, old_mean, old_var, diag=True)
    adv = torch.randn(16)
    batch = _batch(old_mean, old_var, actions, logp, adv)
    at_old = trpl_surrogate(old_mean.clone(), old_var.clone(), batch, adv, cfg, diag=True)
    torch.testing.assert_close(at_old.loss, -adv.mean(), rtol=1e-6, atol=1e-7)
    assert float(at_old.metrics["losses/trust_region"]) == 0.0
    assert float(at_old.metrics["policy/frac_projected"]) == 0.0
    far = trpl_surrogate(old_mean + 1.0, old_var * 3.0, batch, adv, cfg, diag=True)
    assert float(far.metrics["policy/frac_projected"]) == 1.0
    assert float(far.metrics["policy/mean_dist_max"]) <= cfg.mean_bound * (1 + 1e-9)
    assert float(far.metrics["policy/cov_dist_max"]) <= cfg.cov_bound * (1 + 1e-9)
    assert float(far.metrics["losses/trust_region"]) > 0.0


def _kl_forward_bound(eps_mu, eps_cov):
    """Largest KL(old || new) when the reverse parts obey 0.5 maha_old <= eps_mu and
    sum_i g(r_i) <= eps_cov, g(r) = 0.5 (r - 1 - ln r), r_i the variance ratios new/old.

    Every r_i >= r_min (g(r_min) = eps_cov, r_min < 1); the forward mean part is at most
    eps_mu / r_min and the forward covariance part f(r) = 0.5 (1/r - 1 + ln r) is at most
    (f/g)(r_min) eps_cov since f/g decreases in r.
    """
    lo, hi = 1e-12, 1.0
    for _ in range(200):  # bisection on the decreasing branch of g
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if 0.5 * (mid - 1 - math.log(mid)) > eps_cov else (lo, mid)
    r = hi
    f, g = 0.5 * (1 / r - 1 + math.log(r)), 0.5 * (r - 1 - math.log(r))
    return eps_mu / r + f / g * eps_cov


def test_ppo_improves_the_bandit_return():
    trainer = _trainer(iterations=20)
    before = trainer.evaluate()["eval/return_mean"]
    for _ in range(20):
        metrics = trainer.train_iteration()
    after = trainer.evaluate()["eval/return_mean"]
    # Mean-action return at init is -E||A c||^2 = -(2/3)(1 + 0.25) ~ -0.83 (a ~ 0).
    assert before < -0.5
    assert after > -0.1, (before, after)
    assert metrics["policy/kl_max"] >= metrics["policy/kl_mean"] >= 0.0


@pytest.mark.parametrize("kind", ["kl", "w2", "frob"])
def test_trpl_improves_and_keeps_the_bound_on_every_batch(kind):
    trainer = _trainer(*TRPL, f"algorithm.projection={kind}", iterations=15)
    cfg = trainer.cfg.algorithm
    before = trainer.evaluate()["eval/return_mean"]
    projected, mean_active, cov_active = [], [], []
    for _ in range(15):
        m = trainer.train_iteration()
        assert m["policy/mean_dist_max"] <= cfg.mean_bound * (1 + 1e-9), m
        assert m["policy/cov_dist_max"] <= cfg.cov_bound * (1 + 1e-9), m
        if kind == "kl":
            assert m["policy/kl_max"] <= _kl_forward_bound(cfg.mean_bound, cfg.cov_bound) * (1 + 1e-9), m
        projected.append(m["policy/frac_projected"])
        mean_active.append(m["projection/mean_projected_fraction"])
        cov_active.append(m["projection/cov_projected_fraction"])
    # Both bounds were active on some batch, so the checks above are not vacuous.
    assert max(projected) > 0.0 and max(mean_active) > 0.0 and max(cov_active) > 0.0
    after = trainer.evaluate()["eval/return_mean"]
    assert before < -0.5 and after > -0.05, (before, after)


def test_trpl_full_covariance_keeps_the_bound():
    trainer = _trainer(*TRPL, "policy.cov_type=full", "algorithm.projection=kl", iterations=4)
    for _ in range(4):
        m = trainer.train_iteration()
        assert m["policy/mean_dist_max"] <= 0.1 * (1 + 1e-9)
        assert m["policy/cov_dist_max"] <= 0.01 * (1 + 1e-9)
        assert m["policy/kl_max"] <= _kl_forward_bound(0.1, 0.01) * (1 + 1e-9)


def test_entropy_control_keeps_entropy_above_the_schedule():
    trainer = _trainer(*TRPL, "algorithm.entropy_control=true", "algorithm.target_entropy=-4.0",
                       "algorithm.entropy_temperature=0.5", iterations=6)
    for _ in range(6):
        target = trainer.entropy_target()
        m = trainer.train_iteration()
        assert m["policy/entropy"] >= target - 1e-9


@pytest.mark.parametrize("surrogate", ["ppo", "trpl"])
def test_same_seed_gives_identical_metrics(surrogate):
    runs = []
    for _ in range(2):
        trainer = _trainer(*(TRPL if surrogate == "trpl" else []), "algorithm.normalize_rewards=true", iterations=3)
        runs.append([{k: v for k, v in trainer.train_iteration().items() if not k.startswith("time/")}
                     for _ in range(3)])
    assert runs[0] == runs[1]
    other = _trainer(*(TRPL if surrogate == "trpl" else []), "seed=1", iterations=1).train_iteration()
    assert other["losses/policy"] != runs[0][0]["losses/policy"]
