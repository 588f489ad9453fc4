"""The dashboard's limits on what a client may cost it: at most N telemetry WebSockets at once
(``web.telemetry``: one more is closed with 1013, counted, and logged at most every few
seconds; a slot is given back however its connection ends), and a CSV export's temporary
folder removed however its download ends (``web.runs.TempFileResponse``). Real servers and
real sockets: ``bench serve --sim`` as a subprocess with a temp folder of its own (``TMPDIR``),
and for the stalled-client case the hub on uvicorn in this process."""
from __future__ import annotations

import asyncio
import base64
import contextlib
import json
import math
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlsplit

import httpx
import pytest
import uvicorn
import websockets.exceptions
import websockets.sync.client
from starlette.applications import Starlette
from starlette.routing import WebSocketRoute
from starlette.websockets import WebSocket

from helpers.served import stop_serve, token_file, until_up
from seabench.bench.engine.service_views import REFUSAL_LOG_PERIOD_S, LatestValue
from seabench.bench.store.recording import Recorder
from seabench.web.serve import GRACEFUL_SHUTDOWN_S, parser, rotated_log
from seabench.web.telemetry import TRY_AGAIN_LATER, TelemetryHub

REPO = Path(__file__).resolve().parents[1]
TOKEN = "limits-test-token"
AUTH = f"Authorization: Bearer {TOKEN}\r\n".encode()
CAP = 3
BIG_RUN = "big-run"
#: the big run: 150 000 samples of 8 channels, about 25 MB of CSV (more than the socket
#: buffers of both ends together hold, checked below)
BIG_ROWS, BIG_CHANNELS = 150_000, [f"ch{i}_mm" for i in range(8)]
BUSY_LINE = "telemetry busy: refused a WebSocket"


@dataclass
class Served:
    """One ``bench serve --sim`` subprocess: its base URL, its output so far, its TMPDIR."""

    proc: subprocess.Popen
    url: str
    lines: list[str]
    tmpdir: Path
    started_s: float

    @property
    def ws_url(self) -> str:
        return "ws://" + urlsplit(self.url).netloc + "/ws/telemetry"

    @property
    def port(self) -> int:
        return urlsplit(self.url).port

    def web(self) -> dict:
        return httpx.get(self.url + "api/status", timeout=30).json()["web"]


def _start(runs: Path, tmpdir: Path, *extra: str, timeout_s: float = 60.0) -> Served:
    """``bench serve --sim --port 0`` with ``TMPDIR=tmpdir`` (its engine inherits it), once it
    answers; its output (stdout and stderr, where the log goes) is kept in ``lines``."""
    env = {k: v for k, v in os.environ.items() if k != "SEABENCH_TOKEN"}
    env["TMPDIR"] = str(tmpdir)
    started_s = time.monotonic()
    proc = subprocess.Popen(
        [sys.executable, "-m", "seabench.bench.cli.main", "serve", "--sim", "--port", "0",
         "--token-file", str(token_file(runs.parent, TOKEN)), "--runs-dir", str(runs), *extra],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO, env=env)
    lines: list[str] = []
    threading.Thread(target=lambda: [lines.append(x) for x in proc.stdout], daemon=True).start()
    deadline = time.monotonic() + timeout_s
    while not any(x.startswith("operators:") for x in list(lines)):
        assert proc.poll() is None and time.monotonic() < deadline, "".join(lines)
        time.sleep(0.05)
    url = next(x for x in lines if "seabench dashboard: http://" in x).split()[2]
    until_up(url)
    return Served(proc, url, lines, tmpdir, started_s)


def _record_big_run(runs: Path) -> None:
    """A run written through the project's Recorder, as the engine records one."""
    rnd = random.Random(7)
    with Recorder.open(runs, run_id=BIG_RUN, channels=BIG_CHANNELS, manifest={"operator": "t"},
                       flush_s=1.0, synchronous="NORMAL", backlog_rows=BIG_ROWS + 1) as rec:
        for i in range(BIG_ROWS):
            rec.record(0.01 * i, [rnd.random() for _ in BIG_CHANNELS])


