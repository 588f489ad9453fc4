"""Connecting the bench: every device's outcome is waited for and every failure reported
together, by bus and device, in one ``ConnectError``; a bug is logged with its traceback; a
device that does not finish its connect sequence is given up after the connect timeout; no
link closes while another bus is still talking. Full stack on the simulated bench (in-process
link, the real drivers, the twins) on virtual time, and the command line on top of it."""
from __future__ import annotations

import asyncio
import logging
import subprocess
import sys
from pathlib import Path

import pytest

from seabench.bench.config import load_config
from seabench.bench.loop.devices import CONNECT_TIMEOUT_S, connect_all, open_devices
from seabench.bench.loop.session import bench_session, make_simulated
from seabench.drivers.asd_b2 import M
from seabench.drivers import clock
from seabench.drivers.errors import ConnectError, ConnectTimeout, DeviceTimeout

ROOT = Path(__file__).resolve().parent.parent
CFG = load_config()
NAMES = [d.name for d in CFG.devices]


def with_device(cfg, name: str, **update):
    """``cfg`` with device ``name``'s settings updated."""
    devices = [d.model_copy(update=update) if d.name == name else d for d in cfg.devices]
    return cfg.model_copy(update={"devices": devices})


def faulty_bench(monkeypatch):
    """The simulated bench with two faults: leg3 (bus legs-b) is silent and waits 5 s per try,
    so its connect sequence outlasts the connect timeout; the attitude sensor's twin (bus aux)
    fails inside with an error that is not the project's own."""
    assert CONNECT_TIMEOUT_S == 5.0  # the message below names it
    sim_cfg, sb = make_simulated(with_device(CFG, "leg3", timeout_ms=5000.0, retries=0))
    sb.fault("leg3", "silent")

    def firmware_fault(req):
        raise RuntimeError("attitude twin: firmware fault")
    monkeypatch.setattr(sb.twins["attitude"], "receive", firmware_fault)
    return sim_cfg, sb


def requests(sb) -> int:
    """Requests the simulated buses have seen so far."""
    return sum(bus.counters.requests for bus in sb.buses.values())


def test_every_failure_is_reported_by_bus_and_device_and_every_other_device_connects(
        monkeypatch, caplog):
    sim_cfg, sb = faulty_bench(monkeypatch)

    async def go():
        async with open_devices(sim_cfg, connect=False) as devices:
            with pytest.raises(ConnectError) as caught:
                await connect_all(devices)
            commissioned = {n: d.commissioned for n, d in devices.drivers.items()}
        return devices, caught.value, commissioned

    with sb, caplog.at_level(logging.ERROR, logger="seabench.bench.loop.devices"):
        devices, err, commissioned = clock.run(go(), virtual=True)

    assert list(err.errors) == ["bus legs-b", "bus aux"]
    assert [path for path, _ in err.failures()] == ["bus legs-b/leg3", "bus aux/attitude"]
    timeout, bug = (leaf for _, leaf in err.failures())
    assert isinstance(timeout, ConnectTimeout)
    assert isinstance(bug, RuntimeError) and str(bug) == "attitude twin: firmware fault"
    assert str(err).splitlines() == [
        "connect failed (2 failures):",
        "  bus legs-b:",
        "    leg3: no answer to connect within 5 s",
        "  bus aux:",
        "    attitude: unexpected RuntimeError: attitude twin: firmware fault "
        "(traceback in the log)"]
    # every other device, on every bus, ran its whole connect sequence to the end: the ones
    # after a failure on the same bus too (leg4 after leg3, the laser and strain after attitude)
    assert commissioned == {n: n not in ("leg3", "attitude") for n in NAMES}
    # the bug's traceback is in the log, naming the device
    [record] = [r for r in caplog.records if r.exc_info]
    assert record.getMessage() == "attitude: unexpected RuntimeError while connecting"
    assert record.exc_info[0] is RuntimeError
    # every link is closed now: the drivers cannot reach their devices any more
    for name, driver in devices.drivers.items():
        with pytest.raises(RuntimeError, match="is not open"):
            clock.run(driver.channel.read(0, 1), virtual=True)


def test_connecting_raises_after_every_bus_has_finished_and_then_nothing_talks(monkeypatch):
    sim_cfg, sb = faulty_bench(monkeypatch)

    async def go():
        with pytest.raises(ConnectError) as caught:
            async with open_devices(sim_cfg):
                pytest.fail("connected despite the faults")
        before = requests(sb)
        await asyncio.sleep(10.0)   # virtual: no connect sequence is left running
        sb.world.advance_to(asyncio.get_running_loop().time())
        return caught.value, before, requests(sb)

    with sb:
        err, before, after = clock.run(go(), virtual=True)
    assert [path for path, _ in err.failures()] == ["bus legs-b/leg3", "bus aux/attitude"]
    assert after == before


