"""Who may do what on the dashboard (``web.security``): named operators with hashed tokens,
roles, the control lease bound to a credential and a server-issued lease id, the e-stop open
to everybody, the Origin check, and the audit of every command. The real app over a real-time
simulated bench (as tests/test_web_api.py), with the lease's clock injected."""
from __future__ import annotations

import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path
from urllib.parse import urlsplit

import anyio.to_thread
import httpx
import pytest
import websockets.exceptions
import websockets.sync.client
from fastapi.testclient import TestClient

from helpers.served import serve_fixture, start_serve, stop_serve, token_file
from seabench.bench.config import LimitsConfig, OperatorConfig, SecurityConfig, load_config
from seabench.bench.engine.protocol import MAX_MESSAGE_BYTES, read_runtime_file
from seabench.bench.engine.service import BenchService
from helpers.webbench import disabled_and_free  # noqa: F401 - autouse: the bench back to Disabled
from seabench.drivers.errors import ConfigError
from seabench.web.app import create_app
from seabench.web.security import (ANONYMOUS_BODY_BYTES, Credentials, body_limit_bytes,
                                   configured_operators, token_sha256)

ROOT = Path(__file__).resolve().parents[1]
TOKENS = {"alice": "alice-secret-token-1", "bob": "bob-secret-token-2", "vera": "vera-viewer-3"}
ROLES = {"alice": "operator", "bob": "operator", "vera": "viewer"}
SHORT = {"preset": "moderate", "duration_s": 2, "taper_s": 1}
WHERE = "testclient:50000"  # TestClient's request.client


def auth(name: str, lease: str | None = None, **extra: str) -> dict[str, str]:
    headers = {"Authorization": f"Bearer {TOKENS[name]}", **extra}
    if lease:
        headers["X-Lease"] = lease
    return headers


class Clock:
    """Wall-clock seconds for the lease, moved by the tests."""

    def __init__(self) -> None:
        self.now_s = 1_700_000_000.0

    def __call__(self) -> float:
        return self.now_s


@pytest.fixture(scope="module")
def runs_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("runs")


@pytest.fixture(scope="module")
def clock() -> Clock:
    return Clock()


@pytest.fixture(scope="module")
def client(runs_dir, clock):
    cfg = load_config(None)
    creds = Credentials(OperatorConfig(name=n, role=ROLES[n], token_sha256=token_sha256(t))
                        for n, t in TOKENS.items())
    app = create_app(lambda: BenchService(cfg, sim=True, runs_dir=str(runs_dir)),
                     credentials=creds, lease_timeout_s=60.0, clock=clock)
    with TestClient(app, base_url="http://127.0.0.1") as c:
        yield c


def _acquire(c: TestClient, name: str = "alice") -> str:
    r = c.post("/api/control/acquire", headers=auth(name))
    assert r.status_code == 200, r.text
    return r.json()["lease_id"]


def _events_since(c: TestClient, first_id: int) -> list[dict]:
    return c.get("/api/events", params={"since_id": first_id, "limit": 2000}).json()


def _last_id(c: TestClient) -> int:
    events = c.get("/api/events", params={"limit": 2000}).json()
    return events[-1]["id"] if events else 0


