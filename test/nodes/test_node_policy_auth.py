"""Issue 20 item 5, who may drive the arm: DDS-Security is not in the PyPI wheels (the capability
check says so, with Fast DDS's error), so ``learner/policy`` payloads are HMAC-signed; a planner
with the stack's key installs only what that key signed."""

import json
import os
import subprocess
import sys
import textwrap

import pytest

from nodes_stack import make_checkpoint, node_cmd, wait_ready
from trpl_ros.learning.checkpoint import read_meta
from trpl_ros.learning.mp3_skill import load_skill, skill_bytes
from trpl_ros.nodes import policy_auth
from trpl_ros.nodes.planner_node import payload_version

# One process that publishes one payload on learner/policy (the contract's QoS) and exits once a
# reader acknowledged it: "a separate participant on the domain".
PUBLISHER = textwrap.dedent("""
    import sys, time
    import rclpy
    from rclpy.duration import Duration
    from std_msgs.msg import UInt8MultiArray
    from trpl_ros.nodes import common
    rclpy.init()
    node = rclpy.create_node("intruder")
    pub = common.publisher(node, "learner/policy", "/learner/policy")
    deadline = time.monotonic() + 20.0
    while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    pub.publish(UInt8MultiArray(data=open(sys.argv[1], "rb").read()))
    ok = pub.wait_for_all_acked(Duration(seconds=10))
    print("published, acked:", ok, flush=True)
    node.destroy_node()
    rclpy.shutdown()
    sys.exit(0 if ok else 1)
""")


def _payload(checkpoint, iteration: int) -> bytes:
    skill = load_skill(str(checkpoint))
    return skill_bytes(skill.policy, {**read_meta(checkpoint), "iteration": iteration})


