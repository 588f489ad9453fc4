"""A motion from a client never reaches the server's files, asks only for bounded work, and
holds only finite, physical values: through the real dashboard app on a simulated bench, and
through the planner and the pre-flight directly."""
from __future__ import annotations

import json
import threading
import time
import tracemalloc
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from seabench.bench.config import LimitsConfig, PlatformConfig, load_config
from seabench.bench.loop.motionspec import plan_motion
from seabench.bench.engine.service import BenchService
from seabench.controllers.kinematics import PlatformGeometry
from seabench.controllers.preflight import Envelope, check
from seabench.controllers.seastate import IrregularSea, RegularMotion, Tapered, to_model_scale
from seabench.drivers.errors import ConfigError
from seabench.web.app import create_app
from seabench.web.security import Credentials

ROOT = Path(__file__).resolve().parent.parent
HEADER = "t_s,surge_mm,sway_mm,heave_mm,roll_deg,pitch_deg,yaw_deg"
SECRET_FILES = ["/proc/self/cmdline", "/etc/passwd", "../config/bench.sim.toml"]


TOKEN = "bounds-test-operator-token"


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    cfg = load_config(None)
    runs = tmp_path_factory.mktemp("runs")
    app = create_app(lambda: BenchService(cfg, sim=True, runs_dir=str(runs)),
                     credentials=Credentials.single("bounds", TOKEN), lease_timeout_s=3600.0)
    with TestClient(app, base_url="http://127.0.0.1") as c:
        r = c.post("/api/control/acquire", headers={"Authorization": f"Bearer {TOKEN}"})
        assert r.status_code == 200, r.text
        c.headers.update({"Authorization": f"Bearer {TOKEN}", "X-Lease": r.json()["lease_id"]})
        yield c


def _operator(c: TestClient) -> dict[str, str]:
    """The operator's token and control lease (web.security), set on the client once."""
    return {}


def _file_lines(name: str) -> list[str]:
    """Every line (or NUL-separated field) of length >= 8 of a file the request named."""
    path = Path(name) if name.startswith("/") else (ROOT / "tests" / name).resolve()
    text = path.read_bytes().decode("utf-8", "replace")
    return [ln for ln in text.replace("\0", "\n").splitlines() if len(ln.strip()) >= 8]


def _assert_leaks_nothing(response, name: str) -> None:
    assert response.status_code == 422, response.text
    lines = _file_lines(name)
    assert lines  # the test would prove nothing on an empty file
    for line in lines:
        assert line.strip() not in response.text, f"{name} leaked: {line!r}"


@pytest.mark.parametrize("name", SECRET_FILES)
@pytest.mark.parametrize("route", ["/api/preflight", "/api/start"])
def test_a_profile_naming_a_server_file_returns_none_of_it(client, route, name):
    r = client.post(route, json={"profile": name, "duration_s": 5}, headers=_operator(client))
    _assert_leaks_nothing(r, name)


@pytest.mark.parametrize("name, file", [("/etc/passwd", "/etc/passwd"),
                                        ("../../x", "/etc/passwd"),
                                        ("../config/bench.sim", "../config/bench.sim.toml")])
def test_a_campaign_is_named_never_a_path(client, name, file):
    r = client.post("/api/start", json={"campaign": name}, headers=_operator(client))
    _assert_leaks_nothing(r, file)


def test_a_bad_csv_header_is_not_echoed(client):
    header = "secret-token-abcdef,x,y"
    r = client.post("/api/preflight", json={"profile_csv": f"{header}\n0,1,2\n"},
                    headers=_operator(client))
    assert r.status_code == 422, r.text
    assert "header must be" in r.json()["detail"]
    assert "secret-token" not in r.text


def test_a_profile_csv_from_the_body_is_played(client):
    csv = f"{HEADER}\n0,0,0,0,0,0,0\n10,0,0,5,0,0,0\n20,0,0,0,0,0,0\n"
    r = client.post("/api/preflight", json={"profile_csv": csv, "taper_s": 2},
                    headers=_operator(client))
    assert r.status_code == 200, r.text
    assert r.json()["accepted"] and r.json()["duration_s"] == pytest.approx(20.0)


