"""Rollout workers as Ray actors: ``RolloutPool(..., backend="ray")`` on one machine or a cluster.

Each actor is an ``EpisodeWorker`` (the same physics side as the forkserver pool) that Ray
places on some node of the cluster; the parent keeps planning as with local workers and sends
each actor the same ``(method, args)`` requests it would send down a pipe. This module is only
imported for the Ray backend, so nothing else pays for importing Ray.

Faults: an episode's simulation is a pure function of its seed and of the segments it was sent,
so the worker side of a dead actor can be rebuilt exactly. The pool keeps, per actor, the
requests of the current batch (the ``reset`` that began it and every request since); when a
request finds its actor dead, a replacement actor is started (anywhere in the cluster), the
batch's requests are replayed on it in order, and the answer of the failed request is the
replacement's. The batch then holds the same bytes as without the fault.

Channels: Ray starts, places and replaces the actors, but the requests of a batch do not go
through Ray's task calls. Each actor connects back to the driver over one TCP socket
(``multiprocessing.connection`` framing; both ends prove, by HMAC, that they hold a random key
the pool hands the actor through Ray, before anything is unpickled; ``TCP_NODELAY``) and answers requests on it, as a forkserver worker does on its
pipe. A Ray call is several thread hops in the driver and in the actor (core worker, gRPC,
task execution), each of which waits for a core on a loaded machine: about 15 ms per round
trip against 2 to 3 ms for the socket here (2 cores, load 5). An actor that cannot reach the
driver's socket (a firewall between the nodes) is used through Ray calls instead, with a
warning; the batch is the same either way. The pool notices a dead actor by its socket
closing or, for a lost node, by the actor's long-running ``serve`` task failing (checked every
``LIVENESS_POLL_S`` while it waits).

Placement: actors ask for one CPU each and are spread over the nodes (``SPREAD``); the driver's
working directory is on the actors' ``sys.path`` (Ray's default), so on a single machine they
import the same ``trpl_ros`` as the parent, and on a cluster every node needs it installed.
"""

from __future__ import annotations

import hmac
import logging
import os
import secrets
import socket
import struct
import time
from multiprocessing.connection import Connection

import ray
from ray.exceptions import GetTimeoutError, RayActorError, RayTaskError

from trpl_ros.sim.rollout_worker import EpisodeWorker, answer_requests

LOG = logging.getLogger(__name__)

ADDRESS_TIMEOUT_S = 10.0
"""How long a TCP connection to ``ray_address`` may take before the address counts as unreachable."""
START_TIMEOUT_S = 120.0
"""How long a new actor may take to build its simulations before the pool gives up on it."""
OBJECT_STORE_BYTES = 128 * 2**20
"""Object store of a Ray the pool starts itself: requests and answers are small arrays."""
WORKER_NICENESS = 0
"""Niceness of the actors of a Ray the pool starts itself. Ray's default, 15, keeps its own
daemons responsive, but the actors are the workload here: at 15, any other process on the
machine (another run, a build) takes the cores first, where forkserver workers run at 0.
On a cluster it is ``ray start``'s to set (``RAY_worker_niceness=0 ray start ...``)."""
REPLACEMENTS_PER_REQUEST = 3
"""Replacement actors tried for one request before the batch fails."""
CONNECT_TIMEOUT_S = 10.0
"""How long an actor may take to connect its channel to the driver before Ray calls are used."""
LIVENESS_POLL_S = 1.0
"""While waiting for an answer on a channel: how often to check that the actor's node is alive."""


SEND_TIMEOUT_S = 60.0
"""A request the driver sends that blocks this long (an actor that stopped reading: a lost
node) fails, and the actor counts as dead. The actors' answers have no such limit: the
driver reads them in request order, so an actor's answer may rightly wait for as long as an
earlier actor takes (or its replacement's replay), and a send given up halfway would leave
half a message on the channel."""


def _tune(connection: Connection, send_timeout_s: float | None = None) -> None:
    """Send small messages at once (no Nagle delay: 40 ms per answer with delayed ACKs) and
    give up a send that blocks for ``send_timeout_s`` (None: never)."""
    sock = socket.socket(fileno=os.dup(connection.fileno()))
    try:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        if send_timeout_s is not None:
            seconds = int(send_timeout_s)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDTIMEO,
                            struct.pack("ll", seconds, int((send_timeout_s - seconds) * 1e6)))
    finally:
        sock.close()


def _digest(authkey: bytes, nonce: bytes, side: bytes) -> bytes:
    return hmac.new(authkey, side + nonce, "sha256").digest()


