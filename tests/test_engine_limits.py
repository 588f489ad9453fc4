"""The engine's client limit and the e-stop that is always allowed, on a real engine process.

A hostile-client review filled the engine's MAX_CLIENTS with one burst of dashboard requests
(the dashboard's client opened a connection per concurrent call and kept each idle forever),
after which ``bench estop`` was refused as "engine busy". These tests hold the engine's slots
with raw sockets (idle, and slow: a request never finished) and hammer one ``EngineClient``
from many threads, the way the dashboard's request threads do.
"""
from __future__ import annotations

import json
import socket
import threading
import time
from pathlib import Path

import pytest

from test_engine import Engine, bench, runs_arg, wait_state

from seabench.bench.engine.client import POOL_SIZE, EngineClient, local_user
from seabench.bench.engine.protocol import MAX_CLIENTS, EngineError, encode
from seabench.bench.engine.server import OVER_LIMIT_READ_S


@pytest.fixture
def engine(tmp_path):
    e = Engine(tmp_path / "runs")
    yield e
    e.close()


class Raw:
    """A client that takes an engine slot and holds it: a socket, its hello, maybe half a
    request (a slow client), never closed until the test says so."""

    def __init__(self, path: str, slow: bool = False):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(10.0)
        self.sock.connect(path)
        self.file = self.sock.makefile("rb")
        self.sock.sendall(encode({"id": 1, "cmd": "hello",
                                  "args": {"client": "raw", "user": "slot-holder"}}))
        self.hello = json.loads(self.file.readline())
        if slow:
            self.sock.sendall(b'{"id": 2, "cmd": "sta')  # ... and the rest never comes

    def close(self) -> None:
        self.file.close()
        self.sock.close()


def engine_side_connections(sock_path: str) -> int:
    """The engine's accepted connections, counted by the kernel (/proc/net/unix lists each
    accepted socket under the listening socket's path, state 03 = connected): no connection
    of our own, so counting never changes the count."""
    n = 0
    for line in Path("/proc/net/unix").read_text().splitlines()[1:]:
        fields = line.split()
        if len(fields) >= 8 and fields[-1] == sock_path and fields[5] == "03":
            n += 1
    return n