def test_a_connect_cancelled_from_outside_stops_every_bus_before_the_links_close(monkeypatch):
    """Ctrl-C or a service shutting down while the bench connects: every bus's connect is
    cancelled and awaited before the links close, so nothing talks afterwards."""
    sim_cfg, sb = faulty_bench(monkeypatch)

    async def go():
        task = asyncio.create_task(open_devices(sim_cfg).__aenter__())
        await asyncio.sleep(0.2)         # virtual: every bus is mid-sequence
        assert not task.done()
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        before = requests(sb)
        await asyncio.sleep(10.0)
        sb.world.advance_to(asyncio.get_running_loop().time())
        return before, requests(sb)

    with sb:
        before, after = clock.run(go(), virtual=True)
    assert before > 0 and after == before


def test_the_bench_service_raises_the_same_error(tmp_path):
    """``BenchService.open`` (the dashboard's bench) raises the connect error itself."""
    from seabench.bench.engine.service import BenchService
    from seabench.sim.bench import simulated_config
    cfg = simulated_config(CFG)
    buses = {name: b.model_copy(update={"port": f"sim://gone-{name}"})
             for name, b in cfg.buses.items()}
    cfg = cfg.model_copy(update={"buses": buses, "simulated": False})
    service = BenchService(cfg, sim=False, runs_dir=str(tmp_path))
    with pytest.raises(ConnectError) as caught:
        service.open()
    service.close()
    assert [path for path, _ in caught.value.failures()] == [f"bus {n}" for n in CFG.buses]


def test_a_bus_that_does_not_open_is_reported_with_the_devices_that_failed_elsewhere():
    sim_cfg, sb = make_simulated(CFG)
    buses = dict(sim_cfg.buses)
    buses["legs-c"] = buses["legs-c"].model_copy(update={"port": "sim://no-such-bus"})
    broken = sim_cfg.model_copy(update={"buses": buses})
    sb.fault("strain", "silent")

    async def go():
        with pytest.raises(ConnectError) as caught:
            async with open_devices(broken):
                pass
        return caught.value

    with sb:
        err = clock.run(go(), virtual=True)
    (bus, opening), (device, silent) = err.failures()
    assert bus == "bus legs-c" and "no simulated bus 'no-such-bus'" in str(opening)
    assert device == "bus aux/strain" and isinstance(silent, DeviceTimeout)
    assert str(err).splitlines()[:2] == ["connect failed (2 failures):",
                                          f"  bus legs-c: {opening}"]


def test_the_command_line_prints_every_failure_without_a_traceback(tmp_path):
    """A hardware configuration whose serial ports are not there: each bus is named with its
    port, the command exits 2, and nothing is printed as a traceback."""
    text = (ROOT / "config" / "bench.example.toml").read_text()
    ports = {name: b.port for name, b in load_config(ROOT / "config" / "bench.example.toml")
             .buses.items()}
    for i, (name, url) in enumerate(ports.items()):
        text = text.replace(url, f"serial://{tmp_path}/ttyUSB{i}?baudrate=115200&stopbits=2")
    cfg = tmp_path / "bench.toml"
    cfg.write_text(text)
    r = subprocess.run([sys.executable, "-m", "seabench.bench.cli.main", "live", "--config", str(cfg)],
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert lines[0] == f"bench: connect failed ({len(ports)} failures):"
    assert [line.split(":")[0].strip() for line in lines[1:]] == [f"bus {n}" for n in ports]
    assert all(f"cannot open serial port {tmp_path}/ttyUSB{i}" in line
               for i, line in enumerate(lines[1:]))


def test_a_slow_bus_trips_no_watchdog_while_its_other_drives_are_commissioned():
    """At 9600 baud the drives of one bus take about a second each to commission (writes,
    then every setting read back), in turn. A drive must not be left with its comm watchdog
    (P3-04, 1 s) running meanwhile: the drives are commissioned with it disarmed and armed
    when the loop starts feeding them, so none latches AL020 before the first cycle, and
    every one of them is armed (and fed) once the loop runs."""
    buses = {n: b.model_copy(update={"baudrate": 9600, "timeout_ms": 200})
             for n, b in CFG.buses.items()}
    cfg = CFG.model_copy(update={"buses": buses,
                                 "loop": CFG.loop.model_copy(update={"rate_hz": 2.0})})
    sim_cfg, sb = make_simulated(cfg)
    for bus in sb.buses.values():   # the devices were set up for 9600 baud (P3-01 etc.)
        for twin in bus.devices:
            twin.line = bus.line
    drives = {d.name: sb.twins[d.name] for d in cfg.devices if d.kind == "asd-b2"}

    async def go():
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        async with bench_session(sim_cfg, simbench=sb) as rt:
            connect_s = loop.time() - t0
            await asyncio.sleep(3.0)        # virtual: six cycles
            sb.world.advance_to(loop.time())
            return connect_s, {n: t.alarm for n, t in drives.items()}, \
                {n: t.holding[M.comm_watchdog.address] for n, t in drives.items()}, \
                [n["text"] for n in rt.notices]

    with sb:
        connect_s, alarms, armed, notices = clock.run(go(), virtual=True)
    assert connect_s > 2.0, connect_s           # the case: commissioning outlasts the watchdog
    assert alarms == {n: 0 for n in drives}, notices
    assert armed == {n: 1 for n in drives}
    assert not [t for t in notices if "AL020" in t], notices
