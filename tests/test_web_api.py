"""The dashboard's JSON API on the real stack: a real-time simulated bench (wire timing on) in
the service's own thread, driven through FastAPI's TestClient. One bench for the module; each
test leaves it Disabled or Parked with no run recording."""
from __future__ import annotations

import time

import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from seabench.bench.store.catalog import Catalog
from seabench.bench.config import load_config
from seabench.bench.engine.service import BenchService
from helpers.webbench import disabled_and_free  # noqa: F401 - autouse: the bench back to Disabled
from seabench.bench.config import OperatorConfig
from seabench.web.app import create_app
from seabench.web.security import ControlLease, Credentials, LeaseHeld, NoLease, token_sha256

TOKEN = "test-operator-token"
BOB_TOKEN = "test-operator-token-bob"
SHORT = {"preset": "moderate", "duration_s": 3, "taper_s": 1}
WS_URL = "ws://127.0.0.1:8000/ws/telemetry"  # the page http://127.0.0.1:8000/
BOB = {"Authorization": f"Bearer {BOB_TOKEN}"}


@pytest.fixture(scope="module")
def runs_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("runs")


@pytest.fixture(scope="module")
def client(runs_dir):
    cfg = load_config(None)
    creds = Credentials([OperatorConfig(name="alice", token_sha256=token_sha256(TOKEN)),
                         OperatorConfig(name="bob", token_sha256=token_sha256(BOB_TOKEN))])
    app = create_app(lambda: BenchService(cfg, sim=True, runs_dir=str(runs_dir)),
                     credentials=creds)
    with TestClient(app, base_url="http://127.0.0.1") as c:
        yield c


@pytest.fixture
def service(client) -> BenchService:
    return client.app.state.service


@pytest.fixture
def alice(client) -> dict[str, str]:
    """alice's token and the control lease she acquired, as request headers."""
    headers = {"Authorization": f"Bearer {TOKEN}"}
    r = client.post("/api/control/acquire", headers=headers)
    assert r.status_code == 200, r.text
    return {**headers, "X-Lease": r.json()["lease_id"]}


