"""The physics side of the rollouts: a process that owns simulations and runs segments.

``EpisodeWorker`` keeps one ``PandaSim`` per episode slot (sharing one MjModel) and executes
the control loop of the contract for a whole segment:

    q, qd = sim.state(); q_des, qd_des = sampler.sample(t_k)
    tau = controller.torque(q, qd, q_des, qd_des); sim.advance(tau)

(``PandaSim.advance_tracking``: that loop's result bit for bit, on a faster path), then scores the segment's steps in one vectorized call. It draws no random numbers itself
(contexts and goal switches come from the per-episode generator the parent names by seed), so
which process runs an episode cannot change it. ``serve`` is the process entry point: a loop
answering ``(method, args)`` requests on a pipe; an exception inside one episode ends that
episode (``error`` in its result), an exception in a request is sent back, and the loop keeps
serving either way.
"""

from __future__ import annotations

import sys
import traceback

import numpy as np

from trpl_ros.control import PDGravityController, TrajectorySampler
from trpl_ros.control.trajectory_sampler import sample_many_batched
from trpl_ros.robot.models import load_models
from trpl_ros.sim.returns import segment_return
from trpl_ros.sim.simulator import PandaSim
from trpl_ros.sim.tasks import make_task


class EpisodeWorker:
    """Simulations of one worker for the task ``task_name`` with ``task_overrides``.

    Parameters
    ----------
    task_name : str
    task_overrides : dict
    kp, kd : array, shape [7]
        PD gains (N m/rad, N m s/rad) for the task's control period.
    """

    def __init__(self, task_name: str, task_overrides: dict, kp, kd):
        self.task = make_task(task_name, **task_overrides)
        self._models = load_models(self.task.scene, armature=self.task.armature)
        self.controller = PDGravityController(self._models[1], kp, kd)
        self._sims: dict[int, PandaSim] = {}
        self._returns: dict[int, float] = {}
        self._errors: dict[int, str] = {}

    def _sim(self, slot: int) -> PandaSim:
        if slot not in self._sims:
            self._sims[slot] = PandaSim(self.task, models=self._models)
        return self._sims[slot]

    def reset(self, slots, seeds, contexts) -> dict:
        """Start the episodes ``slots`` [A]; episode i draws from ``default_rng(seeds[i])``.

        Returns
        -------
        dict of arrays: ``obs`` [A, obs_dim], ``context_obs`` [A, context_obs_dim],
        ``context`` [A, context_dim], ``q``, ``qd`` [A, 7].
        """
        out = {"obs": [], "context_obs": [], "context": [], "q": [], "qd": []}
        for slot, seed, context in zip(slots, seeds, contexts):
            sim = self._sim(slot)
            out["obs"].append(sim.reset(context, np.random.default_rng(seed)))
            out["context_obs"].append(sim.context_observation())
            out["context"].append(sim.context)
            q, qd = sim.state()
            out["q"].append(q)
            out["qd"].append(qd)
            self._returns[slot] = 0.0
            self._errors.pop(slot, None)
        return {name: np.array(values) for name, values in out.items()}

    def metrics(self, slots) -> dict:
        """End the episodes ``slots`` [A] where they are (an invalid trajectory stopped them).

        Returns
        -------
        dict of arrays [A]: ``success`` (False), ``energy``, ``length``,
        ``final_position_error_m``, ``final_rotation_error_rad``, ``jerk_rms``.
        """
        names = ("energy", "length", "final_position_error_m", "final_rotation_error_rad", "jerk_rms")
        out = {"success": [], **{name: [] for name in names}}
        for slot in slots:
            self._errors[slot] = "invalid trajectory: not executed"
            metrics = self._sims[slot].episode_metrics()
            out["success"].append(False)
            for name in names:
                out[name].append(getattr(metrics, name))
        return {name: np.array(values) for name, values in out.items()}

    def run_segment(self, slots, step_start: int, num_steps: int, times_s, positions, velocities,
                    with_obs: bool = True, lookahead_steps: int = 0) -> dict:
        """Run each episode of ``slots`` [A] through one planned segment.

        Parameters
        ----------
        slots : list of int, length A
        step_start, num_steps : int
            The segment covers control steps step_start .. step_start + num_steps - 1.
        times_s : array, shape [n_knots]
        positions, velocities : array, shape [A, n_knots, 7]
        with_obs : bool
            Whether to return the full observations (MP3-BB's policy never sees them).
        lookahead_steps : int
            0: control step k tracks the segment at t_k; 1: at t_{k+1} (``RolloutConfig.track_ahead``).

        Returns
        -------
        dict of arrays [A, ...]: ``returns`` (segment return), ``done``, ``diverged``,
        ``obs`` (if ``with_obs``), ``q``, ``qd`` (state at the segment's end), and per finished episode the
        metrics ``episode_return``, ``success``, ``energy``, ``length``,
        ``final_position_error_m``, ``final_rotation_error_rad``, ``jerk_rms``; ``errors`` maps slot
        positions to messages of episodes ended by an exception.
        """
        times_s = np.asarray(times_s, dtype=float)
        n = len(slots)
        out = {
            "returns": np.zeros(n), "done": np.zeros(n, bool), "diverged": np.zeros(n, bool),
            "episode_return": np.zeros(n), "success": np.zeros(n, bool), "energy": np.zeros(n),
            "length": np.zeros(n, int), "final_position_error_m": np.zeros(n),
            "final_rotation_error_rad": np.zeros(n), "jerk_rms": np.zeros(n), "errors": {},
        }
        obs, qs, qds = [], [], []
        task, controller = self.task, self.controller
        sample_times = [task.step_time_s(k + int(lookahead_steps)) for k in range(step_start, step_start + num_steps)]
        try:
            # All episodes in one vectorized pass; elementwise the floats of each episode's
            # sampler.sample_many, which is sample(t_k)'s formula (the nodes' path).
            desired = sample_many_batched(times_s, positions, velocities, sample_times)
        except (ValueError, FloatingPointError):
            desired = None  # bad knots somewhere: each episode's own sampler names them below
        for i, slot in enumerate(slots):
            sim = self._sims[slot]
            if sim.step_index != step_start or sim.done or slot in self._errors:
                raise ValueError(
                    f"step_start: episode slot {slot} is at step {sim.step_index} (done={sim.done}), "
                    f"expected a running episode at step {step_start}"
                )
            aborted = False
            try:
                if desired is None:
                    sampler = TrajectorySampler(times_s, positions[i], velocities[i])
                    desired_q, desired_qd = sampler.sample_many(sample_times)
                else:
                    desired_q, desired_qd = desired[0][i], desired[1][i]
                sim.advance_tracking(controller, desired_q, desired_qd)
            except (ValueError, FloatingPointError) as error:
                aborted = True
                self._errors[slot] = out["errors"][i] = f"{type(error).__name__}: {error}"
            rewards, _ = sim.score(step_start, sim.step_index)
            ret = segment_return(rewards, aborted, task.diverged_reward)
            self._returns[slot] += ret
            out["returns"][i] = ret
            diverged = sim.diverged or aborted
            out["diverged"][i] = diverged
            done = diverged or sim.done
            out["done"][i] = done
            if done:
                metrics = sim.episode_metrics()
                out["episode_return"][i] = self._returns[slot]
                out["success"][i] = metrics.success and not aborted
                out["energy"][i] = metrics.energy
                out["length"][i] = metrics.length
                out["final_position_error_m"][i] = metrics.final_position_error_m
                out["final_rotation_error_rad"][i] = metrics.final_rotation_error_rad
                out["jerk_rms"][i] = metrics.jerk_rms
            if with_obs:
                obs.append(sim.observation())
            q, qd = sim.state()
            qs.append(q)
            qds.append(qd)
        out["q"], out["qd"] = np.array(qs), np.array(qds)
        if with_obs:
            out["obs"] = np.array(obs)
        return out


def serve(connection, task_name: str, task_overrides: dict, kp, kd) -> None:
    """Process entry point: answer ``(method, args)`` requests on ``connection`` until None."""
    if "torch" in sys.modules:  # never needed here; if imported anyway, keep it to one thread
        sys.modules["torch"].set_num_threads(1)
    answer_requests(connection, EpisodeWorker(task_name, task_overrides, kp, kd))


def answer_requests(connection, worker) -> None:
    """Answer ``(method, args)`` requests on ``connection`` with ``worker``'s methods until None
    (or until the other end goes away); ``("ok", value)`` or ``("error", traceback)`` each."""
    while True:
        try:
            request = connection.recv()
        except (EOFError, OSError):  # the parent is gone
            break
        if request is None:
            break
        method, args = request
        try:
            answer = ("ok", getattr(worker, method)(*args))
        except Exception:  # reported to the parent, which raises it; this loop keeps serving
            answer = ("error", traceback.format_exc())
        try:
            connection.send(answer)
        except OSError:  # the parent is gone; part of the message may be out: never send after it
            break
        except Exception:  # the answer does not pickle (before any byte is sent): reported as above
            connection.send(("error", traceback.format_exc()))
    connection.close()
