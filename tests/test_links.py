"""The link contract, run over every link kind (``bus_link``: in-process and pseudo-terminal),
plus what only the pty server and the serial link have: resynchronisation, plain pymodbus
masters, port errors."""
from __future__ import annotations

import asyncio
import os
import select
import time

import pytest
from pymodbus import FramerType
from pymodbus.client import AsyncModbusSerialClient, ModbusSerialClient
from pymodbus.exceptions import ModbusIOException

from seabench.drivers import clock, rtu
from seabench.drivers.errors import ConfigError, ConnectError, DeviceTimeout
from seabench.drivers.link import DeviceSettings, open_link
from seabench.drivers.rtu import LineSettings
from seabench.sim.bus import SimBus
from seabench.sim.pty import PtyBusServer
from seabench.sim.twin import Twin

LINE = LineSettings(115200, "N", 2)


def make_twin(unit: int, **kw) -> Twin:
    """A generic device: holding and input registers 0..63 holding ``unit*256 + address``."""
    twin = Twin(unit, writable_any=True, **kw)
    for a in range(64):
        twin.holding[a] = twin.input[a] = unit * 256 + a
    return twin


def make_bus(name: str, *units: int, wire_timing: bool = True, **twin_kw) -> SimBus:
    bus = SimBus(name, LINE, wire_timing=wire_timing)
    for unit in units:
        bus.add(make_twin(unit, **twin_kw))
    return bus


def dev(name: str, unit: int, **kw) -> DeviceSettings:
    """Device settings with a timeout that survives a loaded CI host (not under test here)."""
    kw.setdefault("timeout_s", 0.25)
    return DeviceSettings(name, unit, **kw)


def wire_s(fc: int, count: int) -> float:
    """Frames plus the t3.5 the device needs to see the end of the request."""
    return LINE.frame_s(rtu.request_size(fc, count) + rtu.response_size(fc, count)) + LINE.t35_s


# ---------------------------------------------------------------------------------------
# The contract, over both link kinds


async def test_read_holding_and_input(bus_link) -> None:
    bus = make_bus("c-read", 1)
    async with bus_link(bus) as link:
        ch = link.channel(dev("dev1", 1))
        assert await ch.read(0x10, 10) == [256 + a for a in range(0x10, 0x1A)]
        assert await ch.read(3, 2, function=rtu.READ_INPUT) == [259, 260]
    assert bus.counters.replies == 2


async def test_writes_reach_the_device(bus_link) -> None:
    bus = make_bus("c-write", 1)
    twin = bus.devices[0]
    async with bus_link(bus) as link:
        ch = link.channel(dev("dev1", 1))
        await ch.write(5, [0xBEEF])                       # FC06
        await ch.write(0x20, [1, 2, 0xFFFF])              # FC10
        await ch.write(7, [42], single=False)             # FC10 with one word
        assert await ch.read(5, 3) == [0xBEEF, 256 + 6, 42]
    assert [twin.holding[a] for a in (0x20, 0x21, 0x22)] == [1, 2, 0xFFFF]


async def test_long_read_is_split_at_max_read_words(bus_link) -> None:
    bus = make_bus("c-split", 1, max_read_words=10)
    async with bus_link(bus) as link:
        ch = link.channel(dev("dev1", 1, max_read_words=10))
        assert await ch.read(2, 25) == [256 + a for a in range(2, 27)]
    assert bus.counters.requests == 3                     # 10 + 10 + 5 words
    assert ch.stats.ok == 3 and ch.stats.exceptions == 0


async def test_broadcast_write_reaches_every_device(bus_link) -> None:
    bus = make_bus("c-bcast", 1, 2)
    async with bus_link(bus) as link:
        everyone = link.channel(dev("all", 0))
        ch2 = link.channel(dev("dev2", 2))
        await everyone.write(9, [777])                    # no reply expected, none waited for
        assert await ch2.read(9, 1) == [777]              # the bus works right after it
    assert [t.holding[9] for t in bus.devices] == [777, 777]
    assert bus.counters.unanswered == 0


async def test_stats_per_device(bus_link) -> None:
    bus = make_bus("c-stats", 1, 2)
    async with bus_link(bus) as link:
        a = link.channel(dev("dev1", 1))
        b = link.channel(dev("dev2", 2))
        for _ in range(20):
            await a.read(0, 10)
        await b.write(0, [1, 2])
    sa, sb = a.stats.as_dict(), b.stats.as_dict()
    assert (sa["transactions"], sa["ok"], sa["timeouts"], sa["bad_frames"]) == (20, 20, 0, 0)
    assert (sb["transactions"], sb["ok"]) == (1, 1)
    assert sa["latency_p50_ms"] is not None and sa["latency_p99_ms"] >= sa["latency_p50_ms"]
    # with wire timing a reply cannot come back before it has crossed the wire
    assert sa["latency_p50_ms"] >= 0.95 * wire_s(3, 10) * 1e3
    assert sa["last_seen_wall"] is not None and sa["last_error"] == ""
    assert 0 < link.utilisation() <= 1


