"""WeightSpaceMP: the policy-output parameterization of ProDMP / ProMP, against closed forms."""

import numpy as np
import pytest
import torch

from trpl_ros.learning.mp import ProMP
from trpl_ros.learning.mp3_config import MPConfig
from trpl_ros.learning.mp3_skill import WeightSpaceMP, policy_input

Q0 = torch.tensor([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785], dtype=torch.float64)
TIMES = torch.linspace(0.0, 2.0, 101, dtype=torch.float64)


def test_prodmp_zero_output_holds_the_start_configuration():
    mp = WeightSpaceMP(MPConfig(type="prodmp", num_basis=4), duration_s=2.0, control_dt_s=0.02)
    pos, vel = mp.trajectory(torch.zeros(mp.num_params), TIMES, 0.0, Q0, torch.zeros(7))
    torch.testing.assert_close(pos, Q0.expand(101, 7), rtol=0, atol=1e-12)
    torch.testing.assert_close(vel, torch.zeros(101, 7, dtype=torch.float64), rtol=0, atol=1e-12)


@pytest.mark.parametrize("auto_scale", [True, False])
def test_prodmp_goal_is_the_relative_attractor(auto_scale):
    # Zero basis weights, start at rest at Q0 at t = 0: the critically damped DMP gives
    # y(t) = g + (Q0 - g)(1 + k t) exp(-k t), k = alpha / (2 tau), g = Q0 + goal_scale * w_g.
    cfg = MPConfig(type="prodmp", num_basis=3, goal_scale=0.5, alpha=10.0, auto_scale_basis=auto_scale)
    mp = WeightSpaceMP(cfg, duration_s=2.0, control_dt_s=0.02)
    w = torch.zeros(7, 4, dtype=torch.float64)
    w_goal = torch.linspace(-1.0, 1.0, 7, dtype=torch.float64)
    w[:, 3] = w_goal
    pos, _ = mp.trajectory(w.flatten(), TIMES, 0.0, Q0, torch.zeros(7))
    g = Q0 + 0.5 * w_goal
    k = 10.0 / (2 * 2.0)
    decay = ((1 + k * TIMES) * torch.exp(-k * TIMES)).unsqueeze(-1)
    torch.testing.assert_close(pos, g + (Q0 - g) * decay, rtol=0, atol=1e-10)


def test_prodmp_replanned_segment_starts_at_the_conditioning_state():
    mp = WeightSpaceMP(MPConfig(type="prodmp", num_basis=4, weights_scale=0.3), 2.0, 0.02)
    w = torch.randn(5, mp.num_params, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    q_b, qd_b = Q0 + 0.1 * torch.randn(5, 7, dtype=torch.float64), 0.2 * torch.randn(5, 7, dtype=torch.float64)
    times = torch.linspace(0.5, 1.0, 26, dtype=torch.float64)
    pos, vel = mp.trajectory(w, times, torch.full((5,), 0.5, dtype=torch.float64), q_b, qd_b)
    torch.testing.assert_close(pos[:, 0], q_b, rtol=0, atol=1e-10)
    torch.testing.assert_close(vel[:, 0], qd_b, rtol=0, atol=1e-10)


def test_promp_is_offset_by_the_start_position():
    cfg = MPConfig(type="promp", num_basis=5, num_basis_zero_start=1, weights_scale=0.2)
    mp = WeightSpaceMP(cfg, 1.0, 0.02)
    raw = ProMP(7, 5, 1.0, num_basis_zero_start=1, weights_scale=0.2)
    w = torch.randn(3, 35, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    times = torch.linspace(0.0, 1.0, 51, dtype=torch.float64)
    pos, vel = mp.trajectory(w, times, 0.0, Q0.expand(3, 7), torch.zeros(3, 7))
    ref_pos, ref_vel = raw.trajectory(w, times)
    torch.testing.assert_close(pos, ref_pos + Q0, rtol=0, atol=1e-12)
    torch.testing.assert_close(vel, ref_vel, rtol=0, atol=1e-12)


def test_bad_input_names_the_argument():
    mp = WeightSpaceMP(MPConfig(type="promp", num_basis=2), 1.0, 0.02)
    with pytest.raises(ValueError, match="weights"):
        mp.trajectory(torch.zeros(13), TIMES[:10], 0.0, Q0, torch.zeros(7))
    with pytest.raises(ValueError, match="init_pos"):
        mp.trajectory(torch.zeros(14), TIMES[:10], 0.0, Q0[:6], torch.zeros(7))
    with pytest.raises(ValueError, match="cfg.type"):
        WeightSpaceMP(MPConfig(type="dmp"), 1.0, 0.02)
    with pytest.raises(ValueError, match="obs"):
        policy_input(np.zeros(3), 0, 10, True)


def test_scale_horizon_reaches_the_prodmp_and_old_skills_load_with_the_default():
    import dataclasses

    old = {k: v for k, v in dataclasses.asdict(MPConfig(num_basis=4)).items() if k != "scale_horizon"}
    assert MPConfig(**old).scale_horizon == 1.0  # skill metadata written before the field
    cfg = dict(type="prodmp", num_basis=4, weights_scale=0.3, goal_scale=0.3)
    today = WeightSpaceMP(MPConfig(**cfg), 2.0, 0.02)
    mpt = WeightSpaceMP(MPConfig(**cfg, scale_horizon=5.0), 2.0, 0.02)
    assert (today.mp.scale_horizon, mpt.mp.scale_horizon) == (1.0, 5.0)
    # The goal stays the exact attractor q_b + goal_scale * w_g either way; of the weights only
    # the last (centre at tau, still rising after it) loses authority: 1 / 1.380 per unit.
    w = torch.randn(3, 7, 5, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    for keep, factor in (([0, 1, 2, 4], 1.0), ([3], 1.37998)):
        masked = torch.zeros_like(w)
        masked[..., keep] = w[..., keep]
        pos_today = today.trajectory(masked.flatten(-2), TIMES, 0.0, Q0.expand(3, 7), torch.zeros(3, 7))[0]
        pos_mpt = mpt.trajectory(masked.flatten(-2), TIMES, 0.0, Q0.expand(3, 7), torch.zeros(3, 7))[0]
        torch.testing.assert_close(pos_today - Q0, factor * (pos_mpt - Q0), rtol=2e-5, atol=1e-12)