@contextlib.contextmanager
def _served(base: Path, *extra: str):
    """A bench folder with the big run, served with a TMPDIR of its own (short: the engine's
    socket goes under it, and a Unix socket path is at most 107 bytes)."""
    runs = base / "runs"
    _record_big_run(runs)
    tmpdir = Path(tempfile.mkdtemp(prefix="sbt-"))
    served = _start(runs, tmpdir, *extra)
    try:
        yield served
    finally:
        if served.proc.poll() is None:
            stop_serve(served.proc)
        shutil.rmtree(tmpdir, ignore_errors=True)


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    with _served(tmp_path_factory.mktemp("limits"), "--max-telemetry-clients", str(CAP)) as s:
        yield s


def _until(check, timeout_s: float, what: str):
    """Poll ``check()`` until it is truthy (its value), failing with ``what`` at the deadline."""
    deadline = time.monotonic() + timeout_s
    while not (value := check()):
        assert time.monotonic() < deadline, what
        time.sleep(0.05)
    return value


# -- telemetry: at most N clients -------------------------------------------------------------
def _client(ws_url: str):
    return websockets.sync.client.connect(ws_url, open_timeout=30, close_timeout=5)


def _frame(conn) -> dict:
    frame = json.loads(conn.recv(timeout=30))
    assert "state" in frame and frame["seq"] >= 1, frame
    return frame


def _receiving(ws_url: str, timeout_s: float = 30.0):
    """A connected client that got a frame (use it with ``with``), retried while the server
    still counts a closed one."""
    deadline = time.monotonic() + timeout_s
    while True:
        conn = _client(ws_url).__enter__()
        try:
            _frame(conn)
            return conn
        except websockets.exceptions.ConnectionClosedError as err:
            conn.close()
            assert err.rcvd is not None and err.rcvd.code == TRY_AGAIN_LATER, err
            assert time.monotonic() < deadline, "no slot came free"
            time.sleep(0.1)


def _refused_reason(ws_url: str) -> tuple[int, str]:
    """Connect (the handshake is accepted) and return the close frame's code and reason."""
    with _client(ws_url) as conn:
        with pytest.raises(websockets.exceptions.ConnectionClosedError) as closed:
            conn.recv(timeout=30)
    assert closed.value.rcvd is not None, closed.value
    return closed.value.rcvd.code, closed.value.rcvd.reason


def test_telemetry_clients_over_the_cap_are_closed_with_1013_naming_the_limit(served):
    with contextlib.ExitStack() as stack:
        clients = [stack.enter_context(_receiving(served.ws_url)) for _ in range(CAP)]
        assert served.web()["telemetry_clients"] == CAP
        assert served.web()["max_telemetry_clients"] == CAP
        refused = served.web()["telemetry_refused"]
        code, reason = _refused_reason(served.ws_url)
        assert code == 1013 == TRY_AGAIN_LATER
        assert reason == f"busy: {CAP} telemetry clients connected (at most {CAP})"
        web = served.web()
        assert web["telemetry_refused"] == refused + 1 and web["telemetry_clients"] == CAP
        for conn in clients:  # the served ones are not disturbed
            _frame(conn)
        clients.pop(0).close()
        clients.append(stack.enter_context(_receiving(served.ws_url)))  # its slot came free
        for conn in clients:
            _frame(conn)
        assert served.web()["telemetry_clients"] == CAP
    _until(lambda: served.web()["telemetry_clients"] == 0, 30, "the slots were not given back")


def test_a_flood_of_refused_telemetry_clients_is_counted_and_logged_rarely(served):
    with contextlib.ExitStack() as stack:
        for _ in range(CAP):
            stack.enter_context(_receiving(served.ws_url))
        before = served.web()["telemetry_refused"]
        flood = 30
        for _ in range(flood):
            assert _refused_reason(served.ws_url)[0] == TRY_AGAIN_LATER
        web = served.web()
        assert web["telemetry_refused"] == before + flood and web["telemetry_clients"] == CAP
    busy = _until(lambda: [x for x in list(served.lines) if BUSY_LINE in x], 10,
                  "no refusal was logged")
    since_start_s = time.monotonic() - served.started_s
    assert len(busy) <= 1 + math.ceil(since_start_s / REFUSAL_LOG_PERIOD_S), busy
    assert len(busy) < flood, busy
    assert busy[-1].startswith("WARNING seabench.web.telemetry: telemetry busy"), busy[-1]
    assert f"clients connected, at most {CAP} (bench serve --max-telemetry-clients)" in busy[-1]


