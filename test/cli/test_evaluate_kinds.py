"""``evaluate`` reads every checkpoint kind the project writes (MP3-BB, Vlearn; step-based
PPO / TRPL in test_train_cli_smoke.py), dispatching on the checkpoint's metadata.

Each run is trained with the ``train`` CLI, then ``evaluate --checkpoint latest`` must print the
run's own last deterministic evaluation *exactly*: the weights are stored bit for bit
(float32 safetensors), the evaluation is the trainer's own code (``evaluate_mean_weights`` /
``evaluate_policy``) with the same episode count and reset seeds, on one torch thread, and the
simulations are deterministic, so any difference would be a real mismatch (wrong weights,
normalizer, squashing, seeds or task).
"""

import contextlib
import csv
import io
import json
import shutil

import pytest
import torch

from trpl_ros.cli import evaluate, train
from trpl_ros.learning.checkpoint import read_meta, save_checkpoint
from trpl_ros.learning.mp3_skill import SKILL_FORMAT

MP3BB = ["--config", "config/experiments/mp3bb_reach.yaml", "--set", "task.overrides={horizon: 50, control_dt_s: 0.02}",
         "--set", "trainer.iterations=2", "--set", "trainer.samples_per_iteration=8", "--set", "trainer.eval_every=1",
         "--set", "trainer.eval_episodes=2", "--set", "algorithm.epochs=5"]
VLEARN = ["--config", "config/experiments/vlearn_pointmass_tiny.yaml", "--set", "trainer.iterations=2",
          "--set", "algorithm.updates_per_epoch=40", "--set", "trainer.tensorboard=false",
          "--set", "trainer.progress_bar=false"]


def _cli(main, args) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in args])
    return code, out.getvalue(), err.getvalue()


def _train(args, out):
    code, stdout, stderr = _cli(train.main, [*args, "--out", out])
    assert code == 0, stderr
    rows = list(csv.DictReader((out / "progress.csv").open()))
    return json.loads(stdout.strip().splitlines()[-1]), rows, out / "checkpoints" / "latest.safetensors"


@pytest.fixture(scope="module")
def mp3_run(tmp_path_factory):
    return _train(MP3BB, tmp_path_factory.mktemp("mp3bb"))


@pytest.fixture(scope="module")
def vlearn_run(tmp_path_factory):
    return _train(VLEARN, tmp_path_factory.mktemp("vlearn"))


def _evaluate(*args) -> dict:
    code, stdout, stderr = _cli(evaluate.main, ["--checkpoint", *args])
    assert code == 0, stderr
    lines = stdout.strip().splitlines()
    assert len(lines) == 1
    return json.loads(lines[0])


def _assert_reproduces(result: dict, trained: dict, rows: list[dict]) -> None:
    logged = {k: v for k, v in trained.items() if k.startswith("eval/")}
    assert logged and {k: result[k] for k in logged} == logged
    # Not a coincidence of an untrained policy: the run's first evaluation differs.
    assert float(rows[0]["eval/return_mean"]) != result["eval/return_mean"]


def test_mp3bb_checkpoint_reproduces_the_runs_last_evaluation(mp3_run):
    trained, rows, latest = mp3_run
    result = _evaluate(latest)
    assert (result["kind"], result["iteration"], result["episodes"], result["seed"]) == ("mp3", 2, 2, 0)
    assert {"eval/success_rate", "eval/final_position_error_m", "eval/energy_mean", "eval/jerk_rms"} <= set(result)
    _assert_reproduces(result, trained, rows)
    assert result["eval/energy_mean"] > 0 and result["eval/final_position_error_m"] > 0
    # Another seed draws other goals, so other final errors.
    other = _evaluate(latest, "--seed", 1)
    assert other["seed"] == 1 and other["eval/final_position_error_m"] != result["eval/final_position_error_m"]


def test_vlearn_checkpoint_reproduces_the_runs_last_evaluation_whatever_its_name(vlearn_run, tmp_path):
    trained, rows, latest = vlearn_run
    # The kind comes from the metadata: a Vlearn file named like an MP3 skill is still Vlearn.
    renamed = tmp_path / "mp3bb_reach_skill.safetensors"
    shutil.copy(latest, renamed)
    result = _evaluate(renamed)
    assert (result["kind"], result["iteration"], result["episodes"]) == ("vlearn", 2, 16)
    _assert_reproduces(result, trained, rows)
    assert result["eval/length_mean"] == 20.0  # the point mass' fixed horizon
    assert _evaluate(latest, "--episodes", 3)["episodes"] == 3


def _assert_one_line_error(path, *fragments) -> None:
    code, stdout, stderr = _cli(evaluate.main, ["--checkpoint", path])
    assert code == 2 and stdout == ""
    assert stderr.startswith("evaluate: error: ") and stderr.strip().count("\n") == 0, stderr
    for fragment in (str(path), *fragments):
        assert fragment in stderr, stderr


@pytest.mark.parametrize("run", ["mp3_run", "vlearn_run"])
def test_a_truncated_checkpoint_is_a_one_line_error(run, request, tmp_path):
    latest = request.getfixturevalue(run)[2]
    data = latest.read_bytes()
    for size in (len(data) // 2, len(data) - 1, 100):
        cut = tmp_path / f"cut{size}.safetensors"
        cut.write_bytes(data[:size])
        _assert_one_line_error(cut, "not a readable safetensors file")


def test_mp3_metadata_without_a_usable_skill_is_a_one_line_error(mp3_run, tmp_path):
    latest = mp3_run[2]
    meta = {k: v for k, v in read_meta(latest).items() if k not in ("format", "version")}
    weights = {"policy/w": torch.zeros(3)}
    without = {k: v for k, v in meta.items() if k != "skill"}
    no_skill = save_checkpoint(tmp_path / "no_skill.safetensors", weights, without)
    _assert_one_line_error(no_skill, "no MP3 skill description")
    partial = save_checkpoint(tmp_path / "partial.safetensors", weights, {**meta, "skill": {"format": SKILL_FORMAT}})
    _assert_one_line_error(partial, "incomplete mp3 metadata")
    wrong_weights = save_checkpoint(tmp_path / "wrong.safetensors", weights, meta)
    _assert_one_line_error(wrong_weights, "'policy' does not match")