def _wait_state(c: TestClient, want: set[str], timeout_s: float = 15.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        s = c.get("/api/status").json()
        if s["state"] in want or time.monotonic() > deadline:
            assert s["state"] in want, f"state {s['state']} (fault {s['fault']!r}), wanted {want}"
            return s
        time.sleep(0.05)  # polling the API, as a browser does: no event to wait on over HTTP


def _parked(c: TestClient, headers: dict[str, str]) -> None:
    assert c.post("/api/enable", headers=headers).status_code == 200
    _wait_state(c, {"parked"})


def test_viewer_reads_status(client, alice):
    r = client.get("/api/status")
    assert r.status_code == 200
    s = r.json()
    assert s["role"] == "viewer" and s["state"] == "disabled" and s["simulated"]
    assert [leg["name"] for leg in s["legs"]] == [f"leg{i}" for i in range(1, 7)]
    assert all(leg["alarm_code"] == 0 and leg["alarm"] == "no alarm" for leg in s["legs"])
    assert s["strain"]["allowable_tension_mpa"] == 50.53
    assert s["strain"]["allowable_compression_mpa"] == 90.6
    assert set(s["devices"]) == {"legs-a", "legs-b", "legs-c", "aux"}
    leg1 = s["devices"]["legs-a"]["devices"]["leg1"]
    assert leg1["latency_p50_ms"] > 0 and leg1["healthy"] and leg1["timeouts"] == 0
    assert s["lifting_end"]["displacement_mm"] is not None
    assert client.get("/api/status", headers=alice).json()["role"] == "operator"
    assert client.get("/api/status", headers=alice).json()["you"] == "alice"


@pytest.mark.parametrize("route", ["enable", "start", "stop", "park", "reset", "preflight"])
def test_control_needs_the_token(client, service, route):
    body = SHORT if route == "start" else None
    r = client.post(f"/api/{route}", json=body)
    assert r.status_code == 401 and "token" in r.json()["detail"]
    r = client.post(f"/api/{route}", json=body, headers={"Authorization": "Bearer wrong"})
    assert r.status_code == 403
    assert service.rt.safety.state.value == "disabled"


def test_estop_needs_no_token(client, service):
    r = client.post("/api/estop")
    assert r.status_code == 200 and r.json()["state"] == "fault" and r.json()["who"] == "anonymous"


def test_a_burst_of_estops_is_one_alarm_with_its_count(client, service):
    """30 e-stops: the repeated fault transition is one alarm entry counting them, so the
    alarms before it stay in the kept list; the API carries the count, the last time and who."""
    for _ in range(30):
        assert client.post("/api/estop").status_code == 200
    alarms = client.get("/api/events", params={"severity": "alarm"}).json()
    repeated = [e for e in alarms if e["text"] == "fault → fault: emergency stop requested"]
    assert len(repeated) == 1, [e["text"] for e in alarms][-10:]
    [e] = repeated
    assert e["repeats"] >= 28 and e["last_utc"] >= e["utc"] and e["last_who"] == "anonymous"


def test_openapi_documents_every_route(client):
    paths = client.get("/openapi.json").json()["paths"]
    for p in ("/api/status", "/api/enable", "/api/start", "/api/preflight", "/api/stop",
              "/api/park", "/api/estop", "/api/reset", "/api/runs", "/api/runs/{run_id}",
              "/api/runs/{run_id}/csv", "/api/events", "/api/events/{event_id}/ack",
              "/api/campaigns", "/api/control/acquire", "/api/control/renew",
              "/api/control/release"):
        assert p in paths, p
    assert "StartRequest" in client.get("/openapi.json").json()["components"]["schemas"]


def test_foreign_host_header_is_rejected(client):
    assert client.get("/api/status", headers={"Host": "evil.example"}).status_code == 400
    assert client.get("/api/status", headers={"Host": "localhost:8000"}).status_code == 200


@pytest.mark.parametrize("origin", ["http://evil.example", "http://127.0.0.1:9999",
                                    "http://127.0.0.1", "https://127.0.0.1:8000"])
def test_websocket_rejects_foreign_origin(client, origin):
    """A foreign host, or this host on another port or scheme (another local program's page)."""
    with pytest.raises(WebSocketDisconnect) as closed:
        with client.websocket_connect(WS_URL, headers={"Origin": origin}) as ws:
            ws.receive_text()
    assert closed.value.code == 1008 and "origin" in closed.value.reason


def test_telemetry_streams_new_frames_in_order(client):
    """Each frame sent is newer than the last, with the documented fields. The rate a client
    gets is a benchmark figure (``bench perf web``: telemetry Hz per client), not a test."""
    with client.websocket_connect(WS_URL, headers={"Origin": "http://127.0.0.1:8000"}) as ws:
        frames = [ws.receive_json() for _ in range(10)]
    assert {"state", "pose_cmd", "pose_meas", "legs", "lifting_end_mm", "stress_mpa"} <= \
        set(frames[-1])
    seqs = [f["seq"] for f in frames]
    assert all(b > a for a, b in zip(seqs, seqs[1:])), seqs   # never one twice, never older


def test_full_run_is_recorded_with_commands(client, service, runs_dir, alice):
    _parked(client, alice)
    r = client.post("/api/start", json=SHORT, headers=alice)
    assert r.status_code == 200, r.text
    detail = r.json()["detail"]
    assert detail["preflight"]["accepted"] and detail["run_id"]
    s = _wait_state(client, {"running", "tapering_out"})
    assert s["run_id"] == detail["run_id"]
    _wait_state(client, {"parked"}, timeout_s=20)
    service.flush_records()
    run = {r["run_id"]: r for r in client.get("/api/runs").json()}[detail["run_id"]]
    assert run["outcome"] == "completed" and run["sample_count"] > 10
    one = client.get(run["links"]["self"]).json()
    heave = one["metrics"]["dof"]["heave"]                    # metrics.json, for the page
    assert heave["unit"] == "mm" and heave["amplitude_cmd"] > 0
    commands = [e for e in one["events"] if e["kind"] == "command"]
    assert [(e["data"].get("command"), e["data"].get("who")) for e in commands][:1] == \
        [("start", "alice")]
    csv = client.get(run["links"]["csv"])
    assert csv.status_code == 200 and csv.text.startswith("seq,t_s,")
    assert client.get(f"/api/runs/{detail['run_id']}/report").status_code == 404
    assert client.get("/api/runs/..%2F..%2Fetc").status_code == 404
    assert Catalog(runs_dir).get(detail["run_id"]) is not None


def test_commands_are_logged_with_who_and_when(client, alice):
    _parked(client, alice)
    assert client.post("/api/park", headers=alice).status_code == 200
    events = client.get("/api/events").json()
    mine = [e for e in events if e["kind"] == "command" and e["who"] == "alice"]
    assert [e["text"] for e in mine][-2:] == ["enable", "park"]
    assert all(e["utc"].startswith("20") and e["wall_s"] > 0 for e in mine)


def test_start_while_faulted_is_409_with_the_reason(client, service, alice):
    assert client.post("/api/estop", headers=alice).status_code == 200
    r = client.post("/api/start", json=SHORT, headers=alice)
    assert r.status_code == 409
    assert "fault" in r.json()["detail"] and "allowed in: parked" in r.json()["detail"]
    assert r.json()["state"] == "fault"
    faults = [e for e in client.get("/api/events").json() if e["kind"] == "fault"]
    assert faults[-1]["needs_ack"] and faults[-1]["acked_by"] is None
    # a viewer may not acknowledge; the operator does
    assert client.post(f"/api/events/{faults[-1]['id']}/ack").status_code == 401
    r = client.post(f"/api/events/{faults[-1]['id']}/ack", headers=alice)
    assert r.status_code == 200 and r.json()["acked_by"] == "alice"
    assert client.post("/api/events/999999/ack", headers=alice).status_code == 404
    assert client.post("/api/reset", headers=alice).json()["state"] == "disabled"


def _twin_rpm(service: BenchService) -> list[float]:
    twins = service.rt.simbench.twins
    return [twins[name].speed_rpm for name in service.rt.leg_names]


@pytest.mark.parametrize("where", ["disabled", "parked"])
def test_out_of_envelope_motion_is_422_and_nothing_moves(client, service, where, alice):
    if where == "parked":
        _parked(client, alice)
    before = client.get("/api/status").json()
    rpm_before = _twin_rpm(service)
    body = {"motion": {"regular": {"heave_mm": 150, "heave_period_s": 6}, "duration_s": 12,
                       "taper_s": 1}}
    r = client.post("/api/start", json=body, headers=alice)
    assert r.status_code == 422
    detail = r.json()["detail"]
    assert "heave" in detail and "±100 mm" in detail and "150.0 mm" in detail and "t=" in detail
    assert "nothing was moved" in detail
    assert not r.json()["preflight"]["accepted"]
    after = client.get("/api/status").json()
    assert after["state"] == before["state"] == where and after["run_id"] is None
    assert after["pose_cmd"]["heave_mm"] == 0.0
    if where == "disabled":  # servos off: every command and every motor exactly still
        assert all(leg["speed_cmd_mm_s"] == 0.0 for leg in after["legs"])
        twins = [service.rt.simbench.twins[n] for n in service.rt.leg_names]
        assert not any(t.servo_on for t in twins)  # the drives were never switched on
        assert all(abs(a) <= abs(b) + 1e-9 for a, b in zip(_twin_rpm(service), rpm_before))
    else:  # parked: only the hold at neutral, no motion
        assert all(abs(leg["speed_cmd_mm_s"]) < 1.0 for leg in after["legs"])
    # the pre-flight route says the same without the command
    pf = client.post("/api/preflight", json=body, headers=alice).json()
    assert not pf["accepted"] and pf["violations"][0]["limit"] in (100.0, 190.0)
    assert any(v["item"] == "heave" and v["limit"] == 100.0 for v in pf["violations"])


def test_preflight_reports_worst_margin(client, alice):
    r = client.post("/api/preflight", json={"preset": "moderate"}, headers=alice)
    assert r.status_code == 200
    pf = r.json()
    assert pf["accepted"] and 0 < pf["worst"]["headroom_pct"] < 100
    assert pf["motion"]["description"] == "preset moderate"


@pytest.mark.parametrize("body, word", [
    ({"preset": "moderate", "motion": {"preset": "rough"}}, "exactly one"),
    ({"preset": "moderate", "duration_s": -3}, "duration_s"),
    ({"regular": {"heave_mm": "lots"}}, "heave_mm"),
    ({"bogus": 1}, "bogus"),
    ({"preset": "stormy"}, "unknown preset"),
    ({"regular": {"heaving_mm": 3}}, "unknown key"),
])
def test_malformed_bodies_are_422(client, body, word, alice):
    r = client.post("/api/start", json=body, headers=alice)
    assert r.status_code == 422, r.text
    assert word in str(r.json()["detail"])
    assert client.get("/api/status").json()["state"] == "disabled"


@pytest.mark.parametrize("route", ["/api/start", "/api/preflight"])
@pytest.mark.parametrize("text", ['{"campaign": NaN, "preset": "moderate"}',
                                  '{"motion": {"preset": "moderate"}, "preset": Infinity}',
                                  '{"preset": "moderate", "taper_s": NaN}'])
def test_non_finite_numbers_are_a_422_quoting_them_as_text(client, route, text, alice):
    r = client.post(route, content=text, headers={**alice, "Content-Type": "application/json"})
    assert r.status_code == 422, r.text
    assert isinstance(r.json()["detail"], list) and r.json()["detail"][0]["msg"]


def test_preflight_of_a_campaign_says_where_to_check_it(client, alice):
    r = client.post("/api/preflight", json={"campaign": "table7"}, headers=alice)
    assert r.status_code == 422 and "bench check CAMPAIGN" in r.json()["detail"][0]["msg"]


def test_control_lease_one_operator_at_a_time(client, service, alice):
    assert client.get("/api/control").json()["holder"]["client"] == "alice"
    r = client.post("/api/control/acquire", headers=BOB)
    assert r.status_code == 409 and "held by alice since" in r.json()["detail"]
    assert client.post("/api/enable", headers=BOB).status_code == 409
    assert service.rt.safety.state.value == "disabled"
    # the emergency stop never waits for the lease
    assert client.post("/api/estop", headers=BOB).json()["state"] == "fault"
    assert client.post("/api/reset", headers=alice).status_code == 200
    assert client.post("/api/control/release", headers=alice).json()["holder"] is None
    r = client.post("/api/enable", headers=BOB)  # free, but a command does not take it
    assert r.status_code == 409 and "acquire control first" in r.json()["detail"]
    r = client.post("/api/control/acquire", headers=BOB)
    assert r.status_code == 200 and r.json()["holder"]["client"] == "bob"
    assert client.post("/api/enable", headers={**BOB, "X-Lease": r.json()["lease_id"]}).status_code == 200
    assert client.post("/api/control/acquire").status_code == 401


def test_lease_lapses_after_inactivity():
    now = [1000.0]
    lapses = []
    lease = ControlLease(timeout_s=60.0, clock=lambda: now[0],
                         on_lapse=lambda who, idle_s: lapses.append((who, idle_s)))
    alice, new = lease.acquire("alice")
    assert new
    now[0] += 59.0
    with pytest.raises(LeaseHeld, match="held by alice"):
        lease.acquire("bob")
    with pytest.raises(LeaseHeld, match="held by alice"):
        lease.check("alice", None)  # alice's name without the lease id
    lease.check("alice", alice)     # activity renews it
    now[0] += 59.0
    with pytest.raises(LeaseHeld):
        lease.acquire("bob")
    now[0] += 2.0
    with pytest.raises(NoLease):
        lease.check("bob", None)
    assert lapses == [("alice", 61.0)]
    bob, new = lease.acquire("bob")
    assert new and bob != alice
    assert not lease.release("alice", alice) and lease.release("bob", bob)
    assert lapses == [("alice", 61.0)]


def test_campaigns_and_static_assets(client, alice):
    assert isinstance(client.get("/api/campaigns").json(), list)
    page = client.get("/")
    assert page.status_code == 200 and "EMERGENCY" in page.text and "cdn" not in page.text.lower()
    js = client.get("/static/vendor/plotly.min.js")
    assert js.status_code == 200 and len(js.content) > 1_000_000
    assert client.get("/static/app.js").status_code == 200
    assert client.post("/api/start", json={"campaign": "no-such-campaign"},
                       headers=alice).status_code == 422


# -- the event log's retention (bench.engine.service_views.EventLog) -----------------------------
def test_event_log_keeps_alarms_apart_from_routine_entries():
    from seabench.bench.engine.service_views import EventLog
    log = EventLog(maxlen=10, alarms_maxlen=3)
    first = log.add("fault", "leg3 alarm AL009", severity="alarm", needs_ack=True)
    for n in range(50):
        log.add("command", f"enable #{n}")
    assert len(log.list(limit=2000)) == 11  # 10 routine + the alarm
    assert [e["id"] for e in log.list(severity="alarm")] == [first["id"]]
    assert log.list(limit=3)[-1]["text"] == "enable #49"  # oldest first, the newest `limit`
    assert [e["id"] for e in log.list()] == sorted(e["id"] for e in log.list())
    assert log.unacknowledged() == 1


def test_event_log_drops_acknowledged_alarms_first():
    from seabench.bench.engine.service_views import EventLog
    log = EventLog(maxlen=10, alarms_maxlen=3)
    kept = log.add("fault", "unacknowledged", severity="alarm", needs_ack=True)
    acked = log.add("estop", "acknowledged", severity="alarm")
    log.acknowledge(acked["id"], "alice")
    for n in range(2):
        log.add("estop", f"e-stop #{n}", severity="alarm")
    texts = [e["text"] for e in log.list(severity="alarm")]
    assert texts == ["unacknowledged", "e-stop #0", "e-stop #1"]
    assert log.acknowledge(kept["id"], "bob")["acked_by"] == "bob"
    with pytest.raises(KeyError):
        log.acknowledge(acked["id"], "bob")  # dropped: no longer kept
