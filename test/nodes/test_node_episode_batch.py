"""The learner's topic-mode bookkeeping (no ROS): sequence ledger and the batch layout.

The batch test is the learner's half of the central equality: episodes of an in-process
rollout, cut into per-episode records as planner_node publishes them, encoded, decoded and
re-assembled, give exactly (torch.equal) the ``OnPolicyBatch`` the trainer builds from the
rollout itself.
"""

import numpy as np
import pytest
import torch

from trpl_ros.sim.mp3_wiring import rollout_config
from trpl_ros.learning.algorithms.mp3 import mp3_batch
from trpl_ros.learning.mp3_config import load_mp3_config
from trpl_ros.learning.trainers.mp3 import MP3Trainer
from trpl_ros.nodes.episode_batch import Episode, EpisodeLedger, assemble, check_layout
from trpl_ros.nodes.episode_record import decode_episode, encode_episode
from trpl_ros.sim.rollout import RolloutPool

pytestmark = pytest.mark.timeout(60)


def meta(seq, version=0, source="/env0", **extra):
    return {"source": source, "sequence": seq, "policy_version": version, **extra}


def test_ledger_accepts_each_sequence_once_and_counts_gaps_stale_and_duplicates():
    ledger = EpisodeLedger()
    verdicts = [ledger.admit(meta(0), 0)[0], ledger.admit(meta(1), 0)[0], ledger.admit(meta(1), 0)[0],
                ledger.admit(meta(4), 0)[0], ledger.admit(meta(5, version=0), 1)[0],
                ledger.admit(meta(6, version=2), 1)[0], ledger.admit(meta(7, deterministic=True), 0)[0],
                ledger.admit(meta(8), 0, problem="bad shapes")[0], ledger.admit({"source": "/env0"}, 0)[0]]
    assert verdicts == ["accepted", "accepted", "duplicate", "accepted", "stale", "ahead", "evaluation",
                        "rejected", "rejected"]
    assert ledger.counts == {"accepted": 3, "off_policy": 0, "stale": 1, "ahead": 1, "evaluation": 1,
                             "duplicate": 1, "lost": 2, "before_start": 0, "rejected": 2}
    assert ledger.last_sequences() == {"/env0": 8}
    # Every heard sequence 0..8 is in exactly one bucket, or lost (2, 3); the duplicate is extra.
    c = ledger.counts
    assert c["accepted"] + c["stale"] + c["ahead"] + c["evaluation"] + (c["rejected"] - 1) + c["lost"] == 9


def test_an_off_policy_ledger_accepts_every_version_and_counts_the_others():
    ledger = EpisodeLedger()
    verdicts = [ledger.admit(meta(0, version=3), 3, off_policy=True)[0],
                ledger.admit(meta(1, version=0), 3, off_policy=True)[0],
                ledger.admit(meta(2, version=5), 3, off_policy=True)[0],
                ledger.admit(meta(3, version=3, deterministic=True), 3, off_policy=True)[0],
                ledger.admit(meta(3, version=1), 3, off_policy=True)[0]]
    assert verdicts == ["accepted", "accepted", "accepted", "evaluation", "duplicate"]
    c = ledger.counts
    assert (c["accepted"], c["off_policy"], c["stale"], c["ahead"], c["evaluation"], c["duplicate"]) == (3, 2, 0, 0, 1, 1)


def test_a_source_first_heard_late_counts_before_start_not_lost():
    ledger = EpisodeLedger()
    assert ledger.admit(meta(3, source="/env1"), 0) [0] == "accepted"
    assert ledger.admit(meta(0, source="/env0"), 0)[0] == "accepted"
    assert ledger.counts["before_start"] == 3 and ledger.counts["lost"] == 0
    assert ledger.accepted_by_source == {"/env0": 1, "/env1": 1}


