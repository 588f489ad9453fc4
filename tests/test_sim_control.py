"""Twins that persist, and faults from outside: ``bench sim serve`` keeps its twins across
bench sessions, and every ``bench sim fault`` action, in-process (``SimulatedBench.fault``,
through the real drivers on virtual time) and over the control socket of a served bench."""
from __future__ import annotations

import asyncio
import io
import json
import os
import stat
import subprocess
import threading
import time

import pytest

from seabench.bench.config import load_config
from seabench.drivers import clock
from seabench.drivers.asd_b2 import AsdB2, AsdB2Map, device_settings
from seabench.drivers.errors import BadFrame, DeviceRejected, DeviceTimeout
from seabench.drivers.link import open_link
from seabench.sim.bench import SimulatedBench
from seabench.sim.faults import FaultError

from helpers.simserve import SimServe, bench

M = AsdB2Map
PTY_URL = "serial://{}?baudrate=115200&stopbits=2"


def leg1_settings():
    """Generous timeout (a loaded CI host); one try, so the first transaction must answer."""
    return device_settings("leg1", 1, timeout_s=0.25, retries=0)


def run_on_bench(body, **fault):
    """Run ``body(simbench, drive)`` against a registered default bench on virtual time."""
    async def main():
        with SimulatedBench(load_config(None)) as sb:
            async with open_link("sim://legs-a") as link:
                drive = AsdB2(link.channel(device_settings("leg1", 1, retries=0)))
                return await body(sb, drive)
    return clock.run(main(), virtual=True)


# -- the twins persist across sessions on one server --------------------------------------------

@pytest.fixture
def served(tmp_path):
    """``serve_forever`` (what ``bench sim serve`` runs) on the default bench, in a thread."""
    from seabench.sim.pty import serve_forever
    sb = SimulatedBench(load_config(None))
    out, stop = io.StringIO(), threading.Event()
    thread = threading.Thread(target=serve_forever, args=(sb.buses,),
                              kwargs={"out": out, "stop": stop, "link_dir": tmp_path,
                                      "faults": sb.faults})
    thread.start()
    try:
        deadline = time.monotonic() + 10
        while "control " not in out.getvalue() and time.monotonic() < deadline:
            time.sleep(0.01)
        yield sb, tmp_path
    finally:
        stop.set()
        thread.join()


@pytest.mark.pty
def test_five_sessions_on_one_server_keep_the_twins(served) -> None:
    sb, links = served

    async def session(k: int) -> tuple[int, int]:
        async with open_link(PTY_URL.format(links / "legs-a"), name="legs-a") as link:
            ch = link.channel(leg1_settings())
            if k == 0:
                await ch.write(M.monitor_select_1.address, [7])
                sb.fault("leg1", "alarm", alarm="AL006")
            (select,) = await ch.read(M.monitor_select_1.address, 1)  # first of the session
            (alarm,) = await ch.read(M.alarm_code.address, 1)
            return select, alarm

    seen = []
    for k in range(5):
        seen.append(clock.run(session(k)))   # back to back: Link.open waits the silence
    assert seen == [(7, 6)] * 5
    assert sb.buses["legs-a"].counters.silence_violations == 0


@pytest.mark.pty
def test_served_twins_live_on_while_no_client_talks(served) -> None:
    """The world follows monotonic time between sessions: no minute of physics to catch up
    on the next session's first request (the first-transaction timeout of issue 9)."""
    sb, _ = served
    deadline = time.monotonic() + 5
    while sb.world.t_s is None and time.monotonic() < deadline:
        time.sleep(0.02)
    t0 = sb.world.t_s
    assert t0 is not None
    while sb.world.t_s - t0 < 0.3 and time.monotonic() < deadline:
        time.sleep(0.02)
    assert sb.world.t_s - t0 >= 0.3
    assert sb.buses["legs-a"].counters.requests == 0


# -- every action in-process, through the real driver ----------------------------------------------

def test_silent_for_a_while_then_answers_again() -> None:
    async def body(sb, drive):
        await drive.read_alarm()
        sb.fault("leg1", "silent", for_s=2)
        with pytest.raises(DeviceTimeout, match="leg1"):
            await drive.read_alarm()
        assert sb.fault_status()["devices"]["leg1"]["faults"]["silent"]["remaining_s"] < 2
        await clock.sleep_until(drive.channel.link._idle_from + 2.0)
        return await drive.read_alarm()
    assert run_on_bench(body)[0] == 0


def test_crc_errors_give_bad_frames_and_clear_ends_them() -> None:
    async def body(sb, drive):
        sb.fault("leg1", "crc-errors", rate=1.0)
        with pytest.raises(BadFrame, match="leg1"):
            await drive.read_alarm()
        sb.clear("leg1")
        return await drive.read_alarm()
    assert run_on_bench(body)[0] == 0


def test_delay_shifts_the_reply_past_the_timeout() -> None:
    async def body(sb, drive):
        sb.fault("leg1", "delay", ms=200)
        with pytest.raises(DeviceTimeout):
            await drive.read_alarm()
        await asyncio.sleep(0.3)   # the late reply is still on the wire: let it end
        sb.clear()
        return await drive.read_alarm()
    assert run_on_bench(body)[0] == 0


