"""Vlearn end to end: learning on the point mass against its analytic optimum, determinism,
exact resume from a checkpoint, the table C.1 configs, and the train CLI dispatch."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from trpl_ros.learning.config import ConfigError
from trpl_ros.learning.trainers.onpolicy import _EVAL, derived_seeds, make_vector_env
from trpl_ros.learning.trainers.vlearn import VlearnTrainer, load_vlearn_config

torch.set_num_threads(1)
REPO = Path(__file__).resolve().parents[2]
TINY = REPO / "config/experiments/vlearn_pointmass_tiny.yaml"
QUIET = ["trainer.tensorboard=false", "trainer.progress_bar=false"]


def _trainer(tmp_path, *overrides):
    cfg = load_vlearn_config(TINY, [f"trainer.out_dir={tmp_path}", *QUIET, *overrides])
    return VlearnTrainer(cfg, default_callbacks=False)


def _point_mass_bounds(seed, episodes, dt_s=0.1, horizon=20):
    """Returns of the evaluation episodes: zero action (-T ||p0||^2) and the optimum.

    The optimum moves every axis towards 0 at the speed limit 1 m/s until it arrives; that
    minimizes every |p_k,i| at once, so it minimizes each step's cost."""
    envs = make_vector_env("trpl_ros/PointMass-v0", episodes)
    p0, _ = envs.reset(seed=derived_seeds(seed, _EVAL, n=episodes))
    envs.close()
    p0 = np.abs(p0.astype(np.float64))
    k = np.arange(1, horizon + 1)[:, None, None]
    optimum = -(np.maximum(p0[None] - dt_s * k, 0.0) ** 2).sum((0, 2))
    return float(-(horizon * (p0 ** 2).sum(-1)).mean()), float(optimum.mean())


def test_vlearn_closes_most_of_the_gap_to_the_optimum_on_the_point_mass(tmp_path):
    trainer = _trainer(tmp_path, "trainer.iterations=3", "trainer.eval_every=0")
    zero, optimum = _point_mass_bounds(trainer.cfg.seed, trainer.cfg.trainer.eval_episodes)
    start = trainer.evaluate()["eval/return_mean"]
    # The initial mean action is ~0 (mean head gain 0.01): the start is the zero-action return.
    assert start == pytest.approx(zero, rel=0.05)
    metrics = trainer.train()
    trainer.close()
    assert trainer.env_steps == 3 * 250 * 4 and len(trainer.buffer) == trainer.env_steps
    final = metrics["eval/return_mean"]
    assert final <= optimum + 1e-9  # nothing beats the optimum
    assert final >= zero + 0.5 * (optimum - zero), (zero, optimum, start, final)
    # The trust region held at every policy update (KL projection, per state).
    assert metrics["projection/fallbacks"] == 0.0


def _state(trainer):
    return {k: v.clone() for k, v in trainer.agent.state_dict().items()}


def test_same_seed_same_numbers_and_another_seed_differs(tmp_path):
    runs = []
    for i, seed in enumerate((0, 0, 1)):
        trainer = _trainer(tmp_path / str(i), "trainer.iterations=1", "algorithm.updates_per_epoch=60",
                           f"seed={seed}")
        metrics = trainer.train()
        runs.append((_state(trainer), metrics))
        trainer.close()
    (a, ma), (b, mb), (c, _) = runs
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert ma["eval/return_mean"] == mb["eval/return_mean"]
    assert any(not torch.equal(a[k], c[k]) for k in a)


def test_resume_from_a_checkpoint_reproduces_the_uninterrupted_run(tmp_path):
    steps = ["algorithm.updates_per_epoch=60", "trainer.iterations=2"]
    straight = _trainer(tmp_path / "straight", *steps)
    straight.train()
    straight.close()
    first = _trainer(tmp_path / "first", *steps)
    first.train_iteration()
    first.save(tmp_path / "epoch1.safetensors")
    first.close()
    resumed = VlearnTrainer.from_checkpoint(tmp_path / "epoch1.safetensors", default_callbacks=False)
    assert resumed.iteration == 1 and len(resumed.buffer) == 60 * 4
    resumed.train()
    resumed.close()
    a, b = _state(straight), _state(resumed)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert resumed.env_steps == straight.env_steps
    assert torch.equal(straight.buffer.storage["obs"], resumed.buffer.storage["obs"])


def test_table_c1_config_and_bad_keys():
    cfg = load_vlearn_config(REPO / "config/experiments/vlearn_mujoco.yaml")
    a = cfg.algorithm
    assert (a.batch_size, a.buffer_size, a.lr, a.critic_lr, a.mean_bound, a.cov_bound, a.updates_per_epoch,
            a.policy_update_interval, a.polyak, a.trust_region_coef, a.gamma, a.truncation) == (
        64, 500000, 5e-4, 5e-4, 0.1, 0.0005, 1000, 2, 5e-3, 10.0, 0.99, 1.0)
    assert cfg.policy.hidden == [256, 256] and cfg.policy.activation == "relu" and cfg.value.hidden == [256, 256]
    assert load_vlearn_config(REPO / "config/experiments/vtrace_mujoco.yaml").algorithm.critic_loss == "vtrace"
    with pytest.raises(ConfigError, match="algorithm.polyak_weight"):
        load_vlearn_config(TINY, ["algorithm.polyak_weight=0.1"])
    with pytest.raises(ValueError, match="critic_loss"):
        _trainer(Path("/nonexistent"), "algorithm.critic_loss=retrace")


def test_train_cli_dispatches_on_algorithm_name_and_resumes(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    common = ["--set", "algorithm.updates_per_epoch=20", "--set", "trainer.eval_episodes=4",
              "--set", "trainer.tensorboard=false"]
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "trpl_ros.cli.train", "--config", str(TINY), *common,
                           "--set", "trainer.iterations=2", "--out", str(out)],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["iteration"] == 2 and summary["env_steps"] == 2 * 20 * 4
    assert (out / "checkpoints/latest.safetensors").is_file() and (out / "progress.csv").is_file()
    proc = subprocess.run([sys.executable, "-m", "trpl_ros.cli.train", "--resume",
                           str(out / "checkpoints/latest.safetensors"), "--set", "trainer.iterations=3"],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout.strip().splitlines()[-1])["env_steps"] == 3 * 20 * 4