@pytest.mark.parametrize("body, cap", [
    ({"preset": "moderate", "duration_s": 86400}, "duration_s: 86400 s exceeds the configured limit 14400 s"),
    ({"preset": "moderate", "cycles": 10000}, "cycles: 10000 cycles at 0.1 Hz"),
    ({"profile_csv": f"{HEADER}\n0,0,0,0,0,0,0\n2e5,0,0,1,0,0,0\n"}, "own length 200000 s exceeds"),
])
def test_unbounded_work_is_refused_before_sampling(client, body, cap):
    r = client.post("/api/preflight", json=body, headers=_operator(client))
    assert r.status_code == 422, r.text
    assert cap in r.json()["detail"] and "[limits] max_motion_s" in r.json()["detail"]
    tracemalloc.start()
    try:
        with pytest.raises(ConfigError, match="max_motion_s"):
            plan_motion(body)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 20e6  # refused by the planner, not after sampling hours of motion


@pytest.mark.parametrize("body", [
    {"irregular": {"hs_m": "NaN", "tp_s": 8}},
    {"irregular": {"hs_m": "Infinity", "tp_s": 8}},
    {"regular": {"heave_mm": "NaN", "heave_period_s": 6}},
    {"regular": {"heave_mm": "-Infinity", "heave_period_s": 6}},
    {"preset": "moderate", "duration_s": "Infinity"},
    {"preset": "moderate", "duration_s": "NaN"},
    {"irregular": {"hs_m": 2, "tp_s": 8, "seed": -1}},
    {"irregular": {"hs_m": 2, "tp_s": 8, "seed": 2 ** 40}},
    {"irregular": {"hs_m": 2, "tp_s": 8}, "prototype": True, "c_l": 1e-300},
    {"regular": {"heave_mm": 5, "heave_period_s": 6, "heave_speed": 3}},
    {"preset": "moderate", "duration_s": 10, "taper_s": 6},
])
@pytest.mark.parametrize("route", ["/api/preflight", "/api/start"])
def test_nonsense_values_are_422_never_500(client, route, body):
    # Python's json writes (and FastAPI reads) bare NaN / Infinity / -Infinity tokens
    text = json.dumps(body).replace('"NaN"', "NaN").replace('"Infinity"', "Infinity") \
        .replace('"-Infinity"', "-Infinity")
    r = client.post(route, content=text, headers={**_operator(client),
                                                  "Content-Type": "application/json"})
    assert r.status_code == 422, r.text


def test_a_second_concurrent_preflight_is_refused(client):
    from seabench.bench.loop.preflight_worker import WORKER
    long = {"irregular": {"hs_m": 2, "tp_s": 8}, "prototype": True, "duration_s": 3600}
    first: dict = {}
    worker = threading.Thread(target=lambda: first.update(
        r=client.post("/api/preflight", json=long, headers=_operator(client))))
    service = client.app.state.service
    service.preflight({"preset": "moderate", "duration_s": 12})  # the worker process is up
    worker.start()
    try:
        while worker.is_alive() and not WORKER.busy:  # until the first holds the worker
            time.sleep(0.005)
        assert WORKER.busy, "the long pre-flight ended before it was seen running"
        refused = client.post("/api/preflight", json={"preset": "moderate", "duration_s": 12},
                              headers=_operator(client))
    finally:
        worker.join(120)
    assert refused.status_code == 409, refused.text
    assert "a pre-flight is already running" in refused.text
    assert first["r"].status_code == 200, first["r"].text


def test_anothers_long_preflight_does_not_refuse_the_control_holders_start(client):
    """Pre-flights anyone asks for share one worker, refused while it is busy; a Start's
    pre-flight has its own, so an operator without the lease who keeps asking cannot keep
    the holder's Start refused."""
    from seabench.bench.loop.preflight_worker import WORKER
    from seabench.bench.loop.safety import State
    long = {"irregular": {"hs_m": 2, "tp_s": 8}, "prototype": True, "duration_s": 3600}
    service = client.app.state.service
    service.preflight({"preset": "moderate", "duration_s": 12})  # the worker process is up
    service.enable("bounds")
    deadline = time.monotonic() + 30
    while service.rt.safety.state is not State.PARKED and time.monotonic() < deadline:
        time.sleep(0.05)  # waiting for the platform to park, not timing it
    assert service.rt.safety.state is State.PARKED
    first: dict = {}
    asker = threading.Thread(target=lambda: first.update(r=service.preflight(long)))
    asker.start()
    try:
        while asker.is_alive() and not WORKER.busy:  # until the long one holds the worker
            time.sleep(0.005)
        assert WORKER.busy, "the long pre-flight ended before it was seen running"
        r = client.post("/api/start", json={"preset": "moderate", "duration_s": 12})
        still_busy = WORKER.busy
    finally:
        asker.join(120)
        service.stop("bounds")
        deadline = time.monotonic() + 30
        while (service.rt.safety.state is not State.PARKED or service.status(0)["recording"]
               ) and time.monotonic() < deadline:
            time.sleep(0.05)  # parked, and the run's record closed
        service.flush_records()
    assert r.status_code == 200, r.text
    assert r.json()["detail"]["run_id"]
    assert still_busy, "the long pre-flight was over before the start was answered"
    assert first["r"]["accepted"] in (True, False)


