"""The ``train`` CLI runs an MP3-BB config end to end, resumes it, and ``mp3_plot`` rebuilds
the skill from the checkpoint alone."""

import json

from trpl_ros.cli import mp3_plot, train


def test_train_resume_and_plot_from_the_checkpoint(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["--config", "config/experiments/mp3bb_reach.yaml", "--out", str(out),
            "--set", "task.overrides={horizon: 50, control_dt_s: 0.02}", "--set", "trainer.iterations=1",
            "--set", "trainer.samples_per_iteration=8", "--set", "trainer.eval_episodes=2"]
    assert train.main(args) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["iteration"] == 1 and summary["env_steps"] == 8 * 50
    assert {"eval/success_rate", "eval/energy_mean", "eval/jerk_rms", "eval/final_position_error_m"} <= set(summary)
    latest = out / "checkpoints" / "latest.safetensors"
    assert train.main(["--resume", str(latest), "--set", "trainer.iterations=2"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["iteration"] == 2
    png = tmp_path / "traj.png"
    assert mp3_plot.main(["--checkpoint", str(latest), "--out", str(png)]) == 0
    plotted = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert png.stat().st_size > 10_000 and plotted["energy"] > 0 and plotted["jerk_rms_rad_s3"] > 0