def _recv_within(connection: Connection, maxlength: int, timeout_s: float, missing: str) -> bytes:
    """One ``send_bytes`` message of at most ``maxlength`` bytes, whole within ``timeout_s``, else
    ``ConnectionError(missing)``. ``Connection.recv_bytes`` after a ``poll`` would block without
    end on a peer that sends part of a message (one byte of its length) and then nothing."""
    deadline = time.monotonic() + timeout_s
    fd, size, data = connection.fileno(), None, b""
    while True:
        need = 4 if size is None else size
        while len(data) < need:
            if not connection.poll(max(deadline - time.monotonic(), 0.0)):
                raise ConnectionError(missing)
            chunk = os.read(fd, need - len(data))  # readable: returns at once
            if not chunk:
                raise EOFError("the other end closed the channel")
            data += chunk
        if size is not None:
            return data
        size, data = struct.unpack("!i", data)[0], b""
        if not 0 <= size <= maxlength:
            raise ConnectionError(f"bad message length {size}")


def _handshake(connection: Connection, authkey: bytes, side: bytes, timeout_s: float, worker: int = -1) -> int:
    """Mutual HMAC challenge on a fresh channel, before anything is unpickled from it.

    Each end sends a random nonce and proves it holds ``authkey`` by answering the other's
    (``side`` b"actor" or b"driver" keeps one answer from serving as the other). The actor also
    says which ``worker`` it is; returns that index. ``ConnectionError`` on a wrong answer or one
    that does not come, whole, within ``timeout_s``.
    """
    other = b"driver" if side == b"actor" else b"actor"
    nonce = secrets.token_bytes(32)
    connection.send_bytes(nonce)
    theirs = _recv_within(connection, 64, timeout_s, "no challenge from the other end")
    connection.send_bytes(struct.pack("!i", worker) + _digest(authkey, theirs + struct.pack("!i", worker), side))
    answer = _recv_within(connection, 64, timeout_s, "no answer to the challenge")
    their_worker = struct.unpack("!i", answer[:4])[0] if len(answer) == 36 else -2
    if not hmac.compare_digest(answer[4:], _digest(authkey, nonce + answer[:4], other)):
        raise ConnectionError("wrong key")
    return their_worker


def _connect(address: tuple[str, int], authkey: bytes, worker: int, timeout_s: float) -> Connection:
    """The actor's end of a channel: connect, authenticate both ways, name ``worker``."""
    sock = socket.create_connection(address, timeout=timeout_s)
    sock.setblocking(True)
    connection = Connection(sock.detach())
    try:
        _handshake(connection, authkey, b"actor", timeout_s, worker)
    except BaseException:
        connection.close()
        raise
    _tune(connection)
    return connection


class _ActorGone(Exception):
    """A channel closed (or its actor's serve task ended): the actor is dead."""


class _RequestFailed(Exception):
    """A request raised inside the actor; the argument is its traceback."""


class _RolloutActor(EpisodeWorker):
    """The actor side: an ``EpisodeWorker`` that can say where it runs and what it simulated."""

    def reset(self, slots, seeds, contexts) -> dict:
        self._batch_episodes = [int(slot) for slot in slots]
        return super().reset(slots, seeds, contexts)

    def call(self, method: str, args: tuple):
        """One ``(method, args)`` request, as ``rollout_worker.serve`` answers them: one argument
        to serialize instead of one per request argument (about 0.15 ms less per call here)."""
        return getattr(self, method)(*args)

    def serve(self, address: tuple[str, int], authkey: bytes, worker: int) -> str | None:
        """Connect to the driver's channel at ``address``, say ``worker``, then answer requests
        on it until the driver closes it (None); the error (one line) if it cannot connect.
        Runs in its own thread (concurrency group "channel"): ``describe`` stays callable."""
        try:
            connection = _connect(tuple(address), authkey, int(worker), CONNECT_TIMEOUT_S)
        except (OSError, EOFError) as error:
            return f"{type(error).__name__}: {error}"
        answer_requests(connection, self)
        return None

    def describe(self) -> dict:
        """``node_id`` and ``actor_id`` (Ray hex ids), ``pid`` (on its node) and the ``episodes``
        of the last reset."""
        context = ray.get_runtime_context()
        return {"node_id": context.get_node_id(), "actor_id": context.get_actor_id(), "pid": os.getpid(),
                "episodes": list(getattr(self, "_batch_episodes", []))}


_RemoteActor = ray.remote(concurrency_groups={"channel": 1})(_RolloutActor)


def check_reachable(address: str, timeout_s: float = ADDRESS_TIMEOUT_S) -> None:
    """Raise ``ConnectionError`` (one line naming ``address``) if no server listens at host:port.

    Ray itself retries an unreachable head for about a minute; a TCP probe answers at once.
    Addresses without a port ("auto", "local") are left to Ray.
    """
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit():
        return
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as error:
        raise ConnectionError(
            f"task.ray_address: no Ray cluster reachable at {address} ({error.strerror or error}); start one "
            f"with `ray start --head` there, or leave ray_address empty to start a local Ray"
        ) from None


