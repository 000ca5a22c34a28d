"""Ray rollouts on a real two-node cluster: same bytes as the local pool, placement, faults, bad input.

One ``ray.cluster_utils.Cluster`` for the module: a head with {"node_a": 1} and a worker node with
{"node_b": 1}, one CPU each, so the pool's two one-CPU actors land one on each node.
"""

import os
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
import ray
import torch
from ray.cluster_utils import Cluster

from trpl_ros.learning.mp import ProDMP
from trpl_ros.sim import tasks
from trpl_ros.sim import ray_workers
from trpl_ros.sim.rollout import RolloutConfig, RolloutPool

CONFIG = RolloutConfig(task="box_pushing_dense", task_overrides={"horizon": 40}, replan_every=10)
MP = ProDMP(num_dof=7, num_basis=3, tau=0.8, alpha=25.0, dt=0.02)
EPISODES, SEED = 4, 5
STORE_BYTES = 100 * 2**20


def _policy(obs):
    """Deterministic weights that move the arm differently per observation (goal: the observed q)."""
    a = np.random.default_rng(0).normal(scale=0.05, size=(obs.shape[1], MP.num_params))
    w = np.zeros((obs.shape[0], 7, MP.num_basis + 1))
    w[:, :, -1] = obs[:, :7]
    return w.reshape(obs.shape[0], -1) + np.tanh(obs @ a)


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    """The driver plans with torch; its GEMMs round differently with 1 and 2 intra-op threads (the
    last bit of a return, measured on this 2-core machine), so every driver here, the fresh
    process included, plans on one thread as the trainers do (``trainer.torch_threads: 1``),
    whatever the tests before this module left set."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def cluster():
    nodes = Cluster(initialize_head=True, head_node_args={
        "num_cpus": 1, "resources": {"node_a": 1}, "object_store_memory": STORE_BYTES, "include_dashboard": False})
    try:
        nodes.add_node(num_cpus=1, resources={"node_b": 1}, object_store_memory=STORE_BYTES)
        nodes.wait_for_nodes()
        ray.init(address=nodes.address, logging_level="WARNING")
        yield nodes
    finally:
        ray.shutdown()
        nodes.shutdown()


@pytest.fixture(scope="module")
def reference():
    """The batch of the local pool in this process (equal to 1 and 2 workers: test_rollout_pool)."""
    with RolloutPool(CONFIG, num_workers=0) as pool:
        return pool.run(_policy, MP, EPISODES, seed=SEED)


def _node_of(resource: str) -> str:
    return next(n["NodeID"] for n in ray.nodes() if n["Alive"] and resource in n["Resources"])


def _assert_same_bytes(a, b):
    for name in ("contexts", "returns", "success", "energy", "final_position_error_m", "final_rotation_error_rad",
                 "jerk_rms", "lengths", "diverged", "invalid"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.errors == b.errors
    assert len(a.segments) == len(b.segments) == 4
    for sa, sb in zip(a.segments, b.segments):
        for name in ("episodes", "observations", "weights", "returns", "done"):
            assert getattr(sa, name).tobytes() == getattr(sb, name).tobytes(), name


def test_actors_on_both_nodes_give_the_local_pools_bytes(cluster, reference):
    with RolloutPool(CONFIG, num_workers=2, backend="ray") as pool:
        batch = pool.run(_policy, MP, EPISODES, seed=SEED)
        report = pool.ray_workers.describe()
    _assert_same_bytes(batch, reference)
    assert not batch.diverged.any() and np.all(batch.lengths == 40)
    # Contiguous blocks: the actor on one node ran episodes 0, 1, the one on the other node 2, 3.
    assert sorted(r["node_id"] for r in report) == sorted([_node_of("node_a"), _node_of("node_b")])
    assert [r["episodes"] for r in report] == [[0, 1], [2, 3]]


def test_an_actor_killed_mid_batch_is_replaced_and_the_batch_is_unchanged(cluster, reference):
    with RolloutPool(CONFIG, num_workers=2, backend="ray") as pool:
        victim = pool.ray_workers.descriptions[0]["actor_id"]
        calls = []

        def policy(obs):
            calls.append(obs.shape[0])
            if len(calls) == 3:  # after two executed segments: the worker side of episodes 0, 1 is lost
                ray.kill(pool.ray_workers.actors[0], no_restart=True)
                _wait_gone(pool.ray_workers.descriptions[0]["pid"])  # no answer on its channel
            return _policy(obs)

        batch = pool.run(policy, MP, EPISODES, seed=SEED)
        report = pool.ray_workers.describe()
        assert pool.ray_workers.replaced == 1
        assert report[0]["actor_id"] != victim and report[0]["episodes"] == [0, 1]
        _assert_same_bytes(batch, reference)
        # The replacement keeps serving: a second batch on the same pool is still exact.
        _assert_same_bytes(pool.run(_policy, MP, EPISODES, seed=SEED), reference)
        assert pool.ray_workers.replaced == 1


def _wait_gone(pid: int, timeout_s: float = 30.0) -> None:
    """Until the process ``pid`` (an actor on this machine) has exited: ray.kill returns before."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.01)
    raise AssertionError(f"actor process {pid} still alive {timeout_s} s after ray.kill")


