"""The MP3 critic gives a baseline (issue 15).

A critic of raw box-pushing segment returns (mean about -300, std about 120 under the initial
policy) with a unit-gain head and tanh features explained none of their variance after 6,000
Adam steps, so the advantage was the return-to-go, dominated by which segment slot a sample
belongs to. Here the shipped replanning configs' critic is fitted on one fixed batch of the
initial policy's segments through the trainer's own path (``MP3Trainer.make_batch`` +
``policy_update``) and must explain >= half of the variance within 600 steps (60 iterations of table B.2's 10); the pre-fix
critic (tanh, raw targets) on the same batch and budget must not, so the test can fail.
Also: the output-preserving rescale of ``ValueNetwork.fit_target_scale`` and the
normalizer-once-per-iteration rule (issue 15: statistics changed between segment calls).
"""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from trpl_ros.sim.mp3_wiring import make_rollouts
from trpl_ros.learning.algorithms import policy_update
from trpl_ros.learning.algorithms.update import explained_variance
from trpl_ros.learning.mp3_config import load_mp3_config
from trpl_ros.learning.trainers.mp3 import MP3Trainer
from trpl_ros.learning.policy import ValueNetwork

CONFIGS = Path(__file__).resolve().parents[2] / "config" / "experiments"
REPLANNING = sorted(p.name for p in CONFIGS.glob("mp3_box_pushing_*.yaml"))
STEPS = 600


def _fit(config: str, tmp_path, extra=()):
    """EV of the config's critic on one fixed initial-policy batch, before and after STEPS steps."""
    cfg = load_mp3_config(CONFIGS / config, ["task.num_workers=0", "trainer.progress_bar=false",
                                             "trainer.tensorboard=false", f"trainer.out_dir={tmp_path}", *extra])
    trainer = MP3Trainer(cfg, make_rollouts, default_callbacks=False)
    try:
        sampler, rollout, _ = trainer.collect()
        batch = trainer.make_batch(sampler, rollout.segments, trainer.episodes_per_iteration)
        fit_only = dataclasses.replace(cfg.algorithm, epochs=0, value_epochs=STEPS)
        policy_before = [p.detach().clone() for p in trainer.policy.parameters()]
        with torch.no_grad():
            ev0 = explained_variance(trainer.value(batch.obs), batch.returns)
        policy_update(trainer.policy, trainer.value, trainer.optimizers, batch, fit_only, trainer.generator)
        for before, after in zip(policy_before, trainer.policy.parameters()):
            assert torch.equal(before, after)  # epochs=0: only the critic moved
        with torch.no_grad():
            ev = explained_variance(trainer.value(batch.obs), batch.returns)
        return ev0, ev, batch
    finally:
        trainer.close()


@pytest.mark.parametrize("config", REPLANNING)
def test_shipped_replanning_critic_explains_segment_returns(config, tmp_path):
    ev0, ev, batch = _fit(config, tmp_path)
    assert batch.returns.std() > 10.0  # a batch whose scale defeated the old critic
    assert ev >= 0.5, f"{config}: explained variance {ev:.3f} after {STEPS} critic steps (from {ev0:.3f})"


def test_the_pre_fix_critic_fails_the_same_check(tmp_path):
    _, ev, _ = _fit("mp3_box_pushing_dense.yaml", tmp_path,
                    ["value.activation=tanh", "value.normalize_targets=false"])
    assert ev < 0.2


def test_fit_target_scale_preserves_every_prediction():
    torch.manual_seed(0)
    net = ValueNetwork(5, (16, 16), "relu", normalize_obs=False, normalize_targets=True)
    obs = torch.randn(64, 5)
    with torch.no_grad():
        before = net(obs).double()
    targets = -300.0 + 120.0 * torch.randn(200, dtype=torch.float64)
    net.fit_target_scale(targets)
    assert float(net.target_mean) == pytest.approx(float(targets.mean()), rel=1e-12)
    assert float(net.target_std) == pytest.approx(float(targets.std(unbiased=False)), rel=1e-12)
    with torch.no_grad():
        after = net(obs).double()
    # float32 head and output: a few ulps of the new output scale |mu| + sigma
    ulps = 64 * torch.finfo(torch.float32).eps * (abs(float(net.target_mean)) + float(net.target_std))
    np.testing.assert_allclose(after.numpy(), before.numpy(), rtol=0, atol=ulps)
    with pytest.raises(ValueError, match="finite"):
        net.fit_target_scale(torch.tensor([1.0, float("nan")]))
    plain = ValueNetwork(5, (16, 16), "relu", normalize_obs=False)
    assert "target_mean" not in plain.state_dict()  # old checkpoints keep loading


def test_normalizer_merges_once_per_iteration_and_recenters_the_old_policy(tmp_path):
    cfg = load_mp3_config(CONFIGS / "mp3_box_pushing_dense.yaml", [
        "task.num_workers=0", "policy.normalize_obs=true", "trainer.samples_per_iteration=16",
        "trainer.progress_bar=false", "trainer.tensorboard=false", f"trainer.out_dir={tmp_path}"])
    trainer = MP3Trainer(cfg, make_rollouts, default_callbacks=False)
    try:
        sampler, rollout, _ = trainer.collect()
        assert float(trainer.policy.obs_normalizer.count) == 0.0  # frozen while collecting
        batch = trainer.make_batch(sampler, rollout.segments, trainer.episodes_per_iteration)
        assert float(trainer.policy.obs_normalizer.count) == len(batch)
        with torch.no_grad():
            mean, cov = trainer.policy.distribution(batch.obs)
            log_probs = trainer.policy.log_prob(batch.obs, batch.actions)
        # every segment's old distribution is the policy the update starts from
        # (per-slot forward passes vs one over the batch: float32 rounding only)
        torch.testing.assert_close(batch.old_mean, mean, rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(batch.old_cov, cov, rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(batch.log_probs, log_probs, rtol=1e-6, atol=1e-5)
    finally:
        trainer.close()


def test_normalize_rewards_is_refused_with_the_option_that_works(tmp_path):
    from trpl_ros.learning.config import ConfigError

    cfg = load_mp3_config(CONFIGS / "mp3_box_pushing_dense.yaml", [
        "task.num_workers=0", "algorithm.normalize_rewards=true", f"trainer.out_dir={tmp_path}"])
    with pytest.raises(ConfigError, match="value.normalize_targets"):
        MP3Trainer(cfg, make_rollouts, default_callbacks=False)
