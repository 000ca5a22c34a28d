"""Trainer: exact resume, checkpoint validation, config loading, CSV log on resume."""

import csv

import pytest
import torch
from safetensors.torch import save_file

from trpl_ros.learning.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from trpl_ros.learning.config import ConfigError, load_config
from trpl_ros.learning.logging import CsvLogger
from trpl_ros.learning.trainers.onpolicy import Trainer

torch.set_num_threads(1)

TINY = ["env.id=trpl_ros/PointMass-v0", "env.num_envs=4", "trainer.samples_per_iteration=96",
        "policy.hidden=[16,16]", "value.hidden=[16,16]", "algorithm.num_minibatches=3", "algorithm.epochs=3",
        "algorithm.value_epochs=2", "trainer.eval_every=2", "trainer.eval_episodes=3",
        "algorithm.normalize_rewards=true", "trainer.tensorboard=false", "trainer.progress_bar=false"]


def _metrics_without_time(m):
    return {k: v for k, v in m.items() if not k.startswith("time/")}


@pytest.mark.parametrize("surrogate", ["ppo", "trpl"])
def test_resume_matches_the_uninterrupted_run(tmp_path, surrogate):
    overrides = [*TINY, f"algorithm.surrogate={surrogate}", "trainer.iterations=4"]
    full = Trainer(load_config(None, overrides + [f"trainer.out_dir={tmp_path / 'a'}"]), default_callbacks=False)
    reference = []
    for i in range(4):
        reference.append(_metrics_without_time(full.train_iteration()))
        if i == 1:
            ckpt = full.save(tmp_path / "at2.safetensors")
    resumed = Trainer.from_checkpoint(ckpt, default_callbacks=False)
    assert (resumed.iteration, resumed.env_steps) == (2, 2 * 96)
    continued = [_metrics_without_time(resumed.train_iteration()) for _ in range(2)]
    assert continued == reference[2:]
    for (k, a), b in zip(full.policy.state_dict().items(), resumed.policy.state_dict().values()):
        assert torch.equal(a, b), k


def test_train_writes_latest_best_and_csv_and_resumes_the_log(tmp_path):
    cfg = load_config(None, [*TINY, "trainer.iterations=3", "trainer.checkpoint_every=1",
                             f"trainer.out_dir={tmp_path}"])

    class KeepSecond:  # a user callback: runs after the built-in ones
        def on_train_start(self, trainer):
            pass

        def on_iteration_end(self, trainer, metrics):
            if trainer.iteration == 2:
                (tmp_path / "at2.safetensors").write_bytes(latest.read_bytes())

        def on_train_end(self, trainer):
            pass

    latest = tmp_path / "checkpoints/latest.safetensors"
    Trainer(cfg, callbacks=[KeepSecond()]).train()
    best = tmp_path / "checkpoints/best.safetensors"
    _, meta = load_checkpoint(latest)
    assert meta["iteration"] == 3 and meta["env_steps"] == 3 * 96 and meta["config"]["seed"] == 0
    assert load_checkpoint(best)[1]["iteration"] in (2, 3)
    rows = list(csv.DictReader((tmp_path / "progress.csv").open()))
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3]
    assert rows[0]["eval/return_mean"] == "" and rows[1]["eval/return_mean"] != ""
    # A crash after iteration 3's log but before its checkpoint: resuming from iteration 2 must
    # drop row 3 and write it again.
    cfg2 = load_config(None, [*TINY, "trainer.iterations=4", f"trainer.out_dir={tmp_path}"])
    trainer = Trainer(cfg2)
    trainer.load_state(tmp_path / "at2.safetensors")
    assert trainer.iteration == 2
    trainer.train()
    rows = list(csv.DictReader((tmp_path / "progress.csv").open()))
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3, 4]