async def test_two_buses_run_concurrently(bus_link) -> None:
    """Each bus has its own lock and its own wire: gathered, their transactions interleave
    (one after the other, all of one bus's replies would come first), and on virtual time
    two buses take exactly as long as one."""
    bus_a = make_bus("c-conc-a", 1, silence_s=10e-3)
    bus_b = make_bus("c-conc-b", 2, silence_s=10e-3)
    replies: list[str] = []

    def note(name: str):
        def manipulate(unit: int, reply: bytes) -> bytes:   # the bus's own fault hook, as a probe
            replies.append(name)
            return reply
        return manipulate
    bus_a.manipulator, bus_b.manipulator = note("a"), note("b")
    async with bus_link(bus_a) as la, bus_link(bus_b) as lb:
        cha = la.channel(dev("dev1", 1, silence_s=10e-3))
        chb = lb.channel(dev("dev2", 2, silence_s=10e-3))
        loop = asyncio.get_running_loop()

        async def poll(ch, n: int = 8) -> None:
            for _ in range(n):
                await ch.read(0, 10)

        for _ in range(3):   # a host stall (VMs: up to 0.1 s) spoils an attempt, not the law
            replies.clear()
            t0 = loop.time()
            await asyncio.gather(poll(cha), poll(chb))
            together_s = loop.time() - t0
            if set(replies[:8]) == {"a", "b"}:
                break
    assert len(replies) == 16 and set(replies[:8]) == {"a", "b"}, "".join(replies)
    if clock.is_virtual():   # one bus's time: 8 reads, each after 10 ms of silence
        assert together_s == pytest.approx(8 * (10e-3 + wire_s(3, 10)))


async def test_device_silence_is_honoured(bus_link) -> None:
    """The link waits the 10 ms an ASD-B2 needs before (and after) its transactions."""
    bus = make_bus("c-silence", 1, 2, silence_s=10e-3)
    async with bus_link(bus) as link:
        chs = [link.channel(dev(f"drive{u}", u, silence_s=10e-3)) for u in (1, 2)]
        for _ in range(5):
            for ch in chs:
                await ch.read(0x12, 10)
                await ch.write(0x12, [1, 2])
    assert bus.counters.silence_violations == 0
    assert bus.counters.replies == 20


async def test_too_short_silence_loses_requests(bus_link) -> None:
    bus = make_bus("c-nosilence", 1, silence_s=10e-3)
    async with bus_link(bus) as link:
        ch = link.channel(dev("drive1", 1, silence_s=0.0, retries=0, timeout_s=0.03))
        await ch.read(0, 2)         # the first request finds a quiet bus
        errors = []
        for _ in range(4):          # t3.5 after a reply: the drive has not recovered yet
            try:
                await ch.read(0, 2)
            except DeviceTimeout as err:
                errors.append(str(err))
    assert errors, "every request got through although the drive needs 10 ms of silence"
    assert errors[0].startswith("bus c-nosilence: unit 1 (0x01) (drive1), register 0x0000")
    assert bus.counters.silence_violations >= len(errors)


# ---------------------------------------------------------------------------------------
# Pseudo-terminal server and serial link only

@pytest.fixture
def pty_bus():
    bus = make_bus("pty", 1, 2, wire_timing=False)
    server = PtyBusServer(bus)
    path = server.start()
    yield bus, server, path
    server.stop()


@pytest.mark.pty
async def test_plain_pymodbus_async_client(pty_bus) -> None:
    """Any Modbus RTU master can use the simulator: here pymodbus on its own."""
    bus, _, path = pty_bus
    client = AsyncModbusSerialClient(path, framer=FramerType.RTU, baudrate=115200, stopbits=2,
                                     timeout=0.2, retries=0)
    assert await client.connect()
    try:
        rr = await client.read_holding_registers(4, count=3, device_id=2)
        assert not rr.isError() and rr.registers == [516, 517, 518]
        wr = await client.write_registers(4, [9, 8], device_id=1)
        assert not wr.isError() and bus.devices[0].holding[4] == 9
        rr = await client.read_holding_registers(0x400, count=1, device_id=1)
        assert rr.isError() and rr.exception_code == 2      # illegal data address
        with pytest.raises(ModbusIOException):              # nobody at unit 9: silence,
            await client.read_holding_registers(0, count=1, device_id=9)  # not exception 04
        assert bus.counters.unanswered == 1
    finally:
        client.close()