def test_actors_that_cannot_reach_the_drivers_socket_use_ray_calls(cluster, reference, monkeypatch, caplog):
    # The actors are told a port nobody listens on (a firewall between the nodes, say): each
    # falls back to Ray actor calls with a warning, and the batch is the same bytes.
    real_server = socket.create_server

    class Deaf:
        def __init__(self, *args, **kwargs):
            self._socket, self._port = real_server(*args, **kwargs), _free_port()

        def getsockname(self):
            return (self._socket.getsockname()[0], self._port)

        def __getattr__(self, name):
            return getattr(self._socket, name)

    monkeypatch.setattr(ray_workers.socket, "create_server", Deaf)
    with RolloutPool(CONFIG, num_workers=2, backend="ray") as pool:
        assert pool.ray_workers.channels == [None, None]
        batch = pool.run(_policy, MP, EPISODES, seed=SEED)
    _assert_same_bytes(batch, reference)
    warnings = [r.getMessage() for r in caplog.records if "using Ray calls" in r.getMessage()]
    assert len(warnings) == 2 and "ConnectionRefusedError" in warnings[0], warnings


def test_a_worker_that_cannot_make_the_task_reports_the_actors_error(cluster, monkeypatch):
    # A task registered only in this process (as a user script would): the actors import trpl_ros
    # afresh and do not know it.
    monkeypatch.setitem(tasks._TASKS, "parent_only_reach", tasks._TASKS["reach_dense"])
    start = time.monotonic()
    with pytest.raises(RuntimeError, match="rollout actor 0 could not start") as error:
        RolloutPool(RolloutConfig(task="parent_only_reach"), num_workers=1, backend="ray")
    assert time.monotonic() - start < 60
    assert "parent_only_reach" in str(error.value) and "ValueError" in str(error.value)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_unreachable_ray_address_fails_fast_naming_it(repo_root, tmp_path):
    address = f"127.0.0.1:{_free_port()}"
    start = time.monotonic()
    done = subprocess.run(
        [sys.executable, "-m", "trpl_ros.cli.train", "--config", "config/experiments/mp3bb_reach.yaml",
         "--set", "task.backend=ray", "--set", f"task.ray_address={address}", "--set", "task.num_workers=1",
         "--out", str(tmp_path)],
        cwd=repo_root, capture_output=True, text=True, timeout=60)
    assert time.monotonic() - start < 30
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and address in lines[0] and "ray start --head" in lines[0], done.stderr