def _wait_state(c: TestClient, want: set[str], timeout_s: float = 20.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        s = c.get("/api/status").json()
        if s["state"] in want or time.monotonic() > deadline:
            assert s["state"] in want, f"state {s['state']} ({s['fault']!r}), wanted {want}"
            return s
        time.sleep(0.05)  # polling the API, as a browser does


# -- tokens and roles -------------------------------------------------------------------------
def test_preflight_needs_an_operator_token(client):
    assert client.post("/api/preflight", json={"preset": "moderate"}).status_code == 401
    r = client.post("/api/preflight", json={"preset": "moderate"}, headers=auth("vera"))
    assert r.status_code == 403 and "vera" in r.json()["detail"] and "viewer" in r.json()["detail"]
    r = client.post("/api/preflight", json={"preset": "moderate"}, headers=auth("alice"))
    assert r.status_code == 200 and r.json()["accepted"]


def test_viewer_token_is_refused_on_every_command_naming_the_role(client):
    for route in ("enable", "park", "stop", "reset", "control/acquire", "events/1/ack"):
        r = client.post(f"/api/{route}", headers=auth("vera"))
        assert r.status_code == 403, route
        assert "role viewer" in r.json()["detail"], route
    assert client.get("/api/status", headers=auth("vera")).json()["role"] == "viewer"
    assert client.get("/api/status", headers=auth("bob")).json()["role"] == "operator"
    assert client.get("/api/status").json()["state"] == "disabled"


# -- the lease --------------------------------------------------------------------------------
def test_lease_is_bound_to_the_credential_and_the_lease_id(client):
    lease = _acquire(client, "alice")
    assert client.get("/api/status").json()["control"]["holder"]["client"] == "alice"
    r = client.post("/api/enable", headers=auth("bob"))
    assert r.status_code == 409 and "control held by alice since" in r.json()["detail"]
    assert "lapses in 60 s" in r.json()["detail"]
    # alice's own token, but not the lease id: another tab, or a stolen token
    assert client.post("/api/enable", headers=auth("alice")).status_code == 409
    # the holder's name sent as the old X-Client header means nothing
    r = client.post("/api/enable", headers=auth("alice", **{"X-Client": "alice"}))
    assert r.status_code == 409 and "held by alice" in r.json()["detail"]
    r = client.post("/api/enable", headers=auth("bob", lease))  # bob with alice's lease id
    assert r.status_code == 409
    assert client.post("/api/control/acquire", headers=auth("alice")).status_code == 409
    assert client.app.state.service.rt.safety.state.value == "disabled"
    r = client.post("/api/enable", headers=auth("alice", lease))
    assert r.status_code == 200 and r.json()["who"] == "alice"
    _wait_state(client, {"parked"})


def test_no_command_takes_a_free_lease(client):
    r = client.post("/api/enable", headers=auth("bob"))
    assert r.status_code == 409 and "acquire control first" in r.json()["detail"]
    assert client.get("/api/control").json()["holder"] is None
    assert client.app.state.service.rt.safety.state.value == "disabled"


def test_the_lease_id_is_only_in_the_acquire_reply(client):
    lease = _acquire(client, "alice")
    client.post("/api/control/renew", headers=auth("alice", lease))
    client.post("/api/enable", headers=auth("bob"))
    bodies = [client.get(p, headers=auth("alice")).text
              for p in ("/api/status", "/api/events", "/api/control", "/openapi.json")]
    bodies.append(client.post("/api/control/renew", headers=auth("alice", lease)).text)
    assert not any(lease in b for b in bodies)


def test_release_needs_the_lease_and_frees_it(client):
    lease = _acquire(client, "alice")
    assert client.post("/api/control/release", headers=auth("alice")).status_code == 409
    assert client.post("/api/control/release", headers=auth("bob")).status_code == 409
    r = client.post("/api/control/release", headers=auth("alice", lease))
    assert r.status_code == 200 and r.json()["holder"] is None
    r = client.post("/api/enable", headers=auth("alice", lease))  # the old id after release
    assert r.status_code == 409 and r.json()["detail"].startswith("control lapsed")
    assert _acquire(client, "bob")


def test_lease_lapses_without_activity_and_the_lapse_is_logged_once(client, clock):
    first = _last_id(client)
    lease = _acquire(client, "alice")
    clock.now_s += 50
    assert client.post("/api/control/renew", headers=auth("alice", lease)).status_code == 200
    clock.now_s += 50  # 100 s after acquiring, 50 s after the renewal: still held
    assert client.get("/api/control").json()["holder"]["client"] == "alice"
    clock.now_s += 11
    assert client.get("/api/control").json()["holder"] is None
    assert client.get("/api/status").json()["control"]["holder"] is None
    r = client.post("/api/enable", headers=auth("alice", lease))
    assert r.status_code == 409 and r.json()["detail"].startswith("control lapsed")
    lapses = [e for e in _events_since(client, first) if "lapsed after" in e["text"]]
    assert len(lapses) == 1 and lapses[0]["who"] == "alice" and lapses[0]["kind"] == "control"
    assert _acquire(client, "bob")


def test_renewals_are_not_events_but_acquisitions_are(client):
    first = _last_id(client)
    lease = _acquire(client, "alice")
    for _ in range(3):
        assert client.post("/api/control/renew", headers=auth("alice", lease)).status_code == 200
    # acquiring again with the lease id renews it: same id, no new event
    r = client.post("/api/control/acquire", headers=auth("alice", lease))
    assert r.status_code == 200 and r.json()["lease_id"] == lease
    events = _events_since(client, first)
    assert [e["text"] for e in events] == ["control taken by alice"]


def test_an_hour_of_renewals_every_15_s_is_one_event(client, clock):
    """The page renews every 15 s: over a simulated hour (240 renewals, by renew and by
    acquire with the lease id) the log gains one "control taken", and the release."""
    first = _last_id(client)
    lease = _acquire(client, "alice")
    for n in range(240):
        clock.now_s += 15
        if n % 2:
            r = client.post("/api/control/renew", headers=auth("alice", lease))
        else:
            r = client.post("/api/control/acquire", headers=auth("alice", lease))
            assert r.json()["lease_id"] == lease
        assert r.status_code == 200, r.text
    assert client.post("/api/control/release", headers=auth("alice", lease)).status_code == 200
    assert [e["text"] for e in _events_since(client, first)] == [
        "control taken by alice", "control released by alice"]


def test_a_flood_of_refusals_never_pushes_an_alarm_out(client):
    """2500 refused commands (routine warnings) after an e-stop: the e-stop alarm is still
    listed under ``severity=alarm`` and can be acknowledged; refusals are events too."""
    assert client.post("/api/estop").status_code == 200
    alarm = client.get("/api/events", params={"severity": "alarm", "limit": 1}).json()[-1]
    assert alarm["text"].startswith("emergency stop by anonymous")
    events = client.app.state.service.events
    for n in range(2500):  # what 2500 refused requests add (one HTTP refusal checked below)
        events.add("refused", f"POST /api/enable refused (409) #{n}", who="bob", severity="warning")
    assert client.post("/api/enable", headers=auth("bob")).status_code == 409
    everything = client.get("/api/events", params={"limit": 2000}).json()
    assert everything[-1]["kind"] == "refused" and alarm["id"] not in {e["id"] for e in everything}
    alarms = client.get("/api/events", params={"severity": "alarm", "limit": 2000}).json()
    assert alarm["id"] in {e["id"] for e in alarms}
    assert all(e["severity"] == "alarm" or e["needs_ack"] for e in alarms)
    warnings = client.get("/api/events", params={"severity": "warning", "limit": 5}).json()
    assert len(warnings) == 5 and all(e["severity"] == "warning" for e in warnings)
    r = client.post(f"/api/events/{alarm['id']}/ack", headers=auth("alice"))
    assert r.status_code == 200 and r.json()["acked_by"] == "alice"
    r = client.get("/api/events", params={"severity": "loud"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "severity"]


# -- the e-stop and the Origin check ------------------------------------------------------------
def test_estop_needs_no_token_and_is_logged_with_who_and_where(client):
    lease = _acquire(client, "alice")
    assert client.post("/api/enable", headers=auth("alice", lease)).status_code == 200
    _wait_state(client, {"parked"})
    first = _last_id(client)
    r = client.post("/api/estop")
    assert r.status_code == 200 and r.json()["state"] == "fault" and r.json()["who"] == "anonymous"
    stops = [e for e in _events_since(client, first) if e["kind"] == "estop"]
    host = WHERE.rsplit(":", 1)[0]       # the host: each request's port would split a burst
    assert len(stops) == 1 and stops[0]["who"] == "anonymous"
    assert stops[0]["text"] == f"emergency stop by anonymous from {host}", stops[0]
    # with a token it is named after its operator (even a viewer may stop the bench)
    r = client.post("/api/estop", headers=auth("vera"))
    assert r.status_code == 200 and r.json()["who"] == "vera"


def test_foreign_origin_is_refused_on_every_state_changing_route(client):
    first = _last_id(client)
    evil = {"Origin": "http://evil.example"}
    r = client.post("/api/estop", headers=evil)
    assert r.status_code == 403 and "evil.example" in r.json()["detail"]
    assert client.post("/api/control/acquire", headers=auth("alice", **evil)).status_code == 403
    assert client.get("/api/control").json()["holder"] is None
    assert client.app.state.service.rt.safety.state.value == "disabled"
    # the TestClient's server is http://127.0.0.1 (port 80): the same host on another port
    # or scheme is another origin (a page served by any local program)
    for other in ("http://127.0.0.1:8000", "https://127.0.0.1", "http://localhost:81"):
        r = client.post("/api/estop", headers={"Origin": other})
        assert r.status_code == 403 and other in r.json()["detail"], other
        assert "http port 80" in r.json()["detail"]
    assert client.post("/api/estop", headers={"Origin": "http://127.0.0.1"}).status_code == 200
    assert client.post("/api/estop", headers={"Origin": "http://localhost:80"}).status_code == 200
    refused = [e for e in _events_since(client, first) if e["kind"] == "refused"]
    assert len(refused) == 5 and all("evil.example" in e["text"] for e in refused[:2])


# -- the audit ----------------------------------------------------------------------------------
def test_every_refused_command_is_an_event_with_who_where_and_why(client):
    lease = _acquire(client, "alice")
    first = _last_id(client)
    tries = [
        ("/api/enable", {}, None, 401, "anonymous", "token required"),
        ("/api/enable", {"Authorization": "Bearer nope"}, None, 403, "anonymous", "unknown"),
        ("/api/enable", auth("vera"), None, 403, "vera", "role viewer"),
        ("/api/enable", auth("bob"), None, 409, "bob", "held by alice"),
        ("/api/park", auth("alice", lease), None, 409, "alice", "park"),  # not while disabled
        ("/api/start", auth("alice", lease), {"preset": "stormy"}, 422, "alice", "stormy"),
    ]
    for path, headers, body, status, _, _ in tries:
        assert client.post(path, headers=headers, json=body).status_code == status, path
    refused = [e for e in _events_since(client, first) if e["kind"] == "refused" and WHERE in e["text"]]
    assert len(refused) == len(tries)
    for event, (path, _, _, status, who, why) in zip(refused, tries):
        assert event["who"] == who and f"POST {path} refused ({status})" in event["text"]
        assert why in event["text"], (event["text"], why)


def test_the_token_never_appears_in_status_events_or_runs(client, runs_dir):
    lease = _acquire(client, "alice")
    client.post("/api/enable", headers={"Authorization": f"Bearer {TOKENS['alice']}x"})
    run = client.get(f"/api/runs/{_play_short(client, lease)}").json()
    assert run["manifest"]["operator"] == "alice"
    texts = [client.get(p, headers=auth("alice")).text for p in ("/api/status", "/api/events")]
    texts.append(str(run))
    files = [p for p in Path(runs_dir).rglob("*") if p.is_file()]
    assert files, "nothing was recorded"
    for token in TOKENS.values():
        assert not any(token in t for t in texts)
        assert not any(token.encode() in p.read_bytes() for p in files), token


# -- credentials from files, and `bench serve` ------------------------------------------------
def _private(path: Path, text: str, mode: int = 0o600) -> Path:
    path.write_text(text)
    path.chmod(mode)
    return path


def test_token_file_operators_are_read_and_a_readable_file_refused(tmp_path):
    line = f"carol operator {token_sha256('carol-token')}\n# a comment\n\nvic viewer {'0' * 64}\n"
    f = _private(tmp_path / "operators", line)
    ops = configured_operators(SecurityConfig(token_file="operators"), tmp_path)
    creds = Credentials(ops)
    assert creds.identify("carol-token").name == "carol" and creds.identify("carol") is None
    f.chmod(0o644)
    with pytest.raises(ConfigError, match=r"operators: mode 0644 lets other users read it"):
        configured_operators(SecurityConfig(token_file=str(f)), tmp_path)
    _private(f, "carol boss " + "0" * 64)
    with pytest.raises(ConfigError, match=r"operators:1: .*viewer, operator"):
        configured_operators(SecurityConfig(token_file=str(f)), tmp_path)
    with pytest.raises(ConfigError, match="same token"):
        Credentials([OperatorConfig(name="a", token_sha256="1" * 64),
                     OperatorConfig(name="b", token_sha256="1" * 64)])


def _serve(*args: str) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if k != "SEABENCH_TOKEN"}
    return subprocess.Popen([sys.executable, "-m", "seabench.bench.cli.main", "serve", *args],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, cwd=ROOT, env=env)


def test_hash_token_and_refused_token_files(tmp_path):
    p = _serve("--hash-token")
    out, _ = p.communicate("s3cret\n", timeout=60)
    assert p.returncode == 0 and out.strip() == token_sha256("s3cret")
    loose = _private(tmp_path / "token", "s3cret\n", 0o640)
    p = _serve("--sim", "--port", "0", "--token-file", str(loose))
    out, _ = p.communicate(timeout=60)
    assert p.returncode == 2 and f"{loose}: mode 0640" in out and "s3cret" not in out


def test_serve_with_a_token_file_keeps_it_out_of_cmdline_environ_and_output(tmp_path):
    token = "file-only-token-" + os.urandom(8).hex()
    f = _private(tmp_path / "token", token + "\n")
    proc = _serve("--sim", "--port", "0", "--token-file", str(f), "--runs-dir", str(tmp_path))
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(x) for x in proc.stdout], daemon=True).start()
    seen: list[str] = []
    try:
        deadline = time.monotonic() + 60
        while not any(x.startswith("operators:") for x in seen) and time.monotonic() < deadline:
            try:
                seen.append(lines.get(timeout=1))
            except queue.Empty:
                assert proc.poll() is None, "".join(seen)
        assert any(re.match(r"operators: \S+ \(operator\)$", x) for x in seen), "".join(seen)
        proc_dir = Path(f"/proc/{proc.pid}")
        cmdline, environ = (proc_dir / "cmdline").read_bytes(), (proc_dir / "environ").read_bytes()
        assert str(f).encode() in cmdline  # the right process
        assert token.encode() not in cmdline and token.encode() not in environ
        # refusals and the tokenless e-stop reach the terminal and RUNS_DIR/events.log
        port = next(re.search(r"http://127\.0\.0\.1:(\d+)/", x) for x in seen
                    if "seabench dashboard:" in x).group(1)
        for path, want in (("/api/preflight", 401), ("/api/estop", 200)):
            request = urllib.request.Request(f"http://127.0.0.1:{port}{path}", method="POST",
                                             data=b"{}", headers={"Content-Type": "application/json"})
            try:
                status = urllib.request.urlopen(request, timeout=30).status
            except urllib.error.HTTPError as err:
                status = err.code
            assert status == want, (path, status)
        log_file = tmp_path / "events.log"
        deadline = time.monotonic() + 10
        while "emergency stop by anonymous" not in (log_file.read_text() if log_file.exists()
                                                    else "") and time.monotonic() < deadline:
            time.sleep(0.1)
        logged = log_file.read_text()
        assert "POST /api/preflight refused (401) for anonymous from 127.0.0.1" in logged, logged
        assert "emergency stop by anonymous from 127.0.0.1" in logged, logged
        deadline = time.monotonic() + 10  # the terminal line, as the reader thread gets it
        while not any("emergency stop by anonymous" in x for x in seen) \
                and time.monotonic() < deadline:
            try:
                seen.append(lines.get(timeout=0.5))
            except queue.Empty:
                pass
        assert any("emergency stop by anonymous" in x for x in seen), "".join(seen)
        assert not any(token in x for x in seen) and token not in logged
    finally:
        proc.terminate()
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def test_token_on_the_command_line_warns():
    p = _serve("--sim", "--token", "t0ken", "--token-file", "/nonexistent")
    out, _ = p.communicate(timeout=60)
    assert re.search(r"WARNING: a token on the command line is visible .*/proc/PID/cmdline", out)
    assert p.returncode == 2 and "not both" in out