@pytest.mark.pty
def test_plain_pymodbus_sync_client(pty_bus) -> None:
    _, _, path = pty_bus
    client = ModbusSerialClient(path, framer=FramerType.RTU, baudrate=115200, stopbits=2,
                                timeout=0.2, retries=0)
    assert client.connect()
    try:
        rr = client.read_input_registers(0, count=2, device_id=1)
        assert not rr.isError() and rr.registers == [256, 257]
    finally:
        client.close()


def _ask(fd: int, data: bytes, timeout_s: float = 0.5) -> bytes:
    """Write raw bytes to the slave side and collect what comes back until quiet."""
    os.write(fd, data)
    out = b""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        ready, _, _ = select.select([fd], [], [], 0.05 if out else deadline - time.monotonic())
        if not ready:
            if out:
                break
            continue
        out += os.read(fd, 256)
    return out


@pytest.mark.pty
def test_pty_resynchronises_after_garbage(pty_bus) -> None:
    bus, server, path = pty_bus
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
    try:
        request = rtu.encode_read(1, rtu.READ_HOLDING, 0, 2)
        expected = rtu.encode_read_response(1, rtu.READ_HOLDING, [256, 257])
        assert _ask(fd, b"\x00\xff\x13" + request) == expected           # garbage in front
        assert _ask(fd, request[:5], 0.05) == b""                         # a torn frame...
        time.sleep(3 * server.resync_s)                                   # ...then silence
        assert _ask(fd, request) == expected                              # is forgotten
        assert _ask(fd, request[:-1] + bytes([request[-1] ^ 1]), 0.1) == b""  # bad CRC: silent
        time.sleep(3 * server.resync_s)
        assert _ask(fd, request) == expected
    finally:
        os.close(fd)
    assert server.stats.garbage_bytes >= 3 + 5 + 8
    assert bus.counters.bad_crc >= 2


@pytest.mark.pty
def test_pty_answers_unknown_function_after_silence(pty_bus) -> None:
    """A function the server cannot size is framed by silence, as the RTU rules say."""
    _, _, path = pty_bus
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
    try:
        reply = _ask(fd, rtu.add_crc(b"\x01\x2b\x0e\x01\x00"))
    finally:
        os.close(fd)
    assert reply == rtu.encode_exception(1, 0x2B, 1)                      # illegal function


@pytest.mark.pty
def test_pty_server_lifecycle(tmp_path) -> None:
    bus = make_bus("pty-life", 1)
    link = tmp_path / "ttyBENCH"
    server = PtyBusServer(bus, link_path=link)
    assert server.start() == str(link)
    assert os.path.realpath(link) == server.path
    with pytest.raises(RuntimeError):
        server.start()
    server.stop()
    server.stop()                                       # idempotent
    assert not link.exists()


@pytest.mark.pty
async def test_serial_link_names_bus_and_port_when_it_cannot_open(tmp_path) -> None:
    missing = tmp_path / "ttyUSB9"
    link = open_link(f"serial://{missing}?stopbits=2", name="legs-a")
    with pytest.raises(ConnectError, match=f"bus legs-a: cannot open serial port {missing}"):
        await link.open()
    await link.close()


@pytest.mark.pty
async def test_a_port_another_process_holds_is_refused_naming_the_holder(tmp_path) -> None:
    """A second session on a port: pymodbus opens ports exclusively, and the refusal says the
    port is in use and by whom (not a 'transient failure'), without touching the holder's
    line settings."""
    import os
    import termios

    import serial
    master, slave = os.openpty()
    path = os.ttyname(slave)
    holder = serial.Serial(path, baudrate=115200, exclusive=True)
    try:
        before = termios.tcgetattr(holder.fd)
        link = open_link(f"serial://{path}", name="legs-b")
        with pytest.raises(ConnectError) as err:
            await link.open()
        await link.close()
        text = str(err.value)
        assert text.startswith(f"bus legs-b: cannot open serial port {path}: in use by another "
                               f"process"), text
        assert f"pid {os.getpid()}:" in text and "one session per port" in text
        assert termios.tcgetattr(holder.fd) == before        # still 115200 8N1 as it set
    finally:
        holder.close()
        os.close(master)
        os.close(slave)


def test_serial_link_rejects_unknown_options() -> None:
    with pytest.raises(ConfigError, match="unknown option.*speed"):
        open_link("serial:///dev/ttyUSB0?speed=fast")
    with pytest.raises(ConfigError, match="reconnect_delay"):
        open_link("serial:///dev/ttyUSB0?reconnect_delay=soon")