def test_a_telemetry_client_that_stops_reading_gives_its_slot_back(tmp_path):
    """A raw WebSocket that never reads, on uvicorn in this process (no keepalive pings, so
    that only the hub's own deadline can notice): once its socket takes no frame for
    ``send_timeout_s`` it is closed and its one slot serves the next client."""
    slot = LatestValue()
    hub = TelemetryHub(slot, poll_s=0.005, max_clients=1, send_timeout_s=0.5)

    async def endpoint(ws: WebSocket) -> None:
        await hub.serve(ws)

    @contextlib.asynccontextmanager
    async def lifespan(app):
        task = asyncio.create_task(hub.run())
        yield
        task.cancel()

    app = Starlette(routes=[WebSocketRoute("/ws", endpoint)], lifespan=lifespan)
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, lifespan="on", ws_ping_interval=None,
                                           log_level="warning", timeout_graceful_shutdown=5))
    serving = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    stop = threading.Event()
    feeding = threading.Thread(target=_feed, args=(slot, stop), daemon=True)
    raw = socket.socket()
    raw.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    try:
        serving.start()
        feeding.start()
        _until(lambda: server.started, 30, "uvicorn did not start")
        raw.connect(("127.0.0.1", port))
        key = base64.b64encode(os.urandom(16)).decode()
        raw.sendall(f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                    f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                    "Sec-WebSocket-Version: 13\r\n\r\n".encode())
        assert raw.recv(12) == b"HTTP/1.1 101"  # and never another byte
        _until(lambda: len(hub.clients) == 1, 10, "the raw client was not served")
        _until(lambda: hub.stalled == 1 and not hub.clients, 60,
               f"the stalled client kept its slot: {hub.counts()}")
        with _client(f"ws://127.0.0.1:{port}/ws") as conn:
            assert json.loads(conn.recv(timeout=30))["blob"]
        assert hub.counts()["telemetry_refused"] == 0
    finally:
        stop.set()
        raw.close()
        server.should_exit = True
        serving.join(30)


def _feed(slot: LatestValue, stop: threading.Event) -> None:
    """Frames of 100 kB at 100 Hz: a reader that stops fills its socket's buffers at once."""
    while not stop.is_set():
        slot.put({"blob": "x" * 100_000})
        time.sleep(0.01)


class FailingWebSocket:
    """A WebSocket (Starlette's interface, which is not this project's code) whose sends fail
    with an error none of the hub's handlers expect: a server error while serving."""

    client = None

    def __init__(self) -> None:
        self.accepted = False

    async def accept(self) -> None:
        self.accepted = True

    async def send_text(self, text: str) -> None:
        raise ValueError("the server failed while sending")

    async def receive(self) -> dict:
        await asyncio.sleep(3600)
        return {"type": "websocket.disconnect"}

    async def close(self, code: int = 1000, reason: str | None = None) -> None:
        pass


def test_a_telemetry_slot_is_given_back_when_serving_fails():
    async def feed(slot: LatestValue) -> None:
        while True:
            slot.put({"state": "disabled"})
            await asyncio.sleep(0.01)

    async def main() -> None:
        slot = LatestValue()
        hub = TelemetryHub(slot, poll_s=0.005, max_clients=1)
        tasks = [asyncio.create_task(hub.run()), asyncio.create_task(feed(slot))]
        try:
            for _ in range(3):  # each time the one slot is free again
                ws = FailingWebSocket()
                with pytest.raises(ValueError, match="failed while sending"):
                    await asyncio.wait_for(hub.serve(ws), 10)
                assert ws.accepted and not hub.clients and hub.refused == 0
        finally:
            for task in tasks:
                task.cancel()
    asyncio.run(main())


