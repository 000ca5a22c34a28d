"""Segment returns: the one reduction of step rewards to the returns of MP3 samples.

An MP3 sample is (observation at t_k, weights, segment return); the segment return of the
segment planned at step a and ending before step b is ``sum(rewards[a:b])``, one numpy sum of
the segment's rewards in step order. A segment the controller could not execute (its desired
trajectory has non-finite knots: ``TrajectorySampler`` refuses it) ends the episode where it
starts and returns the task's ``diverged_reward`` on top of the rewards it ran (none).

The in-process workers (``rollout_worker.EpisodeWorker``) add up each segment as it runs;
planner_node adds up a whole episode from its ``task/reward`` messages. Both call this module,
so an episode has the same returns through the nodes as in-process, bit for bit.
"""

from __future__ import annotations

import numpy as np


def segment_return(rewards, aborted: bool, diverged_reward: float) -> float:
    """Return of one segment.

    Parameters
    ----------
    rewards : array, shape [n]
        Rewards of the segment's executed control steps, in order (n = 0 for a segment aborted
        before its first step).
    aborted : bool
        Whether the segment could not be executed (the episode ends with it).
    diverged_reward : float
        The task's penalty of an aborted segment (``Task.diverged_reward``).
    """
    return float(np.asarray(rewards, dtype=float).sum()) + (float(diverged_reward) if aborted else 0.0)


def segment_returns(rewards, starts, aborted: bool = False, diverged_reward: float = 0.0) -> np.ndarray:
    """Returns of an episode's segments.

    Parameters
    ----------
    rewards : array, shape [T]
        Rewards of the episode's executed control steps 0 .. T - 1.
    starts : sequence of int
        Control step at which each segment was planned, increasing, starting at 0; the last
        segment ends at T (or at its own start when ``aborted``).
    aborted : bool
        Whether the last segment could not be executed.
    diverged_reward : float
        The task's penalty of an aborted segment.

    Returns
    -------
    array, shape [len(starts)]
    """
    rewards = np.asarray(rewards, dtype=float)
    bounds = [int(k) for k in starts] + [rewards.size]
    last = len(starts) - 1
    return np.array([segment_return(rewards[a:min(b, rewards.size)], aborted and i == last, diverged_reward)
                     for i, (a, b) in enumerate(zip(bounds[:-1], bounds[1:]))])
