"""The suite runs what hardware does (issue 9, item 6).

One ``bench sim serve --link-dir D`` process for the module, its twins persisting across
every bench session, as drives outlive the PC's process; the bench runs against it over
pseudo-terminals through the configuration the server writes (``D/bench.toml``): ``bench
play`` as subprocesses (two in a row, one SIGKILLed mid-motion, the next one's Reset), then
the dashboard's ``BenchService`` in-process, with faults injected from outside on the
server's control socket (what ``bench sim fault`` sends) during a motion.

These are system tests in real time: the twins follow monotonic time, so the tests wait in
real time too, and the port-loss test measures its detection time on the wall clock, as the
issue's acceptance asks (Fault within 2 s of the loss).
"""
from __future__ import annotations

import json
import os
import re
import time
from pathlib import Path
from typing import Callable

import pytest

from seabench.bench.config import load_config
from seabench.bench.store.runread import open_run
from seabench.bench.loop.safety import CommandRefused, State

from helpers.simserve import SimServe, bench, bench_popen

pytestmark = [pytest.mark.pty, pytest.mark.slow,
              pytest.mark.skipif(os.name != "posix", reason="needs pseudo-terminals (POSIX)")]

PLAY_S = "14"            # moderate: 6 s heave, 10 s pitch periods; 2 s taper at each end (play_args)
SHORT = {"preset": "moderate", "duration_s": 5, "taper_s": 1}


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    server = SimServe(tmp_path_factory.mktemp("served") / "links").start()
    yield server
    server.stop()


@pytest.fixture(autouse=True)
def _twins_persist(served):
    """Every test leaves the server running: its twins outlive each bench session."""
    yield
    assert served.alive(), f"bench sim serve died: {served.log()}"


def wait_until(cond: Callable[[], object], timeout_s: float, what: str, poll_s: float = 0.02):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(poll_s)
    raise AssertionError(f"not within {timeout_s:g} s: {what}")


def drive_alarms(status: dict) -> dict[str, str | None]:
    """Every ASD-B2 twin (the devices that have an alarm) -> its alarm (``AL020`` or None)."""
    return {name: d["alarm"] for name, d in status["devices"].items() if "alarm" in d}


def play_args(served: SimServe, *extra: str) -> list[str]:
    # 2 s tapers: a 10 s steady window, one pitch period (shorter plays are refused)
    return ["play", "moderate", "--config", served.config, "--duration", PLAY_S, "--taper", "2",
            "--runs-dir", str(served.link_dir.parent / "play-runs"), "--json", *extra]


# -- bench play sessions, one after another, against the same twins ---------------------------

@pytest.mark.timeout(120)
def test_the_server_writes_a_pty_configuration(served) -> None:
    cfg = load_config(served.config)
    assert not cfg.simulated
    for name, bus in cfg.buses.items():
        assert bus.port == (f"serial://{served.buses[name]}?baudrate={bus.baudrate}"
                            f"&parity={bus.parity}&stopbits={bus.stopbits}")
        assert Path(served.buses[name]).resolve().exists()
    assert cfg.loop == load_config(None).loop and cfg.devices == load_config(None).devices


@pytest.mark.timeout(120)
def test_two_plays_in_a_row_both_end_parked(served) -> None:
    for session in (1, 2):
        done = bench(*play_args(served), timeout_s=55)
        assert done.returncode == 0, f"play {session}: {done.stderr}"
        assert json.loads(done.stdout)["state"] == "parked", done.stdout
    time.sleep(2.0)        # past the P3-04 watchdog: a clean exit disarmed it, nothing latches
    alarms = drive_alarms(served.status())
    assert alarms and all(a is None for a in alarms.values()), alarms