# -- the e-stop does not wait for the shared thread pool (F2) ---------------------------------
def test_estop_answers_while_the_shared_thread_pool_is_full(client):
    """Every token of AnyIO's default thread limiter (the pool sync routes and dependencies
    wait in) is held, provably: a sync read then waits, and the e-stop still answers."""
    portal = client.portal
    limiter = portal.call(anyio.to_thread.current_default_thread_limiter)
    release = threading.Event()
    holders = [portal.start_task_soon(anyio.to_thread.run_sync, release.wait)
               for _ in range(int(limiter.total_tokens))]
    answers: dict[str, object] = {}

    def ask(name: str, fn) -> None:
        answers[name] = fn()
    read = threading.Thread(target=ask, args=("read", lambda: client.get("/api/control")))
    stop = threading.Thread(target=ask, args=("estop", lambda: client.post("/api/estop")))
    try:
        deadline = time.monotonic() + 30
        while portal.call(lambda: limiter.borrowed_tokens) < limiter.total_tokens:
            assert time.monotonic() < deadline, "the pool did not fill"
            time.sleep(0.01)
        read.start()
        stop.start()
        stop.join(60)
        estop_done, read_waiting = not stop.is_alive(), read.is_alive()
        full = portal.call(lambda: limiter.borrowed_tokens) == limiter.total_tokens
    finally:
        release.set()
        for h in holders:
            h.result(30)
        for t in (read, stop):
            if t.ident is not None:
                t.join(60)
    assert estop_done and full and read_waiting, (estop_done, full, read_waiting)
    assert answers["estop"].status_code == 200 and answers["estop"].json()["state"] == "fault"
    assert answers["read"].status_code == 200  # the read got its thread once the pool freed


