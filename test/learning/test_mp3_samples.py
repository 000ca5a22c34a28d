"""MP3 segment samples: advantages over segments against hand-computed values, the batch
layout, and the sampler (phase input, recorded log-probabilities)."""

import dataclasses

import numpy as np
import pytest
import torch

from trpl_ros.learning.algorithms.mp3 import SegmentSampler, mp3_batch, segment_advantages, segment_table
from trpl_ros.learning.policy import GaussianPolicy, gaussian_log_prob


@dataclasses.dataclass
class Seg:
    episodes: np.ndarray
    returns: np.ndarray
    done: np.ndarray


def test_black_box_advantage_is_return_minus_batch_mean():
    returns = np.array([[-3.0, -1.0, 2.0, 6.0]])
    table = segment_table([Seg(np.arange(4), returns[0], np.ones(4, bool))], 4)
    adv, targets = segment_advantages(table["returns"], table["dones"], table["valid"], None, 0.99 ** 50, 0.95)
    np.testing.assert_allclose(adv[0], returns[0] - 1.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(targets[0], returns[0], rtol=0, atol=1e-12)


def test_gae_over_segments_matches_hand_computation():
    # Two episodes, three segments of k = 2 steps, gamma = 0.9 -> segment discount 0.81.
    # Episode 1 ends (diverges) after its second segment: no third sample.
    g, lam = 0.81, 0.5
    segs = [Seg(np.array([0, 1]), np.array([1.0, 2.0]), np.array([False, False])),
            Seg(np.array([0, 1]), np.array([3.0, -1.0]), np.array([False, True])),
            Seg(np.array([0]), np.array([5.0]), np.array([True]))]
    table = segment_table(segs, 2)
    values = np.array([[0.5, 1.0], [2.0, 0.25], [4.0, 0.0]])
    adv, targets = segment_advantages(table["returns"], table["dones"], table["valid"], values, g, lam)
    d2 = 5.0 - 4.0
    d1 = 3.0 + g * 4.0 - 2.0
    d0 = 1.0 + g * 2.0 - 0.5
    e1 = -1.0 - 0.25
    e0 = 2.0 + g * 0.25 - 1.0
    expected = np.array([[d0 + g * lam * (d1 + g * lam * d2), e0 + g * lam * e1],
                         [d1 + g * lam * d2, e1], [d2, 0.0]])
    np.testing.assert_allclose(adv, expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(targets[table["valid"]], (expected + values)[table["valid"]], rtol=0, atol=1e-12)
    assert not table["valid"][2, 1]


def test_return_to_go_without_critic():
    g = 0.5
    segs = [Seg(np.array([0, 1]), np.array([1.0, 4.0]), np.array([False, False])),
            Seg(np.array([0, 1]), np.array([2.0, 8.0]), np.array([True, True]))]
    table = segment_table(segs, 2)
    adv, targets = segment_advantages(table["returns"], table["dones"], table["valid"], None, g, 1.0)
    go = np.array([[1.0 + g * 2.0, 4.0 + g * 8.0], [2.0, 8.0]])
    np.testing.assert_allclose(targets, go, rtol=0, atol=1e-12)
    np.testing.assert_allclose(adv, go - go.mean(), rtol=0, atol=1e-12)


def test_segment_table_rejects_duplicate_episodes():
    with pytest.raises(ValueError, match="episodes"):
        segment_table([Seg(np.array([0, 0]), np.zeros(2), np.ones(2, bool))], 2)


def test_sampler_appends_phase_and_records_exact_log_probs():
    torch.manual_seed(0)
    policy = GaussianPolicy(3, 4, hidden=(8,), normalize_obs=False)
    sampler = SegmentSampler(policy, horizon=50, replan_every=20, append_phase=True,
                             generator=torch.Generator().manual_seed(1))
    obs = np.arange(6.0).reshape(3, 2)
    sampler(obs)
    sampler(obs[:2])
    sampler(obs[:1])
    phases = [rec["obs"][:, -1].tolist() for rec in sampler.records]
    assert phases == [[0.0] * 3, [pytest.approx(0.4)] * 2, [pytest.approx(0.8)]]
    for rec in sampler.records:
        mean, cov = policy.distribution(rec["obs"])
        torch.testing.assert_close(rec["log_probs"], gaussian_log_prob(rec["actions"], mean, cov, True))
    segs = [Seg(np.arange(3), np.array([1.0, 2.0, 3.0]), np.zeros(3, bool)),
            Seg(np.arange(2), np.array([0.0, 1.0]), np.array([False, True])),
            Seg(np.arange(1), np.array([2.0]), np.array([True]))]
    batch = mp3_batch(sampler, segs, 3, None, 1.0, 1.0)
    assert len(batch) == 6 and batch.obs.shape == (6, 3) and batch.actions.shape == (6, 4)
    # order: slot 0 (episodes 0, 1, 2), slot 1 (0, 1), slot 2 (0); returns-to-go 3, 3, 3, 2, 1, 2
    np.testing.assert_allclose(batch.returns.numpy(), [3.0, 3.0, 3.0, 2.0, 1.0, 2.0])


def test_sampler_is_deterministic_given_the_generator():
    policy = GaussianPolicy(2, 3, hidden=(8,), normalize_obs=False)
    draws = []
    for _ in range(2):
        sampler = SegmentSampler(policy, 10, None, False, generator=torch.Generator().manual_seed(7))
        draws.append(sampler(np.ones((4, 2))))
    np.testing.assert_array_equal(draws[0], draws[1])
    mean = SegmentSampler(policy, 10, None, False, deterministic=True)(np.ones((4, 2)))
    np.testing.assert_array_equal(mean, policy.mode(torch.ones(4, 2)).detach().double().numpy())
