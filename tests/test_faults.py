"""Faults injected at the byte layer, over every link kind: silent units, exception replies,
corrupted CRCs, over-long reads. Every error names bus, unit, device and register.

Durations are asserted on the in-process link only, which runs on virtual time (see
conftest.py): there a try takes exactly its wire time and timeout. The pty run checks the same
counts and messages with real I/O, and no wall-clock figure."""
from __future__ import annotations

import asyncio

import pytest

from seabench.drivers import clock, rtu
from seabench.drivers.errors import BadFrame, DeviceRejected, DeviceTimeout
from seabench.drivers.link import DeviceSettings
from seabench.drivers.rtu import LineSettings
from seabench.sim.bus import SimBus, corrupt_crc
from seabench.sim.twin import ILLEGAL_ADDRESS, ILLEGAL_VALUE, Twin

LINE = LineSettings(115200, "N", 2)


def make_bus(name: str, *units: int, **twin_kw) -> SimBus:
    bus = SimBus(name, LINE, wire_timing=True)
    for unit in units:
        twin = bus.add(Twin(unit, name=f"twin{unit}", **twin_kw))
        for a in range(0x40):
            twin.holding[a] = unit * 256 + a
        twin.writable.update(range(0x10))
    return bus


@pytest.mark.parametrize("retries", [0, 2])
async def test_silent_unit_times_out_within_its_timeout(bus_link, retries: int) -> None:
    bus = make_bus("f-silent", 1, 2)
    bus.devices[0].silent = True
    async with bus_link(bus) as link:
        dead = link.channel(DeviceSettings("leg1", 1, kind="ASD-B2", timeout_s=0.04,
                                           retries=retries))
        alive = link.channel(DeviceSettings("leg2", 2, kind="ASD-B2", timeout_s=0.25))
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        with pytest.raises(DeviceTimeout) as info:
            await dead.read(0x12, 10, name="P0-09")
        elapsed_s = loop.time() - t0
        assert await alive.read(0x12, 2) == [512 + 0x12, 512 + 0x13]
    tries = retries + 1
    if clock.is_virtual():
        # each try: t3.5 of bus silence, the 8-byte request on the wire, then the whole 40 ms
        assert elapsed_s == pytest.approx(tries * (LINE.t35_s + LINE.frame_s(8) + 0.04))
    assert bus.counters.unanswered == tries                  # every try reached the bus
    text = str(info.value)
    assert "bus f-silent: unit 1 (0x01) (leg1, ASD-B2), register 0x0012 P0-09" in text
    assert f"no reply within 40 ms ({tries} tries)" in text
    assert (dead.stats.timeouts, dead.stats.retries, dead.stats.ok) == (tries, retries, 0)
    assert dead.stats.last_error == text
    assert (alive.stats.ok, alive.stats.timeouts) == (1, 0)


async def test_absent_unit_is_silent_not_exception_04(bus_link) -> None:
    """pymodbus' own simulator answers exception 04 for an undefined id; a bus is silent."""
    bus = make_bus("f-absent", 1)
    async with bus_link(bus) as link:
        ghost = link.channel(DeviceSettings("ghost", 9, timeout_s=0.03, retries=0))
        with pytest.raises(DeviceTimeout, match="unit 9 "):
            await ghost.read(0, 1)
    assert bus.counters.unanswered == 1


async def test_exception_reply_is_rejected_with_its_code(bus_link) -> None:
    bus = make_bus("f-exc", 3)
    async with bus_link(bus) as link:
        ch = link.channel(DeviceSettings("load", 3, kind="ASD-B2", timeout_s=0.25))
        with pytest.raises(DeviceRejected) as info:
            await ch.read(0x0400, 2, name="P4-00")
        assert info.value.code == ILLEGAL_ADDRESS and info.value.function == rtu.READ_HOLDING
        assert str(info.value) == ("bus f-exc: unit 3 (0x03) (load, ASD-B2), register 0x0400 "
                                   "P4-00: DeviceRejected: exception 02 (illegal data address) "
                                   "to function 0x03")
        with pytest.raises(DeviceRejected, match="register 0x0030.*exception 02"):
            await ch.write(0x30, [1, 2])                  # not writable
        assert await ch.read(0, 1) == [768]               # the device still answers
    assert (ch.stats.exceptions, ch.stats.retries, ch.stats.ok) == (2, 0, 1)