def test_max_telemetry_clients_is_at_least_one():
    assert parser().parse_args([]).max_telemetry_clients == 32
    assert parser().parse_args(["--max-telemetry-clients", "5"]).max_telemetry_clients == 5
    for bad in ("0", "-1", "many"):
        with pytest.raises(SystemExit):
            parser().parse_args(["--max-telemetry-clients", bad])
    with pytest.raises(ValueError, match="want at least 1"):
        TelemetryHub(LatestValue(), max_clients=0)


# -- CSV exports: the temporary folder goes however the download ends ---------------------------
def _csv_folders(tmpdir: Path) -> list[Path]:
    return sorted(tmpdir.glob("seabench-csv-*"))


def _socket_buffers_bytes(sock: socket.socket) -> int:
    """The most the TCP buffers between the server and ``sock`` can hold: the server's send
    buffer at the kernel's maximum, and ``sock``'s receive buffer."""
    try:
        send_max = int(Path("/proc/sys/net/ipv4/tcp_wmem").read_text().split()[2])
    except (OSError, IndexError, ValueError):
        send_max = 8 * 1024 * 1024
    return send_max + sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)


def _start_download(served: Served) -> socket.socket:
    """A raw ``GET /api/runs/BIG_RUN/csv`` that has read the head and a few kB of the body,
    on a socket with a small receive buffer (the file cannot all be on its way)."""
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 64 * 1024)
    sock.settimeout(60)
    sock.connect(("127.0.0.1", served.port))
    sock.sendall(f"GET /api/runs/{BIG_RUN}/csv HTTP/1.1\r\nHost: 127.0.0.1\r\n".encode()
                 + AUTH + b"\r\n")
    got = b""
    while b"\r\n\r\n" not in got or len(got) < 8192:
        data = sock.recv(4096)
        assert data, got
        got += data
    head = got.split(b"\r\n\r\n", 1)[0].decode("latin-1").lower()
    assert head.startswith("http/1.1 200 "), head
    length = int(head.split("content-length: ", 1)[1].split("\r\n", 1)[0])
    assert length > 2 * _socket_buffers_bytes(sock), (length, _socket_buffers_bytes(sock))
    assert len(_csv_folders(served.tmpdir)) == 1  # the reply is being sent from it
    return sock


def test_csv_temp_folder_is_removed_when_the_client_disconnects_mid_download(served):
    assert _csv_folders(served.tmpdir) == []
    _start_download(served).close()  # a few kB of a 25 MB file read, then gone
    _until(lambda: not _csv_folders(served.tmpdir), 30,
           f"the CSV export stayed behind: {_csv_folders(served.tmpdir)}")
    assert served.proc.poll() is None


def test_csv_temp_folder_is_removed_when_the_dashboard_stops_mid_download(tmp_path):
    """A client that stopped reading a download while the dashboard is stopped: one Ctrl-C
    stops it all the same (the download is cancelled after ``GRACEFUL_SHUTDOWN_S``), and the
    download's temporary folder goes with it."""
    with _served(tmp_path) as served:
        sock = _start_download(served)  # and never read again
        try:
            served.proc.send_signal(signal.SIGINT)
            served.proc.wait(GRACEFUL_SHUTDOWN_S + 30)
        finally:
            sock.close()
        assert _csv_folders(served.tmpdir) == [], "".join(served.lines[-20:])


# -- the engine's log ---------------------------------------------------------------------------
def test_an_engine_log_past_its_limit_is_set_aside_at_the_next_start(tmp_path):
    log = tmp_path / "engine.log"
    assert rotated_log(log, 100) == log and not log.exists()       # none yet: nothing to do
    log.write_bytes(b"a" * 100)
    rotated_log(log, 100)
    assert log.read_bytes() == b"a" * 100                          # at the limit: kept
    log.write_bytes(b"b" * 101)
    (tmp_path / "engine.log.1").write_bytes(b"older")
    rotated_log(log, 100)
    assert not log.exists() and (tmp_path / "engine.log.1").read_bytes() == b"b" * 101


