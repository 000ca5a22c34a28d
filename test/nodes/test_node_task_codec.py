"""The typed codecs of task/observation and task/reward follow their schemas' layout lists."""

import dataclasses

import numpy as np
import pytest

from trpl_ros.nodes import convert
from trpl_ros.nodes.contract import endpoint
from trpl_ros.nodes.task_codec import OBSERVATION, REWARD, REWARDS, ArrayCodec, StepReward, TaskObservation


def test_the_packing_order_is_the_schemas():
    obs = TaskObservation(12, np.array([0.1, 0.2, 0.3]), np.array([4.0, 5.0]))
    np.testing.assert_array_equal(OBSERVATION.pack(obs), [12, 3, 0.1, 0.2, 0.3, 4.0, 5.0])
    assert [f["name"] for f in endpoint("task/observation").layout] == ["step", "obs_dim", "observation", "context"]
    last = StepReward(99, -2.5, False, True, True, False, 0.01, 0.2)
    np.testing.assert_array_equal(REWARD.pack(last), [99, -2.5, 0, 1, 1, 0, 0.01, 0.2])
    assert [f["name"] for f in endpoint("task/reward").layout] == [f.name for f in dataclasses.fields(StepReward)]


def test_messages_round_trip_bit_for_bit():
    rng = np.random.default_rng(0)
    obs = TaskObservation(7, rng.normal(size=28), rng.normal(size=4))
    episode, back = OBSERVATION.decode(OBSERVATION.encode(3, obs), "ignored")
    assert episode == 3 and back.step == 7
    assert back.observation.tobytes() == obs.observation.tobytes() and back.context.tobytes() == obs.context.tobytes()
    for reward in (StepReward(4, float(rng.normal()), False, False, False, False),
                   StepReward(59, -1000.0, True, False, False, True, 0.25, 1.5)):
        msg = REWARD.encode(2, reward)
        assert msg.layout.dim[0].label == f"episode:2/step:{reward.step}"
        assert REWARD.decode(msg, "ignored") == (2, reward)
    assert REWARD.decode(REWARD.encode(0, StepReward(3, 0.0, False, True, False, False)), "")[1].ends_episode


def test_malformed_messages_are_rejected_with_what_is_wrong():
    short = convert.make_tagged_array("episode:1/step:5", [5, 10, 0.0, 1.0])
    with pytest.raises(convert.Rejected, match=r"task/observation: observation needs 10 values at 2.*; ignored"):
        OBSERVATION.decode(short, "ignored")
    mislabelled = convert.make_tagged_array("episode:1/step:6", [5, -1.0, 0, 0, 0, 0])
    with pytest.raises(convert.Rejected, match="the label says step 6, the values step 5"):
        REWARD.decode(mislabelled, "ignored")
    with pytest.raises(convert.Rejected, match="task/reward: 1 values after the last field"):
        REWARD.unpack([5, -1.0, 0, 0, 0, 0, 0.1, 0.2, 9.0], "ignored")


def test_a_record_that_disagrees_with_the_schema_is_refused_at_import():
    @dataclasses.dataclass(frozen=True)
    class Swapped:
        step: int
        reward: float
        truncated: bool
        terminated: bool
        success: bool
        diverged: bool
        final_position_error_m: float | None = None
        final_rotation_error_rad: float | None = None

    with pytest.raises(RuntimeError, match="make them the same fields in the same order"):
        ArrayCodec("task/reward", Swapped)


def test_a_reward_batch_round_trips_and_is_task_rewards_values_in_order():
    rewards = [StepReward(k, -0.5 * k, False, False, False, False) for k in range(25, 29)]
    rewards.append(StepReward(29, -3.0, False, True, True, False, 0.02, 0.3))
    msg = REWARDS.encode(6, rewards)
    assert msg.layout.dim[0].label == "episode:6/step:25"
    np.testing.assert_array_equal(msg.data, np.concatenate([REWARD.pack(r) for r in rewards]))
    assert len(msg.data) == 6 * 5 + 2
    assert REWARDS.decode(msg, "ignored") == (6, rewards)
    one = [StepReward(0, 1.0, False, False, False, False)]
    assert REWARDS.decode(REWARDS.encode(1, one), "") == (1, one)


def test_reward_batches_decode_as_record_by_record():
    # The batch codec reads a segment's records as one table; each record must be what
    # REWARD.unpack makes of its slice: types, flags from any non-zero value, the final errors.
    rng = np.random.default_rng(5)
    flags = rng.choice([0.0, 1.0, 2.0, -1.0], size=(25, 4))
    flags[:-1, [0, 1, 3]] = 0.0  # only the last record may end the episode
    data = np.column_stack([np.arange(40, 65), rng.normal(size=25), flags]).ravel()
    for extra in ([], [0.03, 0.4]):
        values = np.concatenate([data, extra])
        _, got = REWARDS.decode(convert.make_tagged_array("episode:2/step:40", values), "ignored")
        want = [REWARD.unpack(values[6 * i:6 * (i + 1) + (len(extra) if i == 24 else 0)], "ignored") for i in range(25)]
        assert got == want
        assert [type(v) for v in dataclasses.astuple(got[-1])][:6] == [int, float, bool, bool, bool, bool]
        assert (got[-1].final_position_error_m, got[-1].final_rotation_error_rad) == ((0.03, 0.4) if extra else (None, None))
        np.testing.assert_array_equal(REWARDS.encode(2, got).data, [float(v) for r in got for v in REWARD.pack(r)])
    with pytest.raises(convert.Rejected, match=r"task/reward: step = 8.5 is not a whole number; ignored"):
        REWARDS.decode(convert.make_tagged_array("episode:1/step:7", [7, 0.5, 0, 0, 0, 0, 8.5, 0.5, 0, 0, 0, 0]),
                       "ignored")


def test_malformed_reward_batches_are_rejected_with_what_is_wrong():
    six = [7, 0.5, 0, 0, 0, 0]
    with pytest.raises(convert.Rejected, match=r"task/rewards: 15 values is not 6 per step \(plus 2 after the "
                                               r"episode's last\); ignored"):
        REWARDS.decode(convert.make_tagged_array("episode:1/step:7", six + [8, 0.5, 0, 0, 0, 0, 1, 2, 3]), "ignored")
    with pytest.raises(convert.Rejected, match=r"record 1 is step 9, expected 8 .*; ignored"):
        REWARDS.decode(convert.make_tagged_array("episode:1/step:7", six + [9, 0.5, 0, 0, 0, 0]), "ignored")
    with pytest.raises(convert.Rejected, match=r"step 7 ends the episode but is not the last record; ignored"):
        REWARDS.decode(convert.make_tagged_array("episode:1/step:7", [7, 0.5, 0, 1, 0, 0] + [8, 0.5, 0, 0, 0, 0]),
                       "ignored")
    with pytest.raises(convert.Rejected, match=r"task/rewards: non-finite"):
        REWARDS.decode(convert.make_tagged_array("episode:1/step:7", [7, np.nan, 0, 0, 0, 0]), "ignored")
    with pytest.raises(ValueError, match="no rewards to send"):
        REWARDS.encode(1, [])
