"""Vlearn in MP weight space (trpl_ros.learning.trainers.mp3_vlearn): segment transitions from real
rollouts, learning on reach within a CI budget, determinism and exact resume."""

from pathlib import Path

import numpy as np
import pytest
import torch

from trpl_ros.sim.mp3_wiring import make_rollouts
from trpl_ros.learning.config import ConfigError
from trpl_ros.learning.mp3_skill import load_skill
from trpl_ros.learning.trainers.mp3_vlearn import MP3VlearnTrainer, load_mp3_vlearn_config, segment_transitions

pytestmark = pytest.mark.timeout(120)

ROOT = Path(__file__).resolve().parents[2]
REACH = ROOT / "config/experiments/mp3bb_vlearn_reach.yaml"
BOX = ROOT / "config/experiments/mp3_vlearn_box_pushing_dense.yaml"
QUIET = ["trainer.tensorboard=false", "trainer.progress_bar=false", "trainer.eval_every=0"]


def trainer(path, tmp_path, *extra, callbacks=False):
    cfg = load_mp3_vlearn_config(path, QUIET + [f"trainer.out_dir={tmp_path}", *extra])
    return MP3VlearnTrainer(cfg, make_rollouts, default_callbacks=callbacks)


def test_segment_transitions_chain_each_episode_through_its_segments(tmp_path):
    # 24 steps replanned every 10: slots at 0, 10, 20; a pushed box can end an episode early.
    t = trainer(BOX, tmp_path, "task.num_workers=0", "task.overrides={horizon: 24}", "task.replan_every=10",
                "trainer.samples_per_iteration=15", "policy.hidden=[16]", "value.hidden=[16]")
    sampler = t.sampler()
    rollout = t.rollouts.run(sampler, t.mp, 5, 7)
    batch = segment_transitions(sampler.records, rollout.segments)
    rows = sum(len(s.episodes) for s in rollout.segments)
    assert len(batch) == rows
    offset = 0
    for s, slot in enumerate(rollout.segments):
        n = len(slot.episodes)
        part = slice(offset, offset + n)
        assert torch.equal(batch.obs[part], sampler.records[s]["obs"])
        assert torch.equal(batch.actions[part], sampler.records[s]["actions"])
        assert torch.equal(batch.log_probs[part], sampler.records[s]["log_probs"])
        assert torch.equal(batch.rewards[part], torch.as_tensor(slot.returns, dtype=torch.float32))
        assert batch.dones[part].tolist() == list(slot.done)
        for i, e in enumerate(slot.episodes):
            if slot.done[i]:
                assert torch.equal(batch.next_obs[offset + i], batch.obs[offset + i])
            else:  # the same episode's observation at the next replanning instant (phase k/T included)
                j = list(rollout.segments[s + 1].episodes).index(e)
                assert torch.equal(batch.next_obs[offset + i], sampler.records[s + 1]["obs"][j])
                assert float(batch.next_obs[offset + i, -1]) == pytest.approx(10 * (s + 1) / 24)
        offset += n
    assert int(batch.dones.sum()) == 5  # one terminal transition per episode
    t.close()


def test_segment_transitions_reject_an_episode_that_vanishes(tmp_path):
    class Slot:
        def __init__(self, episodes, done):
            self.episodes, self.done, self.returns = np.array(episodes), np.array(done), np.zeros(len(episodes))

    rec = lambda n: {"obs": torch.zeros(n, 3), "actions": torch.zeros(n, 2), "log_probs": torch.zeros(n)}  # noqa: E731
    with pytest.raises(ValueError, match="episodes \\[1\\] are not done at slot 0"):
        segment_transitions([rec(2), rec(1)], [Slot([0, 1], [False, False]), Slot([0], [True])])
    with pytest.raises(ValueError, match="one record per slot"):
        segment_transitions([rec(2)], [])