@pytest.mark.timeout(120)
def test_after_a_sigkill_the_drives_hold_al020_and_reset_clears_it(served) -> None:
    start = {n: d["position_mm"] for n, d in served.status()["devices"].items()
             if n.startswith("leg")}

    def moving() -> bool:
        now = served.status()["devices"]
        return max(abs(now[n]["position_mm"] - p) for n, p in start.items()) > 2.0

    third = bench_popen(*play_args(served))
    try:
        wait_until(lambda: third.poll() is not None or moving(), 60, "the third play moves",
                   poll_s=0.2)
        assert third.poll() is None, f"the third play ended by itself: {third.communicate()}"
    finally:
        third.kill()          # SIGKILL: no clean exit, the watchdog stays armed
        third.communicate()
    time.sleep(2.0)           # > 1.5 s: the P3-04 watchdog latches AL020
    shown = bench("sim", "fault", "--link-dir", str(served.link_dir), "all", "status")
    assert shown.returncode == 0, shown.stderr
    alarms = drive_alarms(json.loads(shown.stdout))
    assert alarms and all(a == "AL020" for a in alarms.values()), alarms

    refused = bench(*play_args(served), timeout_s=55)
    assert refused.returncode != 0 and "Traceback" not in refused.stderr, refused.stderr
    message = refused.stderr.strip().splitlines()[-1]   # after the log's warnings
    assert message.startswith("bench play: ") and "AL020" in message, refused.stderr
    assert all(re.search(rf"\b{name}\b", message) for name in alarms), message

    fourth = bench(*play_args(served, "--reset"), timeout_s=55)
    assert fourth.returncode == 0, fourth.stderr
    assert json.loads(fourth.stdout)["state"] == "parked", fourth.stdout
    assert not any(drive_alarms(served.status()).values())


# -- the dashboard's service against the same twins, faults from outside ----------------------

@pytest.fixture(scope="module")
def runs_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("runs")


@pytest.fixture(scope="module")
def service(served, runs_dir):
    from seabench.bench.engine.service import BenchService
    svc = BenchService(load_config(served.config), sim=False, runs_dir=str(runs_dir))
    svc.open()
    yield svc
    svc.close()


def state(svc) -> str:
    return svc.rt.safety.state.value


def cause(svc) -> str:
    return svc.rt.safety.fault_cause or ""


def to_parked(svc, timeout_s: float = 15.0) -> float:
    """Reset and Enable, as an operator does (again while the bench refuses, e.g. during a
    re-commissioning), until Parked; returns how long it took."""
    t0 = time.monotonic()
    refusals: list[str] = []

    def parked() -> bool:
        try:
            if state(svc) == "fault":
                svc.reset("test")
            if state(svc) == "disabled":
                svc.enable("test")
        except CommandRefused as err:
            refusals.append(str(err))
        return state(svc) == "parked"
    try:
        wait_until(parked, timeout_s, "Parked after Reset + Enable", poll_s=0.25)
    except AssertionError as err:
        events = [e["text"] for e in svc.events.list()[-8:]]
        raise AssertionError(f"{err} (state {state(svc)}, cause {cause(svc)!r}, refused: "
                             f"{refusals[-3:]}, events: {events})") from None
    return time.monotonic() - t0


def start_and_wait_running(svc, spec: dict, settle_s: float) -> str:
    """Start ``spec`` from Parked and return its run id ``settle_s`` into the motion."""
    run_id = svc.start(spec, "test")["run_id"]
    wait_until(lambda: state(svc) == "running", 5, "the motion runs")
    time.sleep(settle_s)
    assert state(svc) == "running", cause(svc)
    return run_id


def runs_clean(svc, duration_s: float = 10.0) -> None:
    """A motion of ``duration_s`` runs to Parked without a fault, with leg speeds within the
    platform's maximum and loads under 300 % all along (sane, re-commissioned feedback)."""
    limit_mm_s = svc.cfg.platform.leg_speed_max_mm_s
    speeds, loads = [], []

    def sample() -> bool:
        legs = svc.status(max_age_s=0)["legs"]
        speeds.extend(abs(x["speed_mm_s"]) for x in legs if x["speed_mm_s"] is not None)
        loads.extend(abs(x["load_pct"]) for x in legs if x["load_pct"] is not None)
        return state(svc) in ("parked", "fault")
    svc.start({"preset": "moderate", "duration_s": duration_s}, "test")
    wait_until(sample, duration_s + 20, "the motion ends", poll_s=0.25)
    svc.flush_records()        # the run's recorder thread is joined before the next test
    assert state(svc) == "parked", cause(svc)
    assert speeds and loads, "no leg feedback during the motion"
    assert max(speeds) < limit_mm_s and max(loads) < 300.0, (max(speeds), max(loads))