def _publish(ros_env, repo_root, path) -> None:
    out = subprocess.run([sys.executable, "-c", PUBLISHER, str(path)], env=ros_env, cwd=repo_root,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr


# ----------------------------------------------------------------------------- no ROS needed

def test_signature_round_trip_and_refusals(tmp_path):
    key = policy_auth.load_key(str(policy_auth.write_random_key(tmp_path)))
    payload = b"\x08\x00\x00\x00\x00\x00\x00\x00{}      " + bytes(range(256))
    signed = policy_auth.sign(payload, key)
    assert len(signed) == len(payload) + policy_auth.TRAILER_LEN
    assert policy_auth.verify(signed, key) == (payload, None)
    assert policy_auth.verify(payload, key) == (payload, policy_auth.UNSIGNED)
    other = policy_auth.sign(payload, b"k" * 32)
    assert policy_auth.verify(other, key) == (payload, policy_auth.BAD_SIGNATURE)
    tampered = bytearray(signed)
    tampered[20] ^= 1
    assert policy_auth.verify(bytes(tampered), key)[1] == policy_auth.BAD_SIGNATURE
    # No key: as before signing, everything passes and a trailer is stripped.
    assert policy_auth.verify(signed, None) == (payload, None)
    assert policy_auth.sign(payload, None) == payload


def test_key_file_errors_name_the_file_never_the_key(tmp_path, monkeypatch):
    monkeypatch.delenv(policy_auth.ENV, raising=False)
    assert policy_auth.load_key("") is None
    short = tmp_path / "short.key"
    short.write_text("tooshort")
    with pytest.raises(ValueError, match="short.key: key shorter") as err:
        policy_auth.load_key(str(short))
    assert "tooshort" not in str(err.value)
    with pytest.raises(ValueError, match="missing.key"):
        policy_auth.load_key(str(tmp_path / "missing.key"))
    good = policy_auth.write_random_key(tmp_path)
    assert oct(good.stat().st_mode & 0o777) == "0o600"
    monkeypatch.setenv(policy_auth.ENV, str(good))
    assert policy_auth.load_key("") == good.read_bytes()
    assert policy_auth.ensure_key_env() == (good, False)


def test_ensure_key_env_makes_a_private_random_key(monkeypatch):
    monkeypatch.setenv(policy_auth.ENV, "")  # unset for ensure_key_env; restored at teardown
    path, created = policy_auth.ensure_key_env()
    assert created and os.environ[policy_auth.ENV] == str(path)
    assert len(policy_auth.load_key()) == 64 and oct(path.stat().st_mode & 0o777) == "0o600"


def test_signed_payload_of_a_real_skill_loads_after_verify(tmp_path, repo_root):
    ckpt = tmp_path / "ckpt.safetensors"
    make_checkpoint(ckpt, repo_root)
    payload = _payload(ckpt, 4)
    key = b"s" * 32
    data, refused = policy_auth.verify(policy_auth.sign(payload, key), key)
    assert refused is None and payload_version(data) == 4 and load_skill(data).meta["horizon"] == 60
    assert load_skill(str(ckpt)).meta["horizon"] == 60  # checkpoints on disk: plain safetensors


# ----------------------------------------------------------------------------- with ROS

@pytest.mark.ros
@pytest.mark.timeout(90)
def test_dds_security_check_reports_that_the_wheels_lack_it(ros_env):
    ok, text = policy_auth.dds_security_check()
    if ok:
        pytest.fail("DDS-Security works with these wheels now: use SROS2 enclaves instead of signed payloads\n" + text)
    assert "doesn't have the security libraries" in text, text
    assert "-DSECURITY=ON" in text, text


@pytest.mark.ros
@pytest.mark.timeout(150)
def test_planner_with_a_key_refuses_unsigned_and_wrongly_signed_policies(spawn, python, tmp_path, repo_root, ros_env):
    ckpt = tmp_path / "ckpt.safetensors"
    make_checkpoint(ckpt, repo_root)
    key_file = policy_auth.write_random_key(tmp_path)
    key = policy_auth.load_key(str(key_file))
    files = {}
    for name, version, data in (("unsigned", 5, lambda p: p),
                                ("wrong", 6, lambda p: policy_auth.sign(p, b"not the stack's key!")),
                                ("signed", 7, lambda p: policy_auth.sign(p, key)),
                                ("older", 4, lambda p: policy_auth.sign(p, key))):
        files[name] = tmp_path / f"{name}.bin"
        files[name].write_bytes(data(_payload(ckpt, version)))

    # No sim or controller: the planner only waits for a policy.
    planner = spawn("planner", *node_cmd(python, "planner_node", episodes=1), env={policy_auth.ENV: str(key_file)})
    wait_ready(planner, timeout_s=60.0)

    _publish(ros_env, repo_root, files["unsigned"])
    assert planner.wait_for_log("learner/policy: no signature; policy refused", 15.0), planner.log()
    _publish(ros_env, repo_root, files["wrong"])
    assert planner.wait_for_log("signature does not match the stack's key; policy refused", 15.0), planner.log()
    _publish(ros_env, repo_root, files["signed"])
    assert planner.wait_for_log("policy version 7 loaded from learner/policy", 30.0), planner.log()
    # Correctly signed but older than the one installed: versions only go up at the planner.
    _publish(ros_env, repo_root, files["older"])
    assert planner.wait_for_log("learner/policy: version 4 is older than version 7 held; policy refused", 15.0), \
        planner.log()

    assert planner.stop() is not None
    log = planner.log_path.read_text(errors="replace")
    assert "policy version 5" not in log and "policy version 6" not in log and "policy version 4" not in log, log
    assert log.count("policy refused") == 3, log
    counts = json.loads(log.split("planner_node policy counts: ", 1)[1].splitlines()[0])
    assert counts == {"accepted": 1, "older": 1, "unsigned": 1, "bad_signature": 1, "invalid": 0}, log
    assert key.decode() not in log and str(key_file) not in log, "the key or its path was logged"


def test_demo_children_keep_the_key_out_of_this_process(tmp_path, monkeypatch):
    """The demo's helpers also run inside test processes (goal_switch_eval): the per-run key must
    reach the children only, never this process's environment, or every node a later test starts
    would sign its policies (a full-suite run failed that way)."""
    from trpl_ros.cli.demo_nodes import Children

    monkeypatch.delenv(policy_auth.ENV, raising=False)
    children = Children(tmp_path / "logs")
    assert policy_auth.ENV not in os.environ
    assert policy_auth.load_key(str(children.key_path))  # a usable key for the children


@pytest.mark.parametrize("edit", [
    {"iteration": "7"}, {"iteration": [7]}, {"iteration": 2.5},
    {"skill": "task"}, {"skill_task": "no_such_task"}, {"skill_task_overrides": {"no_such_key": 1}},
    {"skill_horizon": "20"}, {"skill_replan_every": 0}])
def test_a_loadable_but_unusable_policy_is_refused_before_install(tmp_path, repo_root, edit):
    """Payloads that pass load_skill (sealed, right format) but name an unknown task, carry a
    non-integer iteration or cannot plan: prepare_policy raises one of POLICY_ERRORS, which
    on_policy counts as invalid. Before, payload_version and the task lookup ran outside the
    planner's try and such a payload (with a valid signature) stopped the node."""
    from trpl_ros.nodes.contract import joint_names
    from trpl_ros.nodes.planner_node import POLICY_ERRORS, prepare_policy

    ckpt = tmp_path / "policy.safetensors"
    make_checkpoint(ckpt, repo_root, "box_pushing_dense", 40, samples_per_iteration=2)
    meta = json.loads(json.dumps(read_meta(ckpt)))
    _, _, version = prepare_policy(_payload(ckpt, 3), joint_names())
    assert version == 3
    for key, value in edit.items():
        if key.startswith("skill_"):
            meta["skill"][key[len("skill_"):]] = value
        else:
            meta[key] = value
    skill = load_skill(str(ckpt))
    with pytest.raises(POLICY_ERRORS):
        prepare_policy(skill_bytes(skill.policy, meta), joint_names())