def _a_run(c: TestClient) -> str:
    runs = c.get("/api/runs").json()
    if runs:
        return runs[0]["run_id"]
    return _play_short(c, _acquire(c, "alice"))


def _play_short(c: TestClient, lease: str) -> str:
    """Enable, play SHORT as alice (who holds ``lease``) to Parked; the run id."""
    r = c.post("/api/enable", headers=auth("alice", lease))
    assert r.status_code == 200, r.text
    _wait_state(c, {"parked"})
    r = c.post("/api/start", json=SHORT, headers=auth("alice", lease))
    assert r.status_code == 200, r.text
    _wait_state(c, {"running", "tapering_out"})
    _wait_state(c, {"parked"})
    c.app.state.service.flush_records()
    return r.json()["detail"]["run_id"]


def test_csv_exports_at_once_are_bounded_with_a_503_naming_the_bound(client):
    run_id = _a_run(client)
    slots = client.app.state.exports  # as if MAX_EXPORTS long exports were converting
    refused_before = client.get("/api/status").json()["web"]["csv_exports_refused"]
    taken = 0
    while slots.acquire(blocking=False):
        taken += 1
    try:
        r = client.get(f"/api/runs/{run_id}/csv")
        assert r.status_code == 503 and r.headers["retry-after"]
        assert r.json()["detail"] == (f"busy: {taken} CSV exports running (at most {taken} at "
                                      "once); try again shortly")
        assert client.get(f"/api/runs/{run_id}/csv").status_code == 503
        # counted in the status, where an operator sees a dashboard refusing exports
        assert client.get("/api/status").json()["web"]["csv_exports_refused"] == \
            refused_before + 2
    finally:
        for _ in range(taken):
            slots.release()
    r = client.get(f"/api/runs/{run_id}/csv")
    assert r.status_code == 200 and r.text.startswith("seq,t_s")
    assert client.get(f"/api/runs/{run_id}/csv").status_code == 200  # every slot given back