@pytest.mark.hw
@pytest.mark.skipif(os.environ.get("BENCH_HW") != "1",
                    reason="real port: BENCH_HW=1 BENCH_PORT=serial:///dev/ttyUSB0?... BENCH_UNIT=1")
async def test_real_port_round_trips() -> None:
    """On the bench: 50 reads of an ASD-B2's P0-01 alarm code (0002H), none lost or bad."""
    url = os.environ.get("BENCH_PORT", "serial:///dev/ttyUSB0?baudrate=115200&stopbits=2")
    unit = int(os.environ.get("BENCH_UNIT", "1"), 0)
    async with open_link(url, name="hw") as link:
        ch = link.channel(DeviceSettings("drive", unit, kind="ASD-B2", silence_s=10e-3,
                                         timeout_s=0.1, retries=0))
        for _ in range(50):
            await ch.read(0x0002, 1, name="P0-01")
    assert (ch.stats.ok, ch.stats.bad_frames, ch.stats.timeouts) == (50, 0, 0)


async def test_modbus_benchmark_runs_on_the_default_layout() -> None:
    """``bench perf modbus`` end to end, briefly (its figures are not judged here)."""
    from seabench.bench.perf.modbus import format_report, run_perf

    result = await run_perf(n=20, cycles=2, server="thread")
    assert set(result["buses"]) == {"legs-a", "legs-b", "legs-c", "aux"}
    # two drives: 2 x (14.90 ms read + 13.76 ms write), docs/devices.md "Modbus RTU timing" with 10 ms silence
    assert result["buses"]["legs-a"]["theory_ms"] == pytest.approx(57.31, abs=0.01)
    assert all(b["transactions_per_cycle"] > 0 and b["median_ms"] > 0
               for b in result["buses"].values())
    assert result["overhead"]["round_trip_ms"]["p50"] > 0
    assert "legs-a" in format_report(result)


@pytest.mark.pty
async def test_serve_forever_prints_one_port_per_bus() -> None:
    """What ``bench sim serve`` runs: ``bus NAME PATH`` lines, then serving until stopped."""
    import io
    import threading

    from seabench.sim.pty import serve_forever

    out, stop = io.StringIO(), threading.Event()
    buses = {"legs-a": make_bus("legs-a", 1), "aux": make_bus("aux", 0x50)}
    thread = threading.Thread(target=serve_forever, args=(buses,),
                              kwargs={"out": out, "stop": stop})
    thread.start()
    try:
        deadline = time.monotonic() + 5
        while out.getvalue().count("\n") < 2 and time.monotonic() < deadline:
            await asyncio.sleep(0.01)
        ports = dict(line.split()[1:] for line in out.getvalue().splitlines())
        assert set(ports) == {"legs-a", "aux"}
        async with open_link(f"serial://{ports['aux']}?stopbits=2", name="aux") as link:
            assert await link.channel(dev("imu", 0x50)).read(0x34, 2) == [0x5034, 0x5035]
    finally:
        stop.set()
        thread.join()


# -- cancellation: a task told to stop must stop ---------------------------------------------
async def test_wait_for_on_this_python_can_swallow_a_cancellation():
    """Why the serial link does not use ``asyncio.wait_for`` and re-raises a swallowed
    cancellation: on Python 3.11, a cancellation that arrives together with the result is
    dropped and the result returned (fixed in 3.12). A sensor poller cancelled that way
    polled on for ever, and the session that waited for it hung."""
    import sys
    fut = asyncio.get_running_loop().create_future()
    waiter = asyncio.create_task(asyncio.wait_for(fut, 10.0))
    await asyncio.sleep(0)          # the waiter now waits on fut
    fut.set_result("reply")
    waiter.cancel()                 # the same loop turn: reply and cancellation together
    if sys.version_info < (3, 12):
        assert await waiter == "reply" and waiter.cancelling() == 1   # swallowed
    else:
        with pytest.raises(asyncio.CancelledError):
            await waiter


async def test_a_swallowed_cancellation_is_raised_again():
    """The same race, followed by the link's check: the poller stops instead of polling on."""
    from seabench.drivers.seriallink import _cancel_if_swallowed
    fut = asyncio.get_running_loop().create_future()
    went_on = []

    async def poller() -> None:
        reply = await asyncio.wait_for(fut, 10.0)   # as pymodbus awaits its reply
        _cancel_if_swallowed()
        went_on.append(reply)                        # what a poller does next
    task = asyncio.create_task(poller())
    await asyncio.sleep(0)
    fut.set_result("reply")
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert went_on == []