def test_perf_web_serves_more_clients_than_the_dashboards_default_cap(capsys):
    """``bench perf web --clients 33``: its own dashboard serves every client (it passes
    ``--max-telemetry-clients``); with the default cap of 32 the 33rd was closed with 1013 and
    the benchmark died on it. Each client gets frames; the figures are not asserted."""
    from seabench.bench.perf.web import main_perf_web
    from seabench.web.telemetry import MAX_TELEMETRY_CLIENTS

    clients = MAX_TELEMETRY_CLIENTS + 1
    main_perf_web(["--clients", str(clients), "--duration", "2", "--poll-s", "5", "--json"])
    out = json.loads(capsys.readouterr().out)
    rates = out["clients"]["frames_per_s"]
    assert out["n_clients"] == clients and len(rates) == clients and min(rates) > 0, rates
    for bad, why in ((["--clients", "-1"], "--clients: wants 0 or more (got -1)"),
                     (["--duration", "0"], "--duration: wants more than 0 s (got 0)")):
        with pytest.raises(SystemExit) as exited:
            main_perf_web(bad)
        assert exited.value.code == 2 and why in capsys.readouterr().err


# -- the audit: never on the event loop --------------------------------------------------------
def test_a_refused_request_does_not_hold_the_event_loop_while_the_engine_is_stopped(tmp_path):
    """A refused request's audit entry is a call to the engine, which, with the engine stopped
    (SIGSTOP: as busy or wedged), waits for the client's 30 s timeout. It waits on the audit's
    own thread (``AuditLane``): the page and the next refusals are answered at once. Before,
    the call ran on the event loop, and every request after it (an e-stop's too) waited the
    30 s. Once the engine runs again the refusals are in its event log, in order."""
    from seabench.bench.engine.protocol import read_runtime_file

    runs, tmpdir = tmp_path / "runs", Path(tempfile.mkdtemp(prefix="sbt-"))
    s = _start(runs, tmpdir)
    try:
        engine_pid = read_runtime_file(runs).pid
        os.kill(engine_pid, signal.SIGSTOP)
        try:
            with httpx.Client(base_url=s.url, timeout=60) as c:
                for _ in range(3):
                    t0 = time.monotonic()
                    assert c.post("/api/enable").status_code == 401   # no token: audited
                    assert c.get("/").status_code == 200              # the page: no engine
                    took_s = time.monotonic() - t0
                    assert took_s < 5.0, f"the loop was held {took_s:.1f} s"
        finally:
            os.kill(engine_pid, signal.SIGCONT)
        events = httpx.get(s.url + "api/events", params={"limit": 2000}, timeout=60).json()
        refused = [e for e in events if "POST /api/enable refused (401)" in e["text"]]
        assert len(refused) == 3, [e["text"] for e in events[-10:]]
        assert s.web()["audit_dropped"] == 0
    finally:
        stop_serve(s.proc)
        shutil.rmtree(tmpdir, ignore_errors=True)


def test_the_audit_backlog_is_bounded_and_what_it_drops_is_counted():
    """Past its backlog the lane drops an entry and counts it, never waits; what it queued
    reaches the log in order, and ``settle`` says when it has."""
    from seabench.bench.engine.service_views import EventLog
    from seabench.web.security import AuditLane, WebRefusals

    class Held(EventLog):  # an event log whose first add waits, as an engine busy would
        def __init__(self):
            super().__init__()
            self.go = threading.Event()

        def add(self, *a, **kw):
            self.go.wait(30)
            return super().add(*a, **kw)

    log, refusals = Held(), WebRefusals()
    lane = AuditLane(refusals, backlog=4)
    try:
        t0 = time.monotonic()
        for i in range(10):
            lane.add(log, "refused", f"entry {i}", who="x", severity="warning")
        assert time.monotonic() - t0 < 1.0
        # four queued, and one more once the thread has taken the first (it waits in add):
        # five or six dropped, whichever the thread's timing
        dropped = refusals.counts()["audit_dropped"]
        assert dropped in (5, 6)
        assert not lane.settle(timeout_s=0.2)
        log.go.set()
        assert lane.settle(timeout_s=10)
        kept = [int(e["text"].split()[1]) for e in log.list(0, 100)]
        assert kept[:4] == [0, 1, 2, 3] and kept == sorted(kept) and len(kept) + dropped == 10
    finally:
        log.go.set()
        lane.close()