# -- request bodies are capped before they are read (F4, F5) ----------------------------------
LIMIT = body_limit_bytes(LimitsConfig())


def test_the_body_limit_is_the_profile_limit_capped_by_the_engine_message():
    limits = LimitsConfig()
    assert LIMIT == min(limits.max_profile_bytes + limits.max_profile_rows + 64 * 1024,
                        MAX_MESSAGE_BYTES) == MAX_MESSAGE_BYTES
    small = LimitsConfig(max_profile_bytes=1_000_000, max_profile_rows=10_000)
    assert body_limit_bytes(small) == 1_000_000 + 10_000 + 64 * 1024


def test_a_body_without_an_operator_token_is_capped_small(client):
    body = b'{"profile_csv": "' + b"a" * 100_000 + b'"}'
    for headers in ({}, auth("vera"), {"Authorization": "Bearer nope"}):
        r = client.post("/api/preflight", content=body,
                        headers={**headers, "Content-Type": "application/json"})
        assert r.status_code == 413, r.text
        assert r.json()["limit_bytes"] == ANONYMOUS_BODY_BYTES
        detail = r.json()["detail"]
        assert f"{len(body)} bytes exceeds the limit without an operator's token" in detail
        assert f"{ANONYMOUS_BODY_BYTES} bytes" in detail
    # the e-stop takes no body: a tokenless client needs none
    assert client.post("/api/estop").status_code == 200


