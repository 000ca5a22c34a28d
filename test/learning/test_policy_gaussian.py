"""GaussianPolicy, ObsNormalizer, ValueNetwork and GAE against independent references."""



import numpy as np
import pytest
import torch

from trpl_ros.learning.algorithms import gae
from trpl_ros.learning.policy import (GaussianPolicy, ObsNormalizer, ValueNetwork, gaussian_log_prob,
                                      gaussian_sample)

torch.set_num_threads(1)


def test_normalizer_merges_chunks_like_one_batch():
    rng = np.random.default_rng(0)
    data = rng.normal(3.0, 2.0, size=(1000, 3)) * np.array([1.0, 10.0, 0.1])
    norm = ObsNormalizer(3, clip=100.0)
    for chunk in np.array_split(data, [1, 7, 300, 301, 999]):
        norm.update(torch.as_tensor(chunk))
    np.testing.assert_allclose(norm.mean.numpy(), data.mean(0), rtol=1e-12)
    np.testing.assert_allclose(norm.var.numpy(), data.var(0), rtol=1e-10)
    assert float(norm.count) == 1000
    z = norm(torch.as_tensor(data)).numpy()
    np.testing.assert_allclose(z.mean(0), 0.0, atol=1e-10)
    np.testing.assert_allclose(z.std(0), 1.0, rtol=1e-6)


def test_normalizer_clips_and_is_frozen_in_forward():
    norm = ObsNormalizer(2, clip=5.0)
    norm.update(torch.tensor([[0.0, 0.0], [2.0, 2.0]]))  # mean 1, var 1
    before = norm.state_dict()
    out = norm(torch.tensor([[100.0, -100.0], [2.0, 1.0]]))
    assert out[0].tolist() == [5.0, -5.0]
    assert torch.allclose(out[1], torch.tensor([1.0, 0.0]), atol=1e-7)
    for k, v in norm.state_dict().items():
        assert torch.equal(v, before[k]), k


def test_disabled_normalizer_is_identity():
    norm = ObsNormalizer(2, enabled=False)
    x = torch.randn(4, 2) * 50
    norm.update(x)
    assert torch.equal(norm(x), x) and float(norm.count) == 0


@pytest.mark.parametrize("cov_type", ["diag", "full"])
def test_initial_std_is_exact_and_min_std_is_floor(cov_type):
    policy = GaussianPolicy(3, 4, hidden=(16,), cov_type=cov_type, init_std=0.7, min_std=1e-3)
    obs = torch.randn(5, 3)
    mean, cov = policy.distribution(obs)
    var = cov if cov_type == "diag" else torch.diagonal(cov, dim1=-2, dim2=-1)
    torch.testing.assert_close(var, torch.full((5, 4), 0.49), rtol=1e-6, atol=0)
    if cov_type == "full":
        torch.testing.assert_close(cov, torch.diag_embed(var))
    assert mean.abs().max() < 0.1  # mean head gain 0.01
    with torch.no_grad():
        policy.cov_param[:4] = -1e4
    var = policy.distribution(obs)[1]
    var = var if cov_type == "diag" else torch.diagonal(var, dim1=-2, dim2=-1)
    torch.testing.assert_close(var, torch.full((5, 4), 1e-6), rtol=1e-6, atol=0)


def test_hidden_layers_are_orthogonal_with_gain_sqrt2():
    policy = GaussianPolicy(8, 2, hidden=(8, 8))
    for layer in (policy.trunk[0], policy.trunk[2]):
        w = layer.weight.detach().double()
        torch.testing.assert_close(w @ w.T, 2.0 * torch.eye(8, dtype=torch.float64), atol=1e-5, rtol=0)
        assert torch.count_nonzero(layer.bias) == 0


@pytest.mark.parametrize("contextual", [False, True])
def test_log_prob_matches_torch_distributions(contextual):
    torch.manual_seed(1)
    for cov_type in ("diag", "full"):
        policy = GaussianPolicy(3, 3, hidden=(16,), cov_type=cov_type, contextual_std=contextual)
        with torch.no_grad():
            if contextual:
                policy.cov_head.weight.normal_(0, 1.0)
            else:
                policy.cov_param.normal_(0, 0.5)
        obs, act = torch.randn(6, 3), torch.randn(6, 3)
        mean, cov = policy.distribution(obs)
        ref_cov = torch.diag_embed(cov) if cov_type == "diag" else cov
        ref = torch.distributions.MultivariateNormal(mean, covariance_matrix=ref_cov).log_prob(act)
        torch.testing.assert_close(policy.log_prob(obs, act), ref, rtol=1e-5, atol=1e-5)


def test_samples_have_the_distribution_moments():
    mean = torch.tensor([1.0, -2.0], dtype=torch.float64)
    cov = torch.tensor([[2.0, 0.6], [0.6, 0.5]], dtype=torch.float64)
    n = 40000
    gen = torch.Generator().manual_seed(3)
    x = gaussian_sample(mean.expand(n, 2), cov.expand(n, 2, 2), diag=False, generator=gen)
    # Standard errors: mean sigma / sqrt(n); covariance entries ~ sqrt((s_ii s_jj + s_ij^2) / n).
    se_mean = torch.sqrt(torch.diagonal(cov) / n)
    assert ((x.mean(0) - mean).abs() < 5 * se_mean).all()
    emp = torch.cov(x.T)
    se_cov = torch.sqrt((torch.outer(torch.diagonal(cov), torch.diagonal(cov)) + cov ** 2) / n)
    assert ((emp - cov).abs() < 5 * se_cov).all()
    again = gaussian_sample(mean.expand(n, 2), cov.expand(n, 2, 2), False, torch.Generator().manual_seed(3))
    assert torch.equal(x, again)