async def test_one_corrupted_crc_is_retried_and_counted(bus_link) -> None:
    bus = make_bus("f-crc1", 1, 2)
    bus.manipulator = corrupt_crc(times=1, unit=1)
    async with bus_link(bus) as link:
        ch = link.channel(DeviceSettings("leg1", 1, timeout_s=0.25, retries=1))
        assert await ch.read(0, 4) == [256, 257, 258, 259]
    s = ch.stats
    assert (s.bad_frames, s.retries, s.ok, s.timeouts, s.transactions) == (1, 1, 1, 0, 2)


async def test_always_corrupted_crc_is_a_bad_frame(bus_link) -> None:
    """A bad reply ends its try when it arrives, not at the timeout: with a 60 s timeout per
    try, three tries that waited for it would take 3 minutes."""
    bus = make_bus("f-crc", 1, 2)
    bus.manipulator = corrupt_crc(times=10**9, unit=1)
    async with bus_link(bus) as link:
        ch = link.channel(DeviceSettings("imu", 1, kind="WT901C485", timeout_s=60.0, retries=2))
        other = link.channel(DeviceSettings("laser", 2, timeout_s=0.25))
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        with pytest.raises(BadFrame) as info:
            # a hang guard, not a measurement: 3 x 60 s if a try waited for its timeout
            async with asyncio.timeout(30.0):
                await ch.read(0x34, 12, name="AX")
        elapsed_s = loop.time() - t0
        assert await other.read(0, 1) == [512]
    text = str(info.value)
    assert text.startswith("bus f-crc: unit 1 (0x01) (imu, WT901C485), register 0x0034 AX: "
                           "BadFrame: CRC mismatch in 01 03 18")
    assert text.endswith("(after 3 tries)")
    assert (ch.stats.bad_frames, ch.stats.timeouts, ch.stats.retries) == (3, 0, 2)
    if clock.is_virtual():
        # each try: t3.5, the request (8 B), t3.5 for the device, the 12-word reply (29 B)
        try_s = 2 * LINE.t35_s + LINE.frame_s(8) + LINE.frame_s(29)
        assert elapsed_s == pytest.approx(3 * try_s)


async def test_over_long_read_against_the_device_limit(bus_link) -> None:
    """The ASD-B2 takes at most 10 words per access: unsplit, it says so with exception 03;
    with ``max_read_words`` configured the link splits and the values come back whole."""
    bus = make_bus("f-long", 1, max_read_words=10)
    async with bus_link(bus) as link:
        naive = link.channel(DeviceSettings("leg1", 1, timeout_s=0.25))
        with pytest.raises(DeviceRejected, match="register 0x0000.*exception 03") as info:
            await naive.read(0, 12)
        assert info.value.code == ILLEGAL_VALUE
        link.channels.clear()
        split = link.channel(DeviceSettings("leg1", 1, max_read_words=10, timeout_s=0.25))
        assert await split.read(0, 0x40) == [256 + a for a in range(0x40)]
    assert split.stats.ok == 7                            # 6 x 10 + 4 words


async def test_a_torn_reply_is_a_bad_frame_at_once(bus_link) -> None:
    """What pymodbus would drop silently (and time out on) is a bad frame on every link."""
    bus = make_bus("f-mangle", 1)
    bus.manipulator = lambda unit, reply: reply[:-3]
    async with bus_link(bus) as link:
        ch = link.channel(DeviceSettings("leg1", 1, timeout_s=0.05, retries=0))
        with pytest.raises(BadFrame, match="CRC mismatch|incomplete reply"):
            await ch.read(0, 10)
    assert (ch.stats.bad_frames, ch.stats.timeouts) == (1, 0)