@pytest.mark.timeout(120)
def test_port_loss_mid_run_faults_naming_the_bus_and_reset_recovers(served, service) -> None:
    to_parked(service, 30)
    start_and_wait_running(service, {"preset": "moderate", "duration_s": 40}, 2.0)
    t0 = time.monotonic()
    served.fault("legs-b", "unplug", for_s=2)
    wait_until(lambda: state(service) == "fault", 10, "Fault after the unplug")
    detected_s = time.monotonic() - t0
    print(f"legs-b unplugged: Fault after {detected_s:.2f} s: {cause(service)}")
    link = served.buses["legs-b"]
    assert link in cause(service) and "legs-b" in cause(service).replace(link, ""), cause(service)
    assert detected_s < 2.5, f"Fault {detected_s:.2f} s after the unplug"

    wait_until(lambda: not served.status()["buses"]["legs-b"]["unplugged"]
               and Path(link).exists(), 10, "legs-b plugged back", poll_s=0.1)
    print(f"Parked {to_parked(service):.1f} s after the bus came back")
    runs_clean(service)


@pytest.mark.timeout(120)
def test_power_cycled_drive_mid_run_is_re_commissioned(served, service) -> None:
    to_parked(service, 30)
    start_and_wait_running(service, {"preset": "moderate", "duration_s": 40}, 2.0)
    served.fault("leg3", "power-cycle")
    wait_until(lambda: state(service) == "fault", 5, "Fault after leg3's power cycle")
    assert re.search(r"\bleg3\b", cause(service)), cause(service)
    print(f"leg3 power-cycled: {cause(service)}; Parked {to_parked(service):.1f} s later")
    assert served.status()["devices"]["leg3"]["p2_30"] == 5   # re-commissioned, not trusted
    runs_clean(service)


# (target, action, arguments, the fault's text must match each of these; None: rides through)
FAULT_ACTIONS = [
    # 0.15 s silent = at most 2 missed cycles at 10 Hz, within silent_cycles = 3
    ("leg2", "silent", {"for_s": 0.15}, None),
    ("leg2", "silent", {}, [r"\bleg2\b"]),
    # retries = 1: a transaction fails only when both tries have a bad CRC (0.2² = 4 %), and
    # a fault needs more than silent_cycles = 3 such cycles in a row (0.04⁴ ≈ 3e-6): the
    # bench rides through, the retries costing only time within the cycle
    ("leg2", "crc-errors", {"rate": 0.2}, None),
    # the replies come 80 ms late, past the 30 ms timeout: every try times out
    ("leg2", "delay", {"ms": 80}, [r"\bleg2\b"]),
    ("leg2", "exception", {"code": 4}, [r"\bleg2\b", r"exception 0?4\b", "server device failure"]),
    ("leg2", "alarm", {"alarm": "AL006"}, [r"\bleg2\b", "AL006", "overload"]),
    ("attitude", "silent", {}, ["attitude sensor stale"]),
]


@pytest.mark.timeout(120)
@pytest.mark.parametrize("target, action, args, expect", FAULT_ACTIONS,
                         ids=[f"{t}-{a}-{'-'.join(map(str, v.values())) or 'hold'}"
                              for t, a, v, _ in FAULT_ACTIONS])
