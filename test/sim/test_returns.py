"""Segment returns: one reduction for the rollout workers and the planner node."""

import numpy as np

from trpl_ros.sim.returns import segment_return, segment_returns


def test_segments_sum_their_own_steps_as_one_numpy_sum():
    rewards = np.random.default_rng(0).normal(size=60)
    got = segment_returns(rewards, [0, 25, 50])
    expected = [float(rewards[0:25].sum()), float(rewards[25:50].sum()), float(rewards[50:60].sum())]
    assert got.tolist() == expected  # bit for bit: the same numpy sums


def test_an_aborted_segment_pays_the_diverged_reward_on_top_of_what_it_ran():
    rewards = np.array([-1.0, -2.0, -3.0])
    got = segment_returns(rewards, [0, 3], aborted=True, diverged_reward=-1000.0)
    assert got.tolist() == [-6.0, -1000.0]
    assert segment_returns(np.zeros(0), [0], aborted=True, diverged_reward=-500.0).tolist() == [-500.0]
    assert segment_return(rewards, True, -1000.0) == -1006.0
    assert segment_return(rewards, False, -1000.0) == -6.0