def test_mode_is_mean_and_bad_shapes_raise():
    policy = GaussianPolicy(3, 2, hidden=(8,))
    obs = torch.randn(4, 3)
    assert torch.equal(policy.mode(obs), policy.distribution_rows(obs)[0])
    torch.testing.assert_close(policy.mode(obs), policy.distribution(obs)[0])
    with pytest.raises(ValueError, match=r"obs: expected shape \[\*batch, 3\]"):
        policy.distribution(torch.randn(4, 5))
    with pytest.raises(ValueError, match="actions"):
        policy.log_prob(obs, torch.randn(4, 3))
    with pytest.raises(ValueError, match="cov_type"):
        GaussianPolicy(3, 2, cov_type="spherical")
    with pytest.raises(ValueError, match="obs"):
        ValueNetwork(3, hidden=(8,))(torch.randn(2, 4))


def test_policy_batch_dims_broadcast():
    policy = GaussianPolicy(3, 2, hidden=(8,), cov_type="full", contextual_std=True)
    mean, cov = policy.distribution(torch.randn(5, 7, 3))
    assert mean.shape == (5, 7, 2) and cov.shape == (5, 7, 2, 2)
    assert gaussian_log_prob(torch.zeros(5, 7, 2), mean, cov, diag=False).shape == (5, 7)


def _gae_reference(r, v, d, last, gamma, lam):
    """A_t = sum_l (gamma lam)^l delta_{t+l}, summed until the episode ends (double loop)."""
    T = len(r)
    values_next = np.append(v[1:], last)
    delta = r + gamma * (1 - d) * values_next - v
    adv = np.zeros(T)
    for t in range(T):
        acc, w = 0.0, 1.0
        for k in range(t, T):
            acc += w * delta[k]
            if d[k]:
                break
            w *= gamma * lam
        adv[t] = acc
    return adv


@pytest.mark.parametrize("gamma,lam", [(0.99, 0.95), (1.0, 1.0), (0.9, 0.0)])
def test_gae_matches_the_sum_definition(gamma, lam):
    rng = np.random.default_rng(4)
    T, B = 12, 3
    r, v = rng.normal(size=(T, B)), rng.normal(size=(T, B))
    d = rng.random((T, B)) < 0.2
    last = rng.normal(size=B)
    adv, ret = gae(*(torch.as_tensor(x) for x in (r, v, d, last)), gamma, lam)
    for b in range(B):
        ref = _gae_reference(r[:, b], v[:, b], d[:, b].astype(float), last[b], gamma, lam)
        np.testing.assert_allclose(adv[:, b].numpy(), ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(ret.numpy(), adv.numpy() + v)


def test_gae_lambda_one_gives_discounted_returns():
    r = torch.tensor([[1.0], [2.0], [3.0]])
    adv, ret = gae(r, torch.zeros(3, 1), torch.zeros(3, 1), torch.tensor([10.0]), 0.5, 1.0)
    assert ret[:, 0].tolist() == [1 + 0.5 * 2 + 0.25 * 3 + 0.125 * 10, 2 + 0.5 * 3 + 0.25 * 10, 3 + 5.0]


def test_gae_rejects_bad_shapes():
    with pytest.raises(ValueError, match="last_value"):
        gae(torch.zeros(3, 2), torch.zeros(3, 2), torch.zeros(3, 2), torch.zeros(3), 0.9, 0.9)
    with pytest.raises(ValueError, match="gamma"):
        gae(torch.zeros(3, 2), torch.zeros(3, 2), torch.zeros(3, 2), torch.zeros(2), 1.5, 0.9)


@pytest.mark.parametrize("cov_type", ["diag", "full"])
def test_distribution_rows_do_not_depend_on_the_batch(cov_type):
    # A planner node evaluates one episode per call, an in-process rollout all at once: each
    # row must be the same bits as that observation alone (batched float32 GEMMs are not).
    torch.manual_seed(0)
    policy = GaussianPolicy(3, 7, hidden=(32, 32), cov_type=cov_type, contextual_std=True)
    policy.obs_normalizer.update(torch.randn(50, 3, dtype=torch.float64) * 0.05 + 0.4)
    obs = torch.rand(64, 3) * 0.3 + 0.3
    mean, cov = policy.distribution_rows(obs)
    for i in range(obs.shape[0]):
        m1, c1 = policy.distribution(obs[i:i + 1].clone())
        assert torch.equal(mean[i:i + 1], m1) and torch.equal(cov[i:i + 1], c1)
    torch.testing.assert_close(mean, policy.distribution(obs)[0])
    m3, c3 = policy.distribution_rows(obs.reshape(8, 8, 3))
    assert torch.equal(m3.reshape(64, 7), mean) and torch.equal(c3.reshape(64, *cov.shape[1:]), cov)
    single_mean, _ = policy.distribution_rows(obs[5])
    assert single_mean.shape == (7,) and torch.equal(single_mean, mean[5])