def test_segment_transitions_skip_an_episode_that_ended_early():
    # Episodes 0, 1, 2 plan at slot 0; episode 1 ends there (e.g. success), so slot 1 has rows
    # for episodes 0 and 2 only: episode 2's next observation is slot 1's row 1, not row 2.
    class Slot:
        def __init__(self, episodes, done, returns):
            self.episodes, self.done, self.returns = np.array(episodes), np.array(done), np.array(returns)

    obs0, obs1 = torch.tensor([[0.0], [1.0], [2.0]]), torch.tensor([[10.0], [12.0]])
    records = [{"obs": obs0, "actions": torch.zeros(3, 2), "log_probs": torch.tensor([-1.0, -2.0, -3.0])},
               {"obs": obs1, "actions": torch.ones(2, 2), "log_probs": torch.tensor([-4.0, -5.0])}]
    batch = segment_transitions(records, [Slot([0, 1, 2], [False, True, False], [1.0, 2.0, 3.0]),
                                          Slot([0, 2], [True, True], [4.0, 5.0])])
    assert batch.next_obs[:, 0].tolist() == [10.0, 1.0, 12.0, 10.0, 12.0]
    assert batch.dones.tolist() == [False, True, False, True, True]
    assert batch.rewards.tolist() == [1.0, 2.0, 3.0, 4.0, 5.0]
    assert batch.log_probs.tolist() == [-1.0, -2.0, -3.0, -4.0, -5.0]


def test_config_rejects_squashing_unbounded_weights():
    with pytest.raises(ConfigError, match="algorithm.squash"):
        load_mp3_vlearn_config(REACH, ["algorithm.squash=true"])


def test_reach_improves_within_a_ci_budget(tmp_path):
    t = trainer(REACH, tmp_path)
    untrained = t.evaluate()
    for _ in range(20):
        metrics = t.train_iteration()
    trained = t.evaluate()
    t.close()
    # The untrained mean weights hold the start pose: its error is the start-goal distance
    # (goals 15-30 cm away). 20 iterations (1,280 episodes) must cut it by a third at least
    # (measured, seed 0: 0.224 m -> 0.083 m).
    assert untrained["eval/final_position_error_m"] > 0.1
    assert trained["eval/final_position_error_m"] < (2 / 3) * untrained["eval/final_position_error_m"], (untrained, trained)
    assert metrics["buffer/size"] == 640.0  # the config's buffer: the last 10 iterations
    assert np.isfinite(metrics["losses/critic"]) and np.isfinite(metrics["losses/policy"])


def test_runs_are_deterministic_and_resume_exactly(tmp_path):
    extra = ["trainer.samples_per_iteration=16", "algorithm.updates_per_epoch=10", "trainer.checkpoint_every=1"]
    a = trainer(REACH, tmp_path / "a", *extra)
    for _ in range(3):
        a.train_iteration()
    first = trainer(REACH, tmp_path / "b", *extra, "trainer.iterations=2", callbacks=True)
    first.train()
    logged = first.evaluate(episodes=4)
    first.close()
    path = tmp_path / "b/checkpoints/latest.safetensors"
    # `evaluate --checkpoint` reads the run as an MP3 skill and reproduces its own evaluation.
    from trpl_ros.cli.evaluate import evaluate_checkpoint
    report = evaluate_checkpoint(path, episodes=4)
    assert report["kind"] == "mp3" and report["iteration"] == 2
    assert report["eval/return_mean"] == logged["eval/return_mean"]
    resumed = MP3VlearnTrainer.from_checkpoint(path, make_rollouts, default_callbacks=False)
    assert resumed.iteration == 2 and len(resumed.buffer) == 32
    resumed.train_iteration()
    ta, tb = a.state_tensors()[0], resumed.state_tensors()[0]
    assert ta.keys() == tb.keys()
    for key in ta.keys() - {"rng/torch"}:  # the global torch RNG is shared by both in this process
        assert torch.equal(ta[key], tb[key]), key
    small = trainer(REACH, tmp_path / "c", *extra, "trainer.save_buffer=false")
    small.train_iteration()
    assert "buffer/obs" not in small.state_tensors()[0] and "buffer/obs" in ta
    small.close()
    # The checkpoint is also a planner skill, LayerNorm included.
    skill = load_skill(str(path))
    assert isinstance(skill.policy.trunk[1], torch.nn.LayerNorm) and skill.meta["policy"]["layer_norm"]
    a.close()
    resumed.close()