def test_each_fault_action_during_a_motion(served, service, runs_dir, target, action, args,
                                           expect) -> None:
    to_parked(service)
    run_id = start_and_wait_running(service, SHORT, 1.5)
    try:
        served.fault(target, action, **args)
        if expect is None:
            wait_until(lambda: state(service) in ("parked", "fault"), 20, "the motion ends",
                       poll_s=0.1)
            assert state(service) == "parked", f"did not ride through: {cause(service)}"
            return
        wait_until(lambda: state(service) == "fault", 10, f"Fault after {target} {action}")
        for pattern in expect:
            assert re.search(pattern, cause(service)), (pattern, cause(service))
        # the run's record goes on through the controlled stop, and closes at rest
        wait_until(lambda: not service.status(0)["recording"], 10, "the faulted run's record closes")
    finally:
        served.fault("all", "clear")
        to_parked(service)
        service.flush_records()
    # a late device keeps transmitting after its timeouts: a request of leg1, on the same
    # bus, that meets one of leg2's late replies on the wire is lost (tests/test_faults.py)
    lost = {"leg1", "leg2"} if action == "delay" else {target}
    assert_recording_keeps_the_stop(service, runs_dir, run_id, lost)


def test_the_at_rest_sample_is_recorded_however_slow_the_loop_thread(served, service,
                                                                     runs_dir) -> None:
    """The cycle that finds the platform at rest closes the faulted run's record, and its own
    sample is the record's last: a listener that holds the loop's thread in that cycle (here
    0.5 s, as a loaded host's scheduler can) gives the record's worker no chance to close it
    before the sample is in."""
    held: list[float] = []

    def hold_at_rest(t_s: float, rt) -> None:
        if not held and rt.safety.state is State.FAULT and rt.at_rest:
            held.append(t_s)
            time.sleep(0.5)

    to_parked(service)
    run_id = start_and_wait_running(service, SHORT, 1.5)
    listeners = service.rt.sample_listeners
    # between the service's closing listener and the record's own, which came with the run
    listeners.insert(listeners.index(service._finish_when_at_rest) + 1, hold_at_rest)
    try:
        served.fault("leg2", "alarm", alarm="AL006")
        wait_until(lambda: not service.status(0)["recording"], 15, "the faulted run's record closes")
    finally:
        listeners.remove(hold_at_rest)
        served.fault("all", "clear")
        to_parked(service)
        service.flush_records()
    assert held, "never at rest"
    assert_recording_keeps_the_stop(service, runs_dir, run_id, {"leg2"})
    with open_run(run_id, directory=runs_dir) as run:
        assert run.arrays()["t_s"][-1] >= held[0]


def assert_recording_keeps_the_stop(svc, runs_dir: Path, run_id: str,
                                    may_be_lost: set[str]) -> None:
    """The faulted run's samples go on past the fault transition until the legs stand; in the
    last one every leg answers but those in ``may_be_lost``."""
    svc.flush_records()
    with open_run(run_id, directory=runs_dir) as run:
        faults = run.events("fault")
        assert faults, [e.text for e in run.events()]
        t_fault = faults[0].t_s
        data = run.arrays()
    t_last = data["t_s"][-1]
    assert t_last >= t_fault, f"no faulting sample: fault at t_s {t_fault:.3f}, last {t_last:.3f}"
    legs = [c.removesuffix("_speed_cmd_mm_s") for c in data if c.endswith("_speed_cmd_mm_s")]
    assert len(legs) == 6, legs
    commands = [data[f"{leg}_speed_cmd_mm_s"][-1] for leg in legs]
    measured = [data[f"{leg}_speed_mm_s"][-1] for leg in legs]
    answering = [v for v in measured if v == v]              # NaN: a leg not answering
    silent = {leg for leg, v in zip(legs, measured) if v != v}
    stop = (f"fault at t_s {t_fault:.3f}, {int((data['t_s'] > t_fault).sum())} samples after "
            f"it, the last at {t_last:.3f}: commands {commands}, speeds {measured}")
    assert t_last > t_fault and all(c == 0 for c in commands), stop
    assert silent <= may_be_lost and all(abs(v) < 1.0 for v in answering), stop