class RayWorkers:
    """``num_workers`` actors that answer the pool's requests, replaced when they die.

    Parameters
    ----------
    num_workers : int or None
        Actors (one CPU each); None = one per CPU of the cluster.
    task_name, task_overrides, kp, kd
        As for ``EpisodeWorker``.
    address : str, optional
        A running cluster: host:port (``ray start --head`` prints it) or "auto" (the one
        ``ray start`` left on this machine); None = the Ray this process is already connected
        to, or else a new local one of its own (shut down again by ``close``).
    channels : bool
        Send the requests over direct sockets (default); False = Ray actor calls only.
    """

    def __init__(self, num_workers: int | None, task_name: str, task_overrides: dict, kp, kd,
                 address: str | None = None, channels: bool = True):
        if address:
            check_reachable(address)
        self._owns_ray = not ray.is_initialized()
        if self._owns_ray:
            if address:
                ray.init(address=address, include_dashboard=False, logging_level="WARNING")
            else:
                # "local": a Ray of its own, even where `ray start` left a cluster running (which a
                # bare ray.init() would join, and then refuse num_cpus).
                ray.init(address="local", num_cpus=num_workers or os.cpu_count() or 1,
                         object_store_memory=OBJECT_STORE_BYTES, include_dashboard=False, logging_level="WARNING",
                         _system_config={"worker_niceness": WORKER_NICENESS})
        if num_workers is None:
            num_workers = max(int(ray.cluster_resources().get("CPU", 1)), 1)
        self._args = (task_name, dict(task_overrides), kp, kd)
        self._history: list[list[tuple[str, tuple]]] = [[] for _ in range(num_workers)]
        self.actors: list = []
        self.descriptions: list[dict] = []
        self.channels: list[Connection | None] = [None] * num_workers
        """Per actor: its socket, or None where it is called through Ray."""
        self._serving: list = [None] * num_workers
        self._listener = None
        self.replaced = 0
        """Actors started to replace dead ones since the pool began."""
        try:
            if channels:
                # Only this machine's actors with a Ray of our own: listen on loopback alone.
                host = "127.0.0.1" if self._owns_ray and not address else ray.util.get_node_ip_address()
                family = socket.AF_INET6 if ":" in host else socket.AF_INET
                self._listener = socket.create_server((host, 0), family=family)
                self._authkey = secrets.token_bytes(32)
            self.actors = [self._new_actor() for _ in range(num_workers)]
            self.descriptions = [self._ready(w, actor) for w, actor in enumerate(self.actors)]
            self._open_channels(range(num_workers))
        except BaseException:
            self.close()
            raise

    def __len__(self) -> int:
        return len(self.actors)

    def _new_actor(self):
        return _RemoteActor.options(num_cpus=1, scheduling_strategy="SPREAD", max_restarts=0).remote(*self._args)

    def _ready(self, worker: int, actor) -> dict:
        """Wait for ``actor`` to have built its simulations; its ``describe()``."""
        try:
            return ray.get(actor.describe.remote(), timeout=START_TIMEOUT_S)
        except GetTimeoutError:
            raise RuntimeError(f"rollout actor {worker} did not start within {START_TIMEOUT_S:.0f} s "
                               f"(is a CPU free in the cluster? `ray status` says)") from None
        except RayActorError as error:
            raise RuntimeError(f"rollout actor {worker} could not start; the actor reported:\n{error}") from None

    def _open_channels(self, workers) -> None:
        """Have the actors ``workers`` connect their channels; those that cannot keep Ray calls."""
        if self._listener is None:
            return
        waiting = {}
        for w in workers:
            self.channels[w] = None
            self._serving[w] = self.actors[w].serve.options(concurrency_group="channel").remote(
                self._listener.getsockname()[:2], self._authkey, w)
            waiting[w] = self._serving[w]
        deadline = time.monotonic() + CONNECT_TIMEOUT_S + 5.0
        self._listener.settimeout(0.2)
        while waiting and time.monotonic() < deadline:
            try:
                sock, _ = self._listener.accept()
            except TimeoutError:
                # An actor whose serve() returned could not connect (or died): Ray calls for it.
                done, _ = ray.wait(list(waiting.values()), num_returns=len(waiting), timeout=0)
                for w in [w for w, ref in waiting.items() if ref in done]:
                    try:
                        reason = ray.get(waiting.pop(w))
                    except (RayActorError, RayTaskError) as error:
                        reason = f"{type(error).__name__}: {str(error).splitlines()[0]}"
                    self._serving[w] = None
                    LOG.warning("rollout actor %d could not connect to the driver (%s); using Ray calls for it",
                                w, reason)
                continue
            except OSError:  # a network error on a peer's connection (Linux accept(2) returns those): skip it
                continue
            sock.setblocking(True)
            connection = Connection(sock.detach())
            try:
                w = _handshake(connection, self._authkey, b"driver", CONNECT_TIMEOUT_S)
                _tune(connection, SEND_TIMEOUT_S)
            except (OSError, EOFError):  # not one of ours, or it died meanwhile
                connection.close()
                continue
            if w in waiting:
                del waiting[w]
                self.channels[w] = connection
            else:
                connection.close()
        for w in waiting:  # still connecting after the deadline: keep Ray calls
            LOG.warning("rollout actor %d did not connect to the driver within %.0f s; using Ray calls for it",
                        w, CONNECT_TIMEOUT_S)
            self._serving[w] = None

    def describe(self) -> list[dict]:
        """Per actor: where it runs (``node_id``, ``pid``) and the ``episodes`` it reset last."""
        return ray.get([actor.describe.remote() for actor in self.actors])

    def _send(self, worker: int, method: str, args: tuple):
        """Send one request: on the channel (returned) or as a Ray call (its ObjectRef)."""
        channel = self.channels[worker]
        if channel is None:
            return self.actors[worker].call.remote(method, args)
        try:
            channel.send((method, args))
        except OSError:  # dead, or stopped reading (SEND_TIMEOUT_S) with part of the request out:
            channel.close()  # unusable either way; the answer's receive says the actor is gone
        return channel

    def _receive(self, worker: int, sent):
        """The answer to a request ``_send`` sent; ``RayActorError`` if the actor is gone."""
        if not isinstance(sent, Connection):
            return ray.get(sent)
        serving = self._serving[worker]
        try:
            while not sent.poll(LIVENESS_POLL_S):
                if ray.wait([serving], timeout=0)[0]:  # serve() ended: its node or process is gone
                    raise _ActorGone()
            status, value = sent.recv()
        except (EOFError, OSError):
            raise _ActorGone() from None
        if status != "ok":
            raise _RequestFailed(value)
        return value

    def call(self, requests: list[tuple[int, str, tuple]]) -> list:
        """Send (worker, method, args) requests to the actors, then collect the answers in order."""
        pending = []
        for worker, method, args in requests:
            if method == "reset":
                self._history[worker] = []
            self._history[worker].append((method, args))
            pending.append((worker, len(self._history[worker]), self._send(worker, method, args)))
        answers = []
        for worker, upto, sent in pending:
            try:
                if isinstance(sent, Connection) and sent is not self.channels[worker]:
                    # Sent to an actor replaced since (for an earlier request of this call): again.
                    sent = self._send(worker, *self._history[worker][upto - 1])
                answers.append(self._receive(worker, sent))
            except (RayTaskError, _RequestFailed) as error:  # the request itself failed: the actor is fine
                raise RuntimeError(f"rollout actor {worker} failed:\n{error}") from None
            except (RayActorError, _ActorGone):
                answers.append(self._replace(worker, upto))
        return answers

    def _replace(self, worker: int, upto: int):
        """A new actor for ``worker`` that replays its first ``upto`` requests; the last answer."""
        for attempt in range(REPLACEMENTS_PER_REQUEST):
            self._close_channel(worker)
            ray.kill(self.actors[worker], no_restart=True)
            actor = self.actors[worker] = self._new_actor()
            self.replaced += 1
            self.descriptions[worker] = self._ready(worker, actor)
            self._open_channels([worker])
            try:
                answer = None
                for method, args in self._history[worker][:upto]:  # one at a time: no full buffers
                    answer = self._receive(worker, self._send(worker, method, args))
                return answer
            except (RayTaskError, _RequestFailed) as error:
                raise RuntimeError(f"rollout actor {worker} failed replaying its batch:\n{error}") from None
            except (RayActorError, _ActorGone):
                time.sleep(0.1 * (attempt + 1))
        raise RuntimeError(f"rollout actor {worker}: {REPLACEMENTS_PER_REQUEST} replacements died in a row; "
                           f"the cluster is losing nodes (`ray status`)")

    def _close_channel(self, worker: int) -> None:
        channel, self.channels[worker], self._serving[worker] = self.channels[worker], None, None
        if channel is not None:
            try:
                channel.send(None)
            except OSError:
                pass
            channel.close()

    def close(self) -> None:
        """Close the channels, kill the actors; shut Ray down if this pool started it."""
        for worker in range(len(self.channels)):
            self._close_channel(worker)
        if self._listener is not None:
            self._listener.close()
            self._listener = None
        for actor in self.actors:
            try:
                ray.kill(actor, no_restart=True)
            except Exception:  # already gone with its node
                pass
        self.actors = []
        if self._owns_ray and ray.is_initialized():
            ray.shutdown()
            self._owns_ray = False

