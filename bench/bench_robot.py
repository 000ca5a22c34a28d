"""Physics and control-law throughput of the Panda scenes; one JSON line per figure.

For each scene: raw ``mj_step`` rate (the same-run baseline), the rate with the PD + gravity
controller in the loop at the default control rate (zero-order hold over
DEFAULT_CONTROL_DT_S / TIMESTEP_S physics steps) and at one control call per physics step, the
controller's share of a physics step's time (controller call time / decimation over the
mj_step time; goal: <= 0.25 at the default rate), and the controller call time in
microseconds. The loop rates are context: the two shares come from the same-run timings.
All timings are CPU time of this process (``time.process_time``), best of five interleaved
rounds: the machine is shared, and wall time would charge other processes' work to each loop.

    PYTHONPATH=. python bench/bench_robot.py [--seconds 2.0]
"""

from __future__ import annotations

import argparse
import json
import time

import mujoco
import numpy as np

from trpl_ros.control import DEFAULT_CONTROL_DT_S, GAINS_DEFAULT, PDGravityController
from trpl_ros.robot import HOME_Q, SCENES, TIMESTEP_S
from trpl_ros.robot.models import load_models


def _steps_per_second(mj_model, data, controller, decimation, n_steps, hold_torque):
    """Steps/s holding HOME_Q; without a controller, with the constant torque g(HOME_Q), which
    holds the arm there exactly, so that every loop simulates the same motion."""
    mujoco.mj_resetData(mj_model, data)
    data.qpos[:7] = HOME_Q
    data.ctrl[:] = hold_torque
    mujoco.mj_forward(mj_model, data)
    zeros = np.zeros(7)
    start = time.process_time()
    for k in range(n_steps):
        if controller is not None and k % decimation == 0:
            data.ctrl[:] = controller.torque(data.qpos[:7], data.qvel[:7], HOME_Q, zeros)
        mujoco.mj_step(mj_model, data)
    return n_steps / (time.process_time() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=1.0,
                        help="wall time per measured loop and scene, s (approximately)")
    args = parser.parse_args()
    default_decimation = round(DEFAULT_CONTROL_DT_S / TIMESTEP_S)
    for scene in SCENES:
        mj_model, pin_model = load_models(scene)
        controller = PDGravityController(pin_model, *GAINS_DEFAULT)
        data = mujoco.MjData(mj_model)
        hold = controller.gravity(HOME_Q)
        probe = _steps_per_second(mj_model, data, None, 1, 2000, hold)
        n_steps = max(2000, int(probe * args.seconds / 10))
        zeros = np.zeros(7)
        # Five interleaved rounds, best of each: the machine is shared and noisy.
        raw, at_default, every_step, call_us = 0.0, 0.0, 0.0, np.inf
        for _ in range(5):
            raw = max(raw, _steps_per_second(mj_model, data, None, 1, n_steps, hold))
            at_default = max(at_default, _steps_per_second(
                mj_model, data, controller, default_decimation, n_steps, hold))
            every_step = max(every_step, _steps_per_second(
                mj_model, data, controller, 1, n_steps, hold))
            start = time.process_time()
            for _ in range(n_steps // 2):
                controller.torque(HOME_Q, zeros, HOME_Q, zeros)
            call_us = min(call_us, (time.process_time() - start) / (n_steps // 2) * 1e6)
        step_us = 1e6 / raw
        figures = [
            ("mj_step_rate", raw, "steps/s", None),
            ("controlled_step_rate_default", at_default, "steps/s",
             {"control_dt_s": DEFAULT_CONTROL_DT_S, "decimation": default_decimation}),
            ("controlled_step_rate_every_step", every_step, "steps/s", {"decimation": 1}),
            # Controller time per physics step over mj_step time, both best-of-5 in this run.
            ("controller_share_of_step_default", call_us / default_decimation / step_us,
             "ratio", {"goal_max": 0.25, "baseline": "mj_step_rate"}),
            ("controller_share_of_step_every_step", call_us / step_us, "ratio",
             {"baseline": "mj_step_rate"}),
            ("controller_call", call_us, "us", None),
        ]
        for name, value, unit, extra in figures:
            line = {"bench": "robot", "scene": scene, "figure": name, "value": round(value, 4),
                    "unit": unit, "timestep_s": TIMESTEP_S}
            if extra:
                line.update(extra)
            print(json.dumps(line))


if __name__ == "__main__":
    main()