def test_task_backend_is_checked_and_ray_stays_unimported_for_the_local_one(repo_root):
    from trpl_ros.learning.config import ConfigError
    from trpl_ros.learning.mp3_config import load_mp3_config

    path = repo_root / "config/experiments/mp3_box_pushing_dense.yaml"
    with pytest.raises(ConfigError, match="task.backend: expected local | ray, got 'rai'"):
        load_mp3_config(path, ["task.backend=rai"])
    with pytest.raises(ConfigError, match="task.ray_address: only used with task.backend: ray"):
        load_mp3_config(path, ["task.ray_address=10.0.0.1:6379"])
    # The local path (config, wiring, a local pool's batch) never imports ray.
    code = ("import sys; from trpl_ros.learning.mp3_config import load_mp3_config; "
            "from trpl_ros.sim.mp3_wiring import make_rollouts; "
            f"cfg = load_mp3_config({str(path)!r}, ['task.num_workers=0', 'task.overrides={{horizon: 2}}']); "
            "pool = make_rollouts(cfg); assert pool.ray_workers is None; pool.close(); "
            "assert 'ray' not in sys.modules, 'ray imported'")
    done = subprocess.run([sys.executable, "-c", code], cwd=repo_root, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr


def test_without_an_address_the_pool_starts_and_stops_a_ray_of_its_own(cluster, repo_root, reference, tmp_path):
    # In a fresh process while the module's cluster runs: the pool must not join that cluster
    # (a bare ray.init() would), runs its actors at the driver's own niceness (worker_niceness
    # 0 adds nothing; Ray's default adds 15), and leaves no Ray behind.
    out = tmp_path / "returns.npy"
    code = ("import os, numpy as np, ray, sys, torch; torch.set_num_threads(1); sys.path.insert(0, 'test/sim'); "
            "import test_rollout_ray as t; "
            "from trpl_ros.sim.rollout import RolloutPool; "
            "pool = RolloutPool(t.CONFIG, num_workers=1, backend='ray'); nodes = len(ray.nodes()); "
            "nice = os.getpriority(os.PRIO_PROCESS, pool.ray_workers.describe()[0]['pid']); "
            "batch = pool.run(t._policy, t.MP, t.EPISODES, seed=t.SEED); pool.close(); "
            f"np.save({str(out)!r}, batch.returns); "
            "own = os.getpriority(os.PRIO_PROCESS, 0); "
            "assert (nodes, nice, ray.is_initialized()) == (1, own, False), (nodes, nice, own, ray.is_initialized())")
    done = subprocess.run([sys.executable, "-c", code], cwd=repo_root, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert np.load(out).tobytes() == reference.returns.tobytes()


def test_a_channel_needs_the_key_on_both_ends_and_a_silent_peer_times_out():
    import threading
    from multiprocessing.connection import Connection

    def pair():
        a, b = socket.socketpair()
        return Connection(a.detach()), Connection(b.detach())

    key = b"k" * 32
    for actor_key, expected in ((key, 3), (b"x" * 32, None)):
        driver, actor = pair()
        got = {}

        def actor_side():
            try:
                got["actor"] = ray_workers._handshake(actor, actor_key, b"actor", 5.0, worker=3)
            except ConnectionError as error:
                got["actor"] = error

        thread = threading.Thread(target=actor_side)
        thread.start()
        try:
            got["driver"] = ray_workers._handshake(driver, key, b"driver", 5.0)
        except ConnectionError as error:
            got["driver"] = error
        thread.join()
        if expected is None:  # each end refuses the other
            assert isinstance(got["driver"], ConnectionError) and isinstance(got["actor"], ConnectionError), got
        else:
            assert got["driver"] == expected and got["actor"] == -1, got
    driver, _silent = pair()
    start = time.monotonic()
    with pytest.raises(ConnectionError, match="no challenge"):
        ray_workers._handshake(driver, key, b"driver", 0.2)
    assert time.monotonic() - start < 2


def test_a_peer_that_sends_part_of_a_handshake_message_times_out_or_is_refused():
    # poll() says readable at the first byte; recv_bytes would then wait for the rest without
    # end, and one such stray connection to the driver's port would stop the pool's start.
    import struct
    import threading
    from multiprocessing.connection import Connection

    cases = {
        "half a length": b"\x00\x00",
        "a length, part of the nonce": struct.pack("!i", 32) + b"n" * 5,
        "too long": struct.pack("!i", 65) + b"n" * 65,
        "negative length": struct.pack("!i", -7),
        "huge length": struct.pack("!i", -1) + struct.pack("!Q", 2**40),
    }
    for case, sent in cases.items():
        a, b = socket.socketpair()
        driver, peer = Connection(a.detach()), b
        peer.sendall(sent)
        got = {}

        def driver_side():
            try:
                got["driver"] = ray_workers._handshake(driver, b"k" * 32, b"driver", 0.3)
            except (OSError, EOFError) as error:
                got["driver"] = error

        start = time.monotonic()
        thread = threading.Thread(target=driver_side, daemon=True)
        thread.start()
        thread.join(10)
        assert not thread.is_alive(), f"{case}: handshake still blocked after 10 s"
        assert isinstance(got["driver"], ConnectionError), (case, got)
        assert time.monotonic() - start < 5, case
        driver.close()
        peer.close()


def _channel_pair(monkeypatch, send_timeout_s: float):
    """A driver and an actor end over loopback, made as the pool makes them, with small socket
    buffers so that a few MB fill them."""
    from multiprocessing.connection import Connection

    monkeypatch.setattr(ray_workers, "SEND_TIMEOUT_S", send_timeout_s)
    server = socket.create_server(("127.0.0.1", 0))
    key, got = b"k" * 32, {}

    def actor_side():
        got["actor"] = ray_workers._connect(server.getsockname(), key, 0, 5.0)

    import threading
    thread = threading.Thread(target=actor_side, daemon=True)
    thread.start()
    sock, _ = server.accept()
    sock.setblocking(True)
    driver = Connection(sock.detach())
    ray_workers._handshake(driver, key, b"driver", 5.0)
    ray_workers._tune(driver, ray_workers.SEND_TIMEOUT_S)
    thread.join(10)
    server.close()
    for end, option in ((driver, socket.SO_RCVBUF), (got["actor"], socket.SO_SNDBUF),
                        (driver, socket.SO_SNDBUF), (got["actor"], socket.SO_RCVBUF)):
        with socket.socket(fileno=os.dup(end.fileno())) as s:
            s.setsockopt(socket.SOL_SOCKET, option, 64 * 1024)
    return driver, got["actor"]


def test_an_answer_waits_whole_for_a_driver_busy_past_the_send_timeout(monkeypatch):
    # The driver reads answers in request order: an actor's answer may wait as long as an earlier
    # actor (or its replacement's replay) takes. A send timeout on the actor's end gave up such
    # an answer halfway and sent an error after it: the driver then waited without end for the
    # rest of the first message.
    import threading

    from trpl_ros.sim.rollout_worker import answer_requests

    driver, actor = _channel_pair(monkeypatch, 0.5)
    answered = threading.Event()

    class Worker:
        def big(self):
            answered.set()
            return b"x" * (8 << 20)

    serving = threading.Thread(target=answer_requests, args=(actor, Worker()), daemon=True)
    serving.start()
    driver.send(("big", ()))
    assert answered.wait(30)
    time.sleep(4 * ray_workers.SEND_TIMEOUT_S)  # the stimulus: the driver busy elsewhere meanwhile
    got = {}
    reader = threading.Thread(target=lambda: got.update(answer=driver.recv()), daemon=True)
    reader.start()
    reader.join(30)
    assert not reader.is_alive(), "the driver's receive is still blocked: half an answer on the channel"
    status, value = got["answer"]
    assert status == "ok" and value == b"x" * (8 << 20)
    driver.send(None)
    serving.join(10)
    assert not serving.is_alive()
    driver.close()


def test_a_request_send_that_times_out_counts_the_actor_as_gone(monkeypatch):
    # An actor that stopped reading (a lost node): the driver's send gives up after
    # SEND_TIMEOUT_S, possibly with part of the request out, and the channel is unusable.
    driver, actor = _channel_pair(monkeypatch, 0.5)
    workers = object.__new__(ray_workers.RayWorkers)
    workers.channels, workers._serving = [driver], [None]
    start = time.monotonic()
    sent = workers._send(0, "run_segment", (b"x" * (8 << 20),))
    with pytest.raises(ray_workers._ActorGone):
        workers._receive(0, sent)
    assert time.monotonic() - start < 20
    actor.close()


def test_a_network_error_from_accept_does_not_stop_the_pools_start(cluster, monkeypatch):
    # Linux accept(2) hands back a pending network error of a peer's connection (EPROTO,
    # EHOSTUNREACH, ...) as its own; the pool skips that peer and its actors still connect.
    import errno

    real_server = socket.create_server

    class Flaky:
        def __init__(self, *args, **kwargs):
            self._socket, self.failed = real_server(*args, **kwargs), 0

        def accept(self):
            if not self.failed:
                self.failed += 1
                raise OSError(errno.EPROTO, "Protocol error")
            return self._socket.accept()

        def __getattr__(self, name):
            return getattr(self._socket, name)

    monkeypatch.setattr(ray_workers.socket, "create_server", Flaky)
    with RolloutPool(CONFIG, num_workers=2, backend="ray") as pool:
        assert pool.ray_workers._listener.failed == 1
        assert all(channel is not None for channel in pool.ray_workers.channels)
