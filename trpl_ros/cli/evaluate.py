"""``evaluate``: deterministic episodes (mean action, frozen normalizer) of a saved policy.

    evaluate --checkpoint runs/x/checkpoints/best.safetensors [--episodes N] [--seed N]

Prints one JSON line with ``eval/return_mean``, ``eval/return_std``, ``eval/length_mean``,
``eval/success_rate``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from trpl_ros.learning.checkpoint import CheckpointError, load_checkpoint, load_module
from trpl_ros.learning.config import ConfigError, ExperimentConfig, from_dict


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="evaluate", description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", type=Path, required=True, help="checkpoint file (.safetensors)")
    ap.add_argument("--episodes", type=int, default=10, help="episodes (one per environment copy)")
    ap.add_argument("--seed", type=int, help="evaluation seed (default: the run's seed)")
    args = ap.parse_args(argv)
    if args.episodes < 1:
        print(f"evaluate: error: --episodes: expected a positive int, got {args.episodes}", file=sys.stderr)
        return 2
    from trpl_ros.cli.train import ensure_registered
    from trpl_ros.learning.trainer import build_policy, evaluate_policy, make_vector_env
    try:
        tensors, meta = load_checkpoint(args.checkpoint)
        if not isinstance(meta.get("config"), dict):
            raise CheckpointError(f"checkpoint {args.checkpoint}: no config in metadata")
        cfg = from_dict(ExperimentConfig, meta["config"])
        ensure_registered(cfg.env.id)
        envs = make_vector_env(cfg.env.id, args.episodes, cfg.env.kwargs)
        policy = build_policy(cfg, envs.single_observation_space.shape[0], envs.single_action_space.shape[0])
        load_module("policy", policy, tensors, args.checkpoint)
        policy.eval()
        metrics = evaluate_policy(policy, envs, cfg.seed if args.seed is None else args.seed)
        envs.close()
    except (ConfigError, CheckpointError, ValueError) as err:
        print(f"evaluate: error: {err}", file=sys.stderr)
        return 2
    print(json.dumps({"checkpoint": str(args.checkpoint), "iteration": meta.get("iteration"),
                      "episodes": args.episodes, **metrics}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