def test_corrupt_foreign_and_mismatched_checkpoints_fail_in_one_line(tmp_path):
    trainer = Trainer(load_config(None, [*TINY, f"trainer.out_dir={tmp_path}"]), default_callbacks=False)
    good = trainer.save(tmp_path / "good.safetensors")
    damaged = tmp_path / "damaged.safetensors"
    damaged.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    garbage = tmp_path / "garbage.safetensors"
    garbage.write_bytes(b"\x00" * 64)
    foreign = tmp_path / "foreign.safetensors"
    save_file({"w": torch.zeros(2)}, str(foreign), metadata={"format": "pt"})
    other_format = tmp_path / "other.safetensors"  # (editing a sealed file's tag would read as corrupt)
    save_file({"w": torch.zeros(2)}, str(other_format), metadata={"trpl_ros": '{"format": "trpl_ros.checkpoint/9"}'})
    for path, message in ((tmp_path / "missing.safetensors", "no such file"), (damaged, "damaged|readable"),
                          (garbage, "not a readable safetensors"), (foreign, "not a trpl_ros checkpoint"),
                          (other_format, "foreign format")):
        with pytest.raises(CheckpointError, match=message) as err:
            trainer.load_state(path)
        assert "\n" not in str(err.value)
    bigger = Trainer(load_config(None, [*TINY, "policy.hidden=[8]"]), default_callbacks=False)
    with pytest.raises(CheckpointError, match="'policy' does not match") as err:
        bigger.load_state(good)
    assert "\n" not in str(err.value)


def test_checkpoint_write_is_atomic_and_leaves_no_temp_files(tmp_path):
    path = save_checkpoint(tmp_path / "c.safetensors", {"x": torch.arange(3.0)}, {"iteration": 7})
    tensors, meta = load_checkpoint(path)
    assert torch.equal(tensors["x"], torch.arange(3.0)) and meta["iteration"] == 7
    assert meta["format"] == "trpl_ros.checkpoint/1" and "version" in meta
    with pytest.raises(TypeError):
        save_checkpoint(path, {"x": torch.zeros(1)}, {"bad": object()})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.safetensors"]
    assert load_checkpoint(path)[1]["iteration"] == 7  # the failed write did not touch it


def test_config_errors_name_the_key_and_the_valid_keys(tmp_path):
    with pytest.raises(ConfigError, match=r"unknown key 'algorithm.lrr'; valid keys: .*algorithm.lr, "):
        load_config(None, ["algorithm.lrr=1e-3"])
    with pytest.raises(ConfigError, match=r"unknown key 'trainr'; valid keys: name, seed, env"):
        load_config(None, ["trainr.iterations=3"])
    with pytest.raises(ConfigError, match=r"trainer.iterations: expected int, got 'many'"):
        load_config(None, ["trainer.iterations=many"])
    with pytest.raises(ConfigError, match="key=value"):
        load_config(None, ["algorithm.lr"])
    path = tmp_path / "c.yaml"
    path.write_text("algorithm:\n  lr: 1e-4\n  max_grad_norm: null\nenv: {num_envs: 3}\n")
    cfg = load_config(path, ["seed=5", "policy.hidden=[7, 9]"])
    assert cfg.algorithm.lr == 1e-4 and cfg.algorithm.max_grad_norm is None
    assert cfg.env.num_envs == 3 and cfg.seed == 5 and cfg.policy.hidden == [7, 9]
    with pytest.raises(ValueError, match="samples_per_iteration"):
        Trainer(load_config(None, ["env.num_envs=3", "trainer.samples_per_iteration=10"]), default_callbacks=False)
    with pytest.raises(ValueError, match="env.id: unknown Gymnasium environment 'nope/Nope-v0'"):
        Trainer(load_config(None, ["env.id=nope/Nope-v0"]), default_callbacks=False)


def test_csv_logger_widens_the_header_for_new_keys(tmp_path):
    class Run:
        iteration, env_steps = 0, 0
    log, run = CsvLogger(tmp_path / "p.csv"), Run()
    log.on_train_start(run)
    run.iteration, run.env_steps = 1, 10
    log.on_iteration_end(run, {"a": 1.0})
    run.iteration, run.env_steps = 2, 20
    log.on_iteration_end(run, {"a": 2.0, "b": 3.0})
    rows = list(csv.DictReader((tmp_path / "p.csv").open()))
    assert rows == [{"iteration": "1", "env_steps": "10", "a": "1.0", "b": ""},
                    {"iteration": "2", "env_steps": "20", "a": "2.0", "b": "3.0"}]
