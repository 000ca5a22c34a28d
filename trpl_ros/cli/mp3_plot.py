"""``mp3_plot``: run a learned MP3 skill from its checkpoint and plot desired vs executed joints.

    python -m trpl_ros.cli.mp3_plot --checkpoint runs/x/checkpoints/best.safetensors \
        --out fig.png [--seed N] [--episodes E]

Prints one JSON line with the plotted episode's return, success, energy (sum tau^2, N^2 m^2) and
RMS jerk of the executed trajectory (rad/s^3).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="mp3_plot", description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", type=Path, required=True, help="MP3 checkpoint (.safetensors)")
    ap.add_argument("--out", type=Path, required=True, help="PNG to write")
    ap.add_argument("--seed", type=int, default=0, help="episode seed (contexts as in RolloutPool.run)")
    ap.add_argument("--episodes", type=int, default=1, help="episodes to run; the first is plotted")
    args = ap.parse_args(argv)

    from trpl_ros.sim.mp3_wiring import record_episodes
    from trpl_ros.learning.checkpoint import CheckpointError
    from trpl_ros.learning.mp3_metrics import jerk_rms
    from trpl_ros.learning.mp3_skill import load_skill
    from trpl_ros.learning.plots import plot_desired_vs_executed
    from trpl_ros.sim.rollout import RolloutConfig

    try:
        skill = load_skill(args.checkpoint)
    except CheckpointError as err:
        print(f"mp3_plot: error: {err}", file=sys.stderr)
        return 2
    m = skill.meta
    config = RolloutConfig(task=m["task"], task_overrides=m["task_overrides"], replan_every=m["replan_every"],
                           condition_on_desired=m["condition_on_desired"],
                           observe_desired=bool(m.get("observe_desired", False)),
                           observation="context" if m["use_context"] else "full")
    calls = []

    def policy(obs):
        step_k = 0 if m["replan_every"] is None else len(calls) * m["replan_every"]
        calls.append(step_k)
        return skill.act(obs, step_k)

    rec = record_episodes(config, policy, skill.mp, args.episodes, args.seed)
    plot_desired_vs_executed(rec.times_s, rec.q_des[0], rec.q[0], args.out,
                             replan_times_s=np.array(calls) * m["control_dt_s"], title=f"{m['task']} (seed {args.seed})")
    summary = {"out": str(args.out), "return": float(rec.returns[0]), "success": bool(rec.success[0]),
               "energy": float((rec.tau_policy[0] ** 2).sum()),
               "jerk_rms_rad_s3": float(jerk_rms(rec.q[0], m["control_dt_s"]))}
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