def test_an_operators_body_over_the_limit_is_413_and_a_streamed_one_is_cut_off(client):
    first = _last_id(client)
    refused_before = client.get("/api/status").json()["web"]["bodies_refused"]
    over = b'{"profile_csv": "' + b"a" * LIMIT + b'"}'
    r = client.post("/api/preflight", content=over,
                    headers=auth("alice", **{"Content-Type": "application/json"}))
    assert r.status_code == 413 and r.json()["limit_bytes"] == LIMIT
    assert f"{len(over)} bytes exceeds the request body limit: {LIMIT} bytes" in r.json()["detail"]

    def chunks():  # no Content-Length: counted as it arrives (TestClient reads it all first:
        for _ in range(12):  # that nothing more is read is shown over a socket, below)
            yield b"a" * (1024 * 1024)
    r = client.post("/api/preflight", content=chunks(),
                    headers=auth("alice", **{"Content-Type": "application/json"}))
    assert r.status_code == 413, r.text
    assert f"exceeds the request body limit: {LIMIT} bytes (stopped reading" in r.json()["detail"]
    refused = [e for e in _events_since(client, first) if e["kind"] == "refused"]
    assert [e["who"] for e in refused] == ["anonymous", "anonymous"]  # no token was looked at
    assert all("POST /api/preflight refused (413)" in e["text"] for e in refused)
    assert client.get("/api/status").json()["web"]["bodies_refused"] == refused_before + 2


def test_a_motion_that_outgrows_the_engine_message_is_413_naming_that_limit(client):
    """4 MB of "é" is 12 MB as the engine's JSON (``\\u00e9``): over MAX_MESSAGE_BYTES,
    which broke the engine connection (an opaque 500); now refused before it is sent."""
    csv = "t_s,surge_mm,sway_mm,heave_mm,roll_deg,pitch_deg,yaw_deg\n" + "é" * 2_000_000
    for route in ("/api/preflight", "/api/start"):
        r = client.post(route, json={"profile_csv": csv}, headers=auth("alice", "x"))
        if route == "/api/start":  # the lease comes first
            lease = _acquire(client, "alice")
            r = client.post(route, json={"profile_csv": csv}, headers=auth("alice", lease))
        assert r.status_code == 413, (route, r.text)
        assert f"over the engine's message limit of {MAX_MESSAGE_BYTES} bytes" in r.json()["detail"]
    assert client.app.state.service.rt.safety.state.value == "disabled"


# -- error replies hold no server paths and no body (F8) --------------------------------------
ABS = re.compile(r"(?<![\w.:/])/(tmp|home|work|run|var|usr|etc)/")