# -- the pre-flight itself ------------------------------------------------------------------
CONFIG = PlatformConfig()
GEOM = PlatformGeometry.from_config(CONFIG)
ENVELOPE = Envelope.from_config(CONFIG)


@pytest.mark.parametrize("motion", [
    Tapered(RegularMotion.from_units(heave_mm=150, heave_period_s=10, pitch_deg=3,
                                     pitch_period_s=7, duration_s=120), 5.0, 5.0),
    Tapered(to_model_scale(IrregularSea(2.0, 8.0, seed=3)), 5.0, 5.0, 120.0),
])
def test_a_chunked_preflight_reports_what_one_pass_does(motion):
    one = check(motion, GEOM, ENVELOPE, 100.0, chunk=12001)  # every sample in one block
    chunked = check(motion, GEOM, ENVELOPE, 100.0, chunk=1000)
    assert (one.accepted, one.n_samples, one.duration_s) == \
        (chunked.accepted, chunked.n_samples, chunked.duration_s)
    by_key = {(f.item, f.quantity): f for f in chunked.findings}
    assert len(one.findings) == len(by_key) == 30
    for a in one.findings:  # symmetric legs may tie, so compared by name, not rank
        b = by_key[(a.item, a.quantity)]
        assert (a.unit, a.limit, a.time_s) == (b.unit, b.limit, b.time_s)
        assert a.value == pytest.approx(b.value, rel=1e-9, abs=1e-9)
        assert a.headroom_pct == pytest.approx(b.headroom_pct, rel=1e-9, abs=1e-9)
    assert sorted(str(v) for v in one.violations) == sorted(str(v) for v in chunked.violations)
    assert one.worst.headroom_pct == pytest.approx(chunked.worst.headroom_pct, rel=1e-9)


def test_a_four_hour_preflight_stays_under_the_memory_ceiling():
    """At 25 Hz (the 100 Hz check of the CLI is the same blocks, four times as many) so the
    suite stays quick; 360 001 samples in one pass would take about 400 MB."""
    limits = LimitsConfig()
    motion = Tapered(to_model_scale(IrregularSea(2.0, 8.0, seed=1)), 5.0, 5.0,
                     limits.max_motion_s)
    tracemalloc.start()
    try:
        report = check(motion, GEOM, ENVELOPE, 25.0, memory_mb=limits.preflight_memory_mb)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert report.n_samples == 360_001
    assert peak < limits.preflight_memory_mb * 1024 * 1024, f"{peak / 1e6:.0f} MB"


def test_a_profile_too_large_or_too_long_is_refused_before_parsing():
    rows = "".join(f"{i},0,0,0,0,0,0\n" for i in range(50))
    small = LimitsConfig(max_profile_bytes=100)
    with pytest.raises(ConfigError, match=r"profile_csv: \d+ bytes exceeds .*max_profile_bytes"):
        plan_motion({"profile_csv": HEADER + "\n" + rows}, limits=small)
    few = LimitsConfig(max_profile_rows=10)
    with pytest.raises(ValueError, match="more than 10 rows .*max_profile_rows"):
        plan_motion({"profile_csv": HEADER + "\n" + rows}, limits=few)


def test_a_named_profile_is_read_from_the_profiles_folder_only(tmp_path):
    (tmp_path / "deck.csv").write_text(f"{HEADER}\n0,0,0,0,0,0,0\n30,0,0,4,0,0,0\n",
                                       encoding="utf-8")
    limits = LimitsConfig(profiles_dir=str(tmp_path))
    planned = plan_motion({"profile": "deck", "taper_s": 2}, limits=limits)
    assert planned.duration_s == pytest.approx(30.0)
    assert plan_motion({"profile": "deck.csv", "taper_s": 2}, limits=limits).duration_s == 30.0
    for name in ("../deck", "a..b", "/etc/passwd", "sub/deck"):
        with pytest.raises(ConfigError, match="profile"):
            plan_motion({"profile": name}, limits=limits)