async def test_a_reply_from_another_unit_is_skipped_as_a_late_one(bus_link) -> None:
    """A whole frame from another unit is a late reply to an earlier request (RTU has no
    transaction id): skipped, counted on that device, and the wait for the unit asked goes on;
    failing the try on it would send the retry into the late device's next reply."""
    bus = make_bus("f-other", 1, 5)
    bus.manipulator = lambda unit, reply: (rtu.add_crc(bytes([5]) + reply[1:-2]) if unit == 1
                                           else reply)
    async with bus_link(bus) as link:
        ch = link.channel(DeviceSettings("leg1", 1, timeout_s=0.05, retries=0))
        late = link.channel(DeviceSettings("leg5", 5, timeout_s=0.05))
        with pytest.raises(DeviceTimeout, match="only a late reply of unit 5 came, skipped"):
            await ch.read(0, 10)
        assert await late.read(0, 2) == [5 * 256, 5 * 256 + 1]   # the bus is in step
    assert (ch.stats.bad_frames, ch.stats.timeouts, late.stats.late_replies) == (0, 1, 1)
    assert late.stats.as_dict()["late_replies"] == 1


async def test_a_late_reply_stays_on_the_wire(bus_link) -> None:
    """A device that answers after its timeout still transmits then: the bus is free before
    that (another device answers), and a request sent while the late reply is on the wire
    collides with it and is lost."""
    bus = make_bus("f-late", 1, 2)
    bus.devices[0].response_delay_s = 0.060
    async with bus_link(bus) as link:
        slow = link.channel(DeviceSettings("leg1", 1, timeout_s=0.03, retries=0))
        other = link.channel(DeviceSettings("leg2", 2, timeout_s=0.02, retries=0))
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        with pytest.raises(DeviceTimeout):
            await slow.read(0x12, 10)
        assert await other.read(0x12, 2) == [512 + 0x12, 512 + 0x13]   # 30 ms before it
        assert bus.counters.collisions == 0
        if not clock.is_virtual():
            return   # the rest needs the request placed within the 2.4 ms of the late reply
        # the late reply: request (8 bytes) + t3.5 + 60 ms, then 25 bytes on the wire
        t_late = t0 + LINE.t35_s + LINE.frame_s(8) + LINE.t35_s + 0.060
        await clock.sleep_until(t_late + LINE.frame_s(25) / 2 - LINE.frame_s(8))
        with pytest.raises(DeviceTimeout):
            await other.read(0x12, 2)
        assert bus.counters.collisions == 1
        await clock.sleep_until(t_late + 0.05)
        assert await other.read(0x12, 2) == [512 + 0x12, 512 + 0x13]   # quiet again


def test_a_stalled_pty_server_trips_no_watchdog_of_a_drive_the_master_kept_feeding():
    """``bench sim serve`` may itself be held up (a loaded host, the GIL elsewhere) while the
    master goes on sending: its frames wait in the pty. The real drive received them on time,
    so its comm watchdog (P3-04 = 1 s) must not run out on the server's clock meanwhile; it
    still does when the master stops talking while the server runs."""
    import time

    from seabench.drivers.asd_b2 import M, AsdB2, device_settings
    from seabench.drivers.errors import DeviceError
    from seabench.drivers.link import open_link
    from seabench.sim.asd_b2 import AsdB2Twin
    from seabench.sim.pty import PtyBusServer
    from seabench.sim.world import World

    world = World()
    bus = SimBus("stalled", LineSettings(115200, "N", 2), world=world)
    twin = bus.add(AsdB2Twin(1))
    twin.holding[M.comm_fault_mode.address], twin.holding[M.comm_watchdog.address] = 1, 1
    world.advance_to(time.monotonic())

    async def go():
        async def poll_for(seconds: float) -> None:
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                try:
                    await drive.read_alarm()
                except DeviceError:
                    pass                    # no answer while the server is held up
                await asyncio.sleep(0.1)

        with PtyBusServer(bus) as server:
            async with open_link(f"serial://{server.path}?baudrate=115200&parity=N&stopbits=2",
                                 name=bus.name) as link:
                drive = AsdB2(link.channel(device_settings("leg1", 1, timeout_s=0.05,
                                                           retries=0)))
                await poll_for(0.5)
                with world.lock:            # the server's thread waits for the twins
                    await poll_for(1.5)     # and the master goes on sending
                    world.advance_to(time.monotonic())   # as `bench sim serve`'s ticker
                await poll_for(0.5)
                fed = (await drive.read_alarm())[0]
                await asyncio.sleep(1.5)    # the master stops; the server runs on
                starved = (await drive.read_alarm())[0]
                return fed, starved, server.stats.stalls

    fed, starved, stalls = asyncio.run(go())
    assert stalls >= 1
    assert fed == 0
    assert starved == 20