def wait_not_busy(client: EngineClient, timeout_s: float = 10.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return client.status()
        except EngineError as err:
            assert "engine busy" in str(err) and time.monotonic() < deadline, err
            time.sleep(0.05)


def test_estop_is_served_while_max_clients_idle_and_slow_clients_hold_every_slot(engine):
    setup = engine.client("cli")
    setup.enable("test")
    wait_state(setup, "parked")
    setup.close()
    path = engine.info.socket
    deadline = time.monotonic() + 10
    while engine_side_connections(path) and time.monotonic() < deadline:
        time.sleep(0.02)           # the setup client's connections have gone at the engine
    hogs = [Raw(path, slow=i % 2 == 1) for i in range(MAX_CLIENTS)]
    try:
        assert hogs[-1].hello["ok"] and hogs[-1].hello["result"]["clients"] == MAX_CLIENTS
        # a fresh client's status is refused, naming the limit
        with pytest.raises(EngineError, match=rf"engine busy: .*at most {MAX_CLIENTS}"):
            engine.client("cli").status()
        # an over-limit connection that sends nothing is refused after the read deadline
        silent = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        silent.settimeout(OVER_LIMIT_READ_S + 10)
        silent.connect(path)
        t0 = time.monotonic()
        with silent, silent.makefile("rb") as f:
            reply = json.loads(f.readline())
            assert f.readline() == b""                              # ... and closed
        assert reply["id"] is None and "engine busy" in reply["error"]["message"]
        assert time.monotonic() - t0 < OVER_LIMIT_READ_S + 5
        # the e-stop from a fresh client is served all the same
        sent_s = time.monotonic()
        engine.client("cli").estop("estop-beyond-the-limit")
        took_s = time.monotonic() - sent_s
        # it held no slot after (the engine closes it once served: the kernel's count may
        # lag the reply by a moment)
        deadline = time.monotonic() + 5
        while engine_side_connections(path) != MAX_CLIENTS and time.monotonic() < deadline:
            time.sleep(0.02)
        assert engine_side_connections(path) == MAX_CLIENTS
        # and from the command line: done, though the state cannot be read after it
        r = bench("estop", *runs_arg(engine))
        assert r.returncode == 0, r.stderr
        assert r.stdout.startswith("bench estop: done (the engine took it); its state could "
                                   "not be read after it: "), r.stdout
    finally:
        hogs.pop().close()  # one slot free: the status can be read
    try:
        check = engine.client("python")
        status = wait_not_busy(check)
        assert status["state"] == "fault"
        e = status["last_estop"]
        assert e["who"] == "cli:" + local_user(), e       # the last: bench estop's
        deadline = time.monotonic() + 5
        while (e := check.status()["last_estop"])["zeroed_monotonic_s"] is None:
            assert time.monotonic() < deadline
            time.sleep(0.02)
        assert e["drives_zeroed"] == e["drives"] == 7               # six legs and the load
        assert took_s < 5.0, took_s
        eng = check.status()["engine"]
        assert eng["over_limit_estops"] == 2 and eng["refused"] >= 2
        assert eng["max_clients"] == MAX_CLIENTS
    finally:
        for h in hogs:
            h.close()


def test_one_client_used_by_many_threads_keeps_its_connection_bound(engine):
    client = engine.client("dashboard")
    path = engine.info.socket
    n_threads = 100
    barrier = threading.Barrier(n_threads)
    seen_clients: list[int] = []
    errors: list[BaseException] = []
    stop = threading.Event()
    peak = [0]

    def sample() -> None:
        while not stop.is_set():
            peak[0] = max(peak[0], engine_side_connections(path))
            time.sleep(0.002)

    def one() -> None:
        try:
            barrier.wait(30)
            seen_clients.append(client.status()["engine"]["clients"])
        except BaseException as err:  # noqa: BLE001 - every failure is the test's
            errors.append(err)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    threads = [threading.Thread(target=one) for _ in range(n_threads)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    stop.set()
    sampler.join(5)
    assert not errors, errors[:3]
    assert len(seen_clients) == n_threads
    assert max(seen_clients) <= POOL_SIZE, max(seen_clients)       # the engine's own count
    assert 2 <= peak[0] <= POOL_SIZE, peak[0]                      # the kernel's count
    assert engine_side_connections(path) <= POOL_SIZE               # at most that many idle
    # a CLI e-stop still works afterwards, while the dashboard's client keeps its connections
    r = bench("estop", "--json", *runs_arg(engine))
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["state"] == "fault"
    assert client.status()["last_estop"]["who"].startswith("cli:")
    client.close()


def test_estop_never_waits_for_a_client_whose_connections_are_all_in_use(engine):
    client = engine.client("dashboard")
    # every pool connection taken, as by POOL_SIZE callers stuck in slow commands
    held = [client._take("test", 5.0) for _ in range(POOL_SIZE)]
    try:
        t0 = time.monotonic()
        with pytest.raises(EngineError, match=rf"all {POOL_SIZE} of this client's connections "
                                              r"are in use"):
            client.call("status", timeout_s=0.5)
        assert 0.4 < time.monotonic() - t0 < 5.0                    # it waited, bounded
        assert engine_side_connections(engine.info.socket) == POOL_SIZE  # and opened none
        t0 = time.monotonic()
        client.estop("estop-past-a-busy-pool")
        assert time.monotonic() - t0 < 5.0
        # a connection coming back lets a waiting caller go on
        waiter: list = []
        t = threading.Thread(target=lambda: waiter.append(client.call("state", timeout_s=20)))
        t.start()
        time.sleep(0.2)
        client._give_back(held.pop(), usable=True)
        t.join(25)
        assert waiter == ["fault"]
        # the e-stop's own connection is replaced when the engine closed it
        client._estop_conn.sock.shutdown(socket.SHUT_RDWR)
        client.estop("estop-again")
        assert client.status()["last_estop"]["who"].endswith("estop-again")
    finally:
        for conn in held:
            client._give_back(conn, usable=True)
        client.close()
    assert client._open == 0