def test_exception_refuses_every_request_without_acting() -> None:
    async def body(sb, drive):
        sb.fault("leg1", "exception", code=2)
        with pytest.raises(DeviceRejected) as info:
            await drive.channel.write(M.monitor_select_1.address, [7])
        sb.clear("all")
        return info.value.code, await drive.channel.read(M.monitor_select_1.address, 1)
    code, select = run_on_bench(body)
    assert code == 2 and select == [0]   # the refused write never reached the drive


def test_alarm_is_read_from_p0_01() -> None:
    async def body(sb, drive):
        sb.fault("leg1", "alarm", alarm="AL006")
        return await drive.read_alarm(), sb.fault_status()["devices"]["leg1"]["alarm"]
    (code, _), shown = run_on_bench(body)
    assert code == 6 and shown == "AL006"


def test_power_cycle_reverts_a_commissioned_drive_to_its_eeprom() -> None:
    async def body(sb, drive):
        await drive.connect()                      # P2-30 = 5, monitors, DIs, speed mode
        assert await drive.channel.read(M.param_inhibit.address, 1) == [5]
        sb.fault("leg1", "power-cycle")
        ch = drive.channel                         # same address and baud still answer
        selects = await ch.read(M.monitor_select_1.address, 5)
        return await ch.read(M.param_inhibit.address, 1), selects, \
            await ch.read(M.comm_address.address, 1), await ch.read(M.control_mode.address, 1)
    p2_30, selects, address, mode = run_on_bench(body)
    assert p2_30 == [0] and selects == [0] * 5 and address == [1]
    assert mode == [0x0004]   # commissioning saved speed mode to the EEPROM


def test_unplug_loses_every_request_until_clear() -> None:
    async def body(sb, drive):
        sb.fault("legs-a", "unplug")
        with pytest.raises(DeviceTimeout, match="bus legs-a"):
            await drive.read_alarm()
        assert sb.fault_status()["buses"]["legs-a"]["unplugged"]
        sb.clear("legs-a")
        return await drive.read_alarm()
    assert run_on_bench(body)[0] == 0


def test_bad_fault_requests_name_what_exists() -> None:
    sb = SimulatedBench(load_config(None))
    with pytest.raises(FaultError, match="leg9: silent: no such device.*leg1"):
        sb.fault("leg9", "silent")
    with pytest.raises(FaultError, match="attitude: alarm: only an ASD-B2"):
        sb.fault("attitude", "alarm", alarm=6)
    with pytest.raises(FaultError, match="leg1: crc-errors: rate 2.0 must be"):
        sb.fault("leg1", "crc-errors", rate=2.0)
    with pytest.raises(FaultError, match="leg1: explode: unknown action"):
        sb.fault("leg1", "explode")


# -- the real command line against a served bench ------------------------------------------------

def _cli(*args: str) -> subprocess.CompletedProcess:
    return bench("sim", *args, timeout_s=60)


@pytest.mark.pty
def test_bench_sim_fault_against_bench_sim_serve(tmp_path) -> None:
    server = SimServe(tmp_path).start()   # returns once its bus, control and config lines came
    try:
        assert len(server.buses) == 4 and server.control == str(tmp_path / "control.sock")
        sock = tmp_path / "control.sock"
        assert stat.S_IMODE(os.stat(sock).st_mode) == 0o600

        async def first_read() -> list[int]:
            async with open_link(PTY_URL.format(tmp_path / "legs-a"), name="legs-a") as link:
                return await link.channel(leg1_settings()).read(M.alarm_code.address, 1)

        assert _cli("fault", "--link-dir", str(tmp_path), "leg1", "silent").returncode == 0
        with pytest.raises(DeviceTimeout):
            clock.run(first_read())
        status = json.loads(_cli("fault", "--link-dir", str(tmp_path), "all", "status").stdout)
        assert "silent" in status["devices"]["leg1"]["faults"]
        assert _cli("fault", "--link-dir", str(tmp_path), "all", "clear").returncode == 0
        assert clock.run(first_read()) == [0]
        assert _cli("fault", "--link-dir", str(tmp_path), "legs-a", "unplug",
                    "--for", "1").returncode == 0
        assert not (tmp_path / "legs-a").exists()
        deadline = time.monotonic() + 10
        while not (tmp_path / "legs-a").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert (tmp_path / "legs-a").exists()                 # the same link, a new pty
        assert clock.run(first_read()) == [0]
        bad = _cli("fault", "--link-dir", str(tmp_path), "leg9", "silent")
        assert bad.returncode == 2 and "leg9: silent: no such device" in bad.stderr
        assert "Traceback" not in bad.stderr
    finally:
        server.stop()
    assert not (tmp_path / "control.sock").exists()


def test_sim_serve_makes_its_link_dir_and_refuses_a_file(tmp_path) -> None:
    """``--link-dir`` that does not exist yet is made (parents too), as the README's
    ``/tmp/bench`` example expects; a file there is refused naming it, exit 2."""
    from seabench.bench.cli.sim import _link_dir
    nested = tmp_path / "a" / "b"
    assert _link_dir(str(nested)) == nested and nested.is_dir()
    assert _link_dir(str(nested)) == nested                      # exists: fine
    f = tmp_path / "afile"
    f.write_text("")
    r = _cli("serve", "--link-dir", str(f))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip() == f"bench: {f}: --link-dir: not a folder (the pty links and " \
                               f"bench.toml go in one)"
