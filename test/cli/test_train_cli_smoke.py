"""train / evaluate / report end to end as subprocesses, with a tiny budget."""

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
TINY = ["--set", "trainer.iterations=3", "--set", "trainer.samples_per_iteration=64", "--set", "trainer.eval_every=1",
        "--set", "trainer.eval_episodes=4", "--set", "algorithm.epochs=2", "--set", "algorithm.value_epochs=2"]


def _run(module, *args):
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-m", module, *map(str, args)], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=120)


def test_train_evaluate_report_end_to_end(tmp_path):
    runs = []
    for seed in (0, 1):
        out = tmp_path / f"trpl_s{seed}"
        proc = _run("trpl_ros.cli.train", "--config", "config/experiments/trpl_bandit_tiny.yaml", *TINY,
                    "--seed", seed, "--out", out)
        assert proc.returncode == 0, proc.stderr
        summary = json.loads(proc.stdout.strip().splitlines()[-1])
        assert summary["iteration"] == 3 and summary["env_steps"] == 3 * 64
        assert (out / "checkpoints/latest.safetensors").is_file() and (out / "checkpoints/best.safetensors").is_file()
        assert list((out / "tb").glob("events.out.tfevents.*"))
        rows = list(csv.DictReader((out / "progress.csv").open()))
        assert len(rows) == 3 and float(rows[-1]["eval/return_mean"]) == summary["eval/return_mean"]
        runs.append(out)

    proc = _run("trpl_ros.cli.evaluate", "--checkpoint", runs[0] / "checkpoints/latest.safetensors",
                "--episodes", 4)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    # Same policy, same evaluation seeds and episode count as the run's own last evaluation.
    last = list(csv.DictReader((runs[0] / "progress.csv").open()))[-1]
    assert result["iteration"] == 3
    assert abs(result["eval/return_mean"] - float(last["eval/return_mean"])) < 1e-12

    png = tmp_path / "curves.png"
    proc = _run("trpl_ros.cli.report", *runs, "--out", png, "--reps", 200)
    assert proc.returncode == 0, proc.stderr
    line = json.loads(proc.stdout.strip())
    assert line["group"] == "trpl_bandit_tiny" and line["runs"] == 2
    finals = sorted(float(list(csv.DictReader((r / "progress.csv").open()))[-1]["eval/return_mean"]) for r in runs)
    # With two runs the IQM is their mean and every bootstrap resample lies between them.
    assert abs(line["iqm"] - sum(finals) / 2) < 1e-12
    assert finals[0] - 1e-12 <= line["ci95"][0] <= line["ci95"][1] <= finals[1] + 1e-12
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_train_resume_continues_and_bad_input_is_one_line(tmp_path):
    out = tmp_path / "ppo"
    proc = _run("trpl_ros.cli.train", "--config", "config/experiments/ppo_bandit_tiny.yaml", *TINY, "--out", out)
    assert proc.returncode == 0, proc.stderr
    proc = _run("trpl_ros.cli.train", "--resume", out / "checkpoints/latest.safetensors",
                "--set", "trainer.iterations=4")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout.strip().splitlines()[-1])["iteration"] == 4
    assert [r["iteration"] for r in csv.DictReader((out / "progress.csv").open())] == ["1", "2", "3", "4"]

    proc = _run("trpl_ros.cli.train", "--config", "config/experiments/ppo_bandit_tiny.yaml", "--set", "algorithm.lrr=1")
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0
    assert "unknown key 'algorithm.lrr'" in proc.stderr and "algorithm.lr" in proc.stderr

    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not a checkpoint")
    proc = _run("trpl_ros.cli.evaluate", "--checkpoint", bad)
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0
    assert "not a readable safetensors file" in proc.stderr