def test_records_reassembled_give_the_in_process_batch_exactly(repo_root, tmp_path):
    cfg = load_mp3_config(repo_root / "config/experiments/mp3_box_pushing_dense.yaml", [
        "task.num_workers=0", "task.overrides={horizon: 24}", "task.replan_every=10", "trainer.tensorboard=false",
        "trainer.progress_bar=false", f"trainer.out_dir={tmp_path}", "seed=2", "trainer.samples_per_iteration=9"])
    trainer = MP3Trainer(cfg, lambda c: RolloutPool(rollout_config(c), num_workers=0), default_callbacks=False)
    sampler = trainer.sampler()
    rollout = trainer.rollouts.run(sampler, trainer.mp, 3, 11)
    assert [s.step_index for s in rollout.segments] == [0, 10, 20]  # 10 + 10 + 4 steps

    episodes = []
    for e in range(3):
        slots = [(s, int(np.flatnonzero(seg.episodes == e)[0])) for s, seg in enumerate(rollout.segments)
                 if e in seg.episodes]
        records = [{k: v[row:row + 1] for k, v in sampler.records[s].items()} for s, row in slots]
        data = encode_episode(records, [rollout.segments[s].step_index for s, _ in slots],
                              [rollout.segments[s].returns[row] for s, row in slots],
                              {"source": "/", "sequence": e, "policy_version": 0, "episode_return": 0.0,
                               "steps": 24, "success": False})
        tensors, m = decode_episode(data)
        assert check_layout(tensors, trainer.policy.obs_dim, trainer.policy.act_dim, [0, 10, 20]) == ""
        episodes.append(Episode("/", e, tensors, m))
    rebuilt = trainer.sampler()
    slots = assemble(episodes, rebuilt)
    for got, ref in zip(slots, rollout.segments):
        np.testing.assert_array_equal(got.episodes, ref.episodes)
        np.testing.assert_array_equal(got.returns, ref.returns)
        np.testing.assert_array_equal(got.done, ref.done)
    a = cfg.algorithm
    want = mp3_batch(sampler, rollout.segments, 3, trainer.value, a.gamma, a.gae_lambda)
    got = mp3_batch(rebuilt, slots, 3, trainer.value, a.gamma, a.gae_lambda)
    for name in ("obs", "actions", "log_probs", "advantages", "returns", "old_mean", "old_cov", "values"):
        assert torch.equal(getattr(got, name), getattr(want, name)), name

    # The learner node drives its trainer: the update from the received episodes is the
    # in-process update of the same rollout, parameter for parameter.
    twin = MP3Trainer(cfg, lambda c: RolloutPool(rollout_config(c), num_workers=0), default_callbacks=False)
    twin.generator.set_state(trainer.generator.get_state())
    want_metrics = trainer.learn(sampler, rollout.segments, 3)
    got_metrics = twin.learn_from_episodes(rebuilt, slots, 3)
    assert twin.iteration == trainer.iteration == 1
    assert np.array_equal(list(got_metrics.values()), list(want_metrics.values()), equal_nan=True)
    for (name, mine), theirs in zip(twin.policy.state_dict().items(), trainer.policy.state_dict().values()):
        assert torch.equal(mine, theirs), name
    for (name, mine), theirs in zip(twin.value.state_dict().items(), trainer.value.state_dict().values()):
        assert torch.equal(mine, theirs), name
    trainer.close()
    twin.close()


def test_layout_check_names_the_mismatch():
    t = {"segment_returns": torch.zeros(2), "segment_steps": torch.tensor([0, 5]), "obs": torch.zeros(2, 4),
         "actions": torch.zeros(2, 3), "mean": torch.zeros(2, 3), "cov": torch.ones(2, 3), "log_probs": torch.zeros(2)}
    assert check_layout(t, 4, 3, [0, 5, 10]) == ""
    assert "grid" in check_layout(t, 4, 3, [0, 10])
    assert "expected [S, 5]" in check_layout(t, 5, 3, [0, 5])
    assert "at most 1" in check_layout(t, 4, 3, [0])
    assert "expected torch.float32" in check_layout({**t, "obs": torch.zeros(2, 4, dtype=torch.float64)}, 4, 3, [0, 5])
    assert "expected torch.float32" in check_layout({**t, "obs": torch.zeros(2, 4, dtype=torch.int64)}, 4, 3, [0, 5])
    assert "positive definite" in check_layout({**t, "cov": -torch.ones(2, 3)}, 4, 3, [0, 5])
    assert "positive definite" in check_layout({**t, "cov": torch.zeros(2, 3, 3)}, 4, 3, [0, 5])


def _record(meta, scalar=False):
    import json

    from safetensors.torch import save

    keys = ("obs", "actions", "mean", "cov", "log_probs", "segment_returns", "segment_steps")
    return save({k: torch.tensor(1.0) if scalar else torch.ones(1, 3) for k in keys},
                metadata={"trpl_episode": json.dumps(meta)})


GOOD_META = {"source": "/env0", "sequence": 0, "policy_version": 0, "episode_return": 1.5, "steps": 20,
             "success": False}


@pytest.mark.parametrize("bad", [
    5, [1, 2], "source sequence policy_version episode_return steps success",
    {**GOOD_META, "steps": "x"}, {**GOOD_META, "episode_return": "1.0"}, {**GOOD_META, "sequence": 1e400},
    {**GOOD_META, "sequence": -1}, {**GOOD_META, "sequence": True}, {**GOOD_META, "policy_version": 0.5},
    {**GOOD_META, "source": 7}, {**GOOD_META, "success": "yes"}, {**GOOD_META, "final_position_error_m": "0"},
    {**GOOD_META, "episode_return": float("nan")}])
def test_records_with_malformed_metadata_are_refused_as_record_errors(bad):
    """Each of these once escaped the learner's callback (TypeError, OverflowError, ...) or was
    accepted and crashed the update (found by the fuzz test); now one RecordError line each."""
    from trpl_ros.nodes.episode_record import RecordError

    assert decode_episode(_record(GOOD_META))[1] == GOOD_META
    with pytest.raises(RecordError):
        decode_episode(_record(bad))


def test_a_record_of_scalars_is_refused():
    from trpl_ros.nodes.episode_record import RecordError

    with pytest.raises(RecordError, match="scalars"):
        decode_episode(_record(GOOD_META, scalar=True))