def test_error_replies_name_folders_not_server_paths(client, runs_dir):
    r = client.get("/api/runs/no-such-run")  # "no run matching ... in RUNS_DIR"
    assert r.status_code == 404
    assert str(runs_dir) not in r.text and not ABS.search(r.text), r.text
    assert f"in {Path(runs_dir).name}/" in r.json()["detail"]
    r = client.post("/api/preflight", json={"profile": "nothere"}, headers=auth("alice"))
    assert r.status_code == 422 and "nothere" in r.json()["detail"], r.text
    assert str(ROOT) not in r.text and not ABS.search(r.text), r.text
    # the app's own routes are not taken for paths
    r = client.post("/api/enable", headers=auth("alice"))
    assert "(POST /api/control/acquire)" in r.json()["detail"]


def test_a_validation_error_never_echoes_the_body(client):
    secret = "pasted-secret-" + os.urandom(6).hex()
    for body in ({"preset": "moderate", "taper_s": secret}, {"bogus": secret},
                 {"regular": {"heave_mm": secret}}):
        r = client.post("/api/preflight", json=body, headers=auth("alice"))
        assert r.status_code == 422 and secret not in r.text, r.text
        for issue in r.json()["detail"]:
            assert set(issue) <= {"type", "loc", "msg"} and issue["msg"]


# -- the dashboard on uvicorn, over its engine (F4, F5, F9) -----------------------------------
SERVED_TOKEN = "served-security-token"
served = serve_fixture(SERVED_TOKEN)


def _raw(url: str, head: bytes, body: bytes = b"", more=None, timeout_s: float = 30) -> bytes:
    """One HTTP/1.1 exchange on a socket, so a test can lie about Content-Length or
    stream a chunked body; ``more()`` yields chunks until the reply comes."""
    host, port = urlsplit(url).hostname, urlsplit(url).port
    with socket.create_connection((host, port), timeout=timeout_s) as sock:
        sock.sendall(head + body)
        sock.setblocking(False)
        reply = b""
        deadline = time.monotonic() + timeout_s
        for chunk in (more() if more else iter(())):
            try:
                reply += sock.recv(65536)
            except BlockingIOError:
                pass
            if reply or time.monotonic() > deadline:
                break
            try:
                sock.sendall(chunk)
            except (BlockingIOError, BrokenPipeError, ConnectionResetError):
                break
        sock.setblocking(True)
        while b"\r\n\r\n" not in reply or not reply.endswith(b"}"):
            data = sock.recv(65536)
            if not data:
                break
            reply += data
    return reply


def test_served_a_huge_content_length_is_refused_at_once_unread(served):
    head = (b"POST /api/preflight HTTP/1.1\r\nHost: 127.0.0.1\r\n"
            b"Content-Type: application/json\r\nContent-Length: 300000000\r\n\r\n")
    reply = _raw(served, head, b'{"profile_csv": "aaaa')
    assert reply.startswith(b"HTTP/1.1 413 "), reply[:300]
    assert b"300000000 bytes exceeds the limit without an operator's token" in reply
    token = f"Authorization: Bearer {SERVED_TOKEN}\r\n".encode()
    reply = _raw(served, head.replace(b"Host:", token + b"Host:"), b'{"profile_csv": "aaaa')
    assert reply.startswith(b"HTTP/1.1 413 ") and f"{LIMIT} bytes".encode() in reply, reply


def test_served_a_chunked_body_is_cut_off_once_over_the_limit(served):
    head = (b"POST /api/preflight HTTP/1.1\r\nHost: 127.0.0.1\r\n"
            b"Content-Type: application/json\r\nTransfer-Encoding: chunked\r\n\r\n")
    sent = []

    def chunks():
        while len(sent) < 4096:  # 256 MiB if nothing stopped it
            sent.append(1)
            yield b"10000\r\n" + b"a" * 0x10000 + b"\r\n"
    reply = _raw(served, head, more=chunks)
    assert reply.startswith(b"HTTP/1.1 413 ") and b"stopped reading" in reply, reply[:300]
    assert len(sent) < 4096


def test_served_non_ascii_profile_is_413_not_an_opaque_500(served):
    csv = "t_s,surge_mm,sway_mm,heave_mm,roll_deg,pitch_deg,yaw_deg\n" + "é" * 2_000_000
    r = httpx.post(served + "api/preflight", json={"profile_csv": csv}, timeout=60,
                   headers={"Authorization": f"Bearer {SERVED_TOKEN}"})
    assert r.status_code == 413 and str(MAX_MESSAGE_BYTES) in r.json()["detail"], r.text
    r = httpx.post(served + "api/preflight", json={"preset": "moderate"}, timeout=60,
                   headers={"Authorization": f"Bearer {SERVED_TOKEN}"})
    assert r.status_code == 200 and r.json()["accepted"]  # the engine connection is fine


def test_served_origin_must_match_the_served_port(served):
    port = urlsplit(served).port
    for origin, want in ((f"http://127.0.0.1:{port}", 200), (f"http://localhost:{port}", 200),
                         (f"http://127.0.0.1:{port + 1}", 403), ("http://localhost", 403),
                         (f"https://127.0.0.1:{port}", 403)):
        r = httpx.post(served + "api/estop", headers={"Origin": origin}, timeout=30)
        assert r.status_code == want, (origin, r.text)
    ws = served.replace("http://", "ws://") + "ws/telemetry"
    with pytest.raises(websockets.exceptions.InvalidStatus):
        with websockets.sync.client.connect(ws, origin=f"http://127.0.0.1:{port + 1}",
                                            open_timeout=30):
            pass
    with websockets.sync.client.connect(ws, origin=f"http://127.0.0.1:{port}",
                                        open_timeout=30) as conn:
        assert "state" in conn.recv(timeout=30)


def test_served_behind_a_reverse_proxy_its_public_origin_is_allowed_exactly(tmp_path, served):
    """``bench serve --public-origin https://bench.lab``: a TLS proxy at bench.lab forwards the
    browser's Host and Origin (``proxy_set_header Host $host``) to this plain-HTTP port. That
    origin may command and read telemetry; another host, scheme or port may not; without the
    option (``served``) the same request is refused, as before."""
    proc, url = start_serve(tmp_path, token_file(tmp_path, SERVED_TOKEN),
                            "--public-origin", "https://bench.lab")
    try:
        proxied = {"Host": "bench.lab"}
        for origin, want in (("https://bench.lab", 200), ("https://bench.lab:443", 200),
                             ("https://evil.lab", 403), ("http://bench.lab", 403),
                             ("https://bench.lab:8443", 403)):
            r = httpx.post(url + "api/estop", headers={**proxied, "Origin": origin}, timeout=30)
            assert r.status_code == want, (origin, r.text)
        assert httpx.get(url + "api/status", headers=proxied, timeout=30).status_code == 200
        def proxied_ws(origin: str):  # Host: bench.lab, on this server's socket
            sock = socket.create_connection((urlsplit(url).hostname, urlsplit(url).port), 30)
            return websockets.sync.client.connect("ws://bench.lab/ws/telemetry", sock=sock,
                                                  origin=origin, open_timeout=30)
        with proxied_ws("https://bench.lab") as conn:
            assert "state" in conn.recv(timeout=30)
        with pytest.raises(websockets.exceptions.InvalidStatus, match="HTTP 403"):
            with proxied_ws("https://evil.lab"):
                pass
    finally:
        stop_serve(proc)
    r = httpx.post(served + "api/estop", headers={"Origin": "https://bench.lab"}, timeout=30)
    assert r.status_code == 403, r.text
    r = httpx.get(served + "api/status", headers={"Host": "bench.lab"}, timeout=30)
    assert r.status_code == 400, r.text   # an unknown Host


def test_a_public_origin_is_checked_where_it_is_given(tmp_path):
    from seabench.bench.config import parse_origin

    assert parse_origin("https://Bench.Lab") == ("https", "bench.lab", 443)
    assert parse_origin("http://10.0.0.5:8080/") == ("http", "10.0.0.5", 8080)
    for bad in ("ftp://x", "bench.lab", "https://bench.lab/dash", "https://u@bench.lab",
                "https://bench.lab:x"):
        with pytest.raises(ValueError, match="wants http://HOST"):
            parse_origin(bad)
    r = subprocess.run([sys.executable, "-m", "seabench.bench.cli.main", "serve", "--sim",
                        "--public-origin", "https://bench.lab/dash"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "argument --public-origin: 'https://bench.lab/dash': an origin " \
        "has no path" in r.stderr, r.stderr
    toml = tmp_path / "bench.toml"
    toml.write_text((Path(__file__).resolve().parents[1] / "config" / "bench.sim.toml").read_text()
                    + '\n[security]\npublic_origins = ["https://bench.lab", "bench.lab"]\n')
    with pytest.raises(ConfigError, match=r"public_origins.*'bench.lab': wants http://HOST"):
        load_config(str(toml))



    proc, url = start_serve(tmp_path, token_file(tmp_path, SERVED_TOKEN))
    try:
        info = read_runtime_file(tmp_path)
        assert info is not None
        os.kill(info.pid, signal.SIGKILL)
        deadline = time.monotonic() + 30
        while (r := httpx.get(url + "api/status", timeout=30)).status_code == 200:
            assert time.monotonic() < deadline, "the status still answers"
            time.sleep(0.2)
        assert r.status_code == 503, r.text
        assert r.json()["detail"].startswith("the bench engine failed: "), r.text
        assert not ABS.search(r.text) and str(tmp_path) not in r.text, r.text
    finally:
        stop_serve(proc)
