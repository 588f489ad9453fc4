"""The drives' lifecycle across sessions, as on hardware where the drives outlive the PC's
process: sessions in a row against the same twins, a crashed session's AL020 cleared by the
next one's Reset, a power-cycled drive re-commissioned before any write, a lost and returning
port, exception replies reported as such. Full stack on the simulated bench; in-process on
virtual time except the port loss, which needs a real pseudo-terminal."""
from __future__ import annotations

import asyncio

import pytest

from seabench.bench.config import load_config
from seabench.bench.loop.motionspec import plan_motion
from seabench.bench.loop.supervision import SANITY_SPEED_FACTOR
from seabench.bench.loop.safety import CommandRefused, State
from seabench.bench.loop.session import (bench_session, enable_and_park, make_simulated, on_ports, play,
                           wait_for)
from seabench.drivers import clock, rtu
from seabench.drivers.asd_b2 import MONITOR_SELECTS, RAM_ONLY, AsdB2Map as M
from seabench.sim.asd_b2 import AsdB2Twin

CFG = load_config()
P2_30, P1_09 = M.param_inhibit.address, M.speed_cmd_1.address


def codes(name: str) -> tuple[int, ...]:
    return next(d.options.monitor_codes for d in CFG.devices if d.name == name)


def drive_twins(sb) -> dict[str, AsdB2Twin]:
    return {name: t for name, t in sb.twins.items() if isinstance(t, AsdB2Twin)}


def short_motion():
    return plan_motion({"preset": "moderate", "duration_s": 6}, default_taper_s=1)


async def until(predicate, timeout_s: float, step_s: float = 0.05) -> None:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while not predicate():
        assert loop.time() < deadline, "condition not met in time"
        await asyncio.sleep(step_s)


def test_two_sessions_in_a_row_end_parked_and_leave_the_drives_clean():
    sim_cfg, sb = make_simulated(CFG)

    async def go() -> list[str]:
        states = []
        for _ in range(2):
            async with bench_session(sim_cfg, simbench=sb) as rt:
                assert rt.safety.state is State.DISABLED, rt.safety.fault_cause
                await enable_and_park(rt)
                result = await play(rt, short_motion())
                states.append(result["state"])
            # the session is over: 3 s pass without a request (the watchdog's unit is 1 s)
            await asyncio.sleep(3.0)
            sb.world.advance_to(asyncio.get_running_loop().time())
            for name, twin in drive_twins(sb).items():
                assert twin.alarm == 0, f"{name} AL{twin.alarm:03d} after a clean exit"
                assert twin.get(M.comm_watchdog) == 0, f"{name} P3-04 still armed"
                assert not twin.servo_on and abs(twin.speed_rpm) < 1e-9
        return states
    assert clock.run(go(), virtual=True) == ["parked", "parked"]


def test_a_crashed_sessions_al020_is_reported_at_connect_and_cleared_by_reset():
    sim_cfg, sb = make_simulated(CFG)
    twins = drive_twins(sb)

    async def go():
        loop = asyncio.get_running_loop()
        async with bench_session(sim_cfg, simbench=sb) as rt:
            await enable_and_park(rt)
            # the bench PC dies: nothing reaches the drives any more (its clean exit cannot
            # either); 2 s later every armed watchdog has stopped its drive on AL020
            for twin in twins.values():
                twin.silent = True
            await asyncio.sleep(2.0)
            sb.world.advance_to(loop.time())
            assert all(t.alarm == 20 for t in twins.values())
        for twin in twins.values():
            twin.silent = False
        async with bench_session(sim_cfg, simbench=sb) as rt:
            cause = rt.safety.fault_cause
            notices = [n["text"] for n in rt.notices]
            with pytest.raises(CommandRefused, match="leg1: drive alarm AL020"):
                rt.enable()
            report = await rt.reset("op")
            state_after_reset = rt.safety.state
            await enable_and_park(rt)
            return cause, notices, report, state_after_reset, rt.safety.state
    cause, notices, report, after_reset, final = clock.run(go(), virtual=True)
    assert cause.startswith("leg1: drive alarm AL020 (serial communication time out), "
                            "leg2: drive alarm AL020 (serial communication time out)")
    assert cause.endswith("present at connect; Reset clears it")
    assert "load: drive alarm AL020 (serial communication time out) present at connect" in notices
    assert sorted(report) == sorted(f"{n}: drive alarm AL020 (serial communication time out) "
                                    f"cleared by reset" for n in twins)
    assert after_reset is State.DISABLED and final is State.PARKED


def test_an_alarm_that_persists_after_reset_is_reported_and_refuses_enable():
    async def go():
        async with bench_session(CFG, sim=True) as rt:
            leg2, bus = rt.simbench.twins["leg2"], rt.simbench.buses[rt.devices.bus_of("leg2")]

            def overload_persists(unit: int, reply: bytes) -> bytes:
                # the overload is still there: the drive raises it again once ARST clears it
                if unit == leg2.unit and reply[1] == rtu.WRITE_SINGLE and leg2.alarm == 0:
                    leg2.inject_alarm(6)
                return reply
            await enable_and_park(rt)
            leg2.inject_alarm(6)
            await wait_for(rt, {State.FAULT}, 2.0)
            cause = rt.safety.fault_cause
            bus.manipulator = overload_persists
            report = await rt.reset("op")
            bus.manipulator = None
            with pytest.raises(CommandRefused) as refused:
                rt.enable()
            await asyncio.sleep(1.0)  # the alarm is known: the polls do not fault again
            return cause, report, str(refused.value), rt.safety.state
    cause, report, refused, state = clock.run(go(), virtual=True)
    assert cause.startswith("leg2 drive alarm AL006")
    assert report == ["leg2: drive alarm AL006 (overload) persists after reset"]
    assert "leg2: drive alarm AL006 (overload) persists; Reset clears it" in refused
    assert state is State.DISABLED


def test_a_power_cycled_drive_is_re_commissioned_before_any_write():
    async def go():
        async with bench_session(CFG, sim=True) as rt:
            leg3 = rt.simbench.twins["leg3"]
            await enable_and_park(rt)
            drv = rt.devices.drivers["leg3"]
            leg3.write_log.clear()
            leg3.power_cycle()  # P2-30 = 0, factory monitors, PUU re-zeroed
            t0 = rt.now()
            await wait_for(rt, {State.FAULT}, 1.0)
            fault_after_s, cause = rt.now() - t0, rt.safety.fault_cause
            await until(lambda: drv.commissioned, 5.0)
            writes = list(leg3.write_log)
            await rt.reset("op")
            await enable_and_park(rt, timeout_s=20.0)
            await asyncio.sleep(2.0)
            speeds = [abs(fb.speed_mm_s) for fb in rt.feedback]
            notices = [n["text"] for n in rt.notices]
            return fault_after_s, cause, writes, rt.safety.state, speeds, notices, leg3
    fault_after_s, cause, writes, state, speeds, notices, leg3 = clock.run(go(), virtual=True)
    assert fault_after_s < 0.5 and cause.startswith("leg3: ")
    assert leg3.eeprom_writes == 0
    first = next(k for k, (a, v) in enumerate(writes) if a == P2_30)
    assert writes[first] == (P2_30, (RAM_ONLY,))
    assert not any(P1_09 in (a, a + len(v) - 1) for a, v in writes[:first])
    assert "leg3: re-commissioned (settings written and read back)" in notices
    assert state is State.PARKED
    assert max(speeds) < SANITY_SPEED_FACTOR * CFG.platform.leg_speed_max_mm_s
    assert [leg3.holding[r.address] for r in MONITOR_SELECTS] == list(
        codes("leg3"))
    assert leg3.holding[P2_30] == RAM_ONLY


def test_a_drive_power_cycled_between_sessions_is_not_driven_into_its_end_stop():
    """leg4's drive power-cycled while no session ran: it counts from zero where its leg stands
    at mid-stroke. The next session's Enable is refused naming leg4 (its reading disagrees
    with the attitude sensor by its travel), and nothing moves; the other legs were fine."""
    sim_cfg, sb = make_simulated(CFG)
    leg4 = drive_twins(sb)["leg4"]

    async def go():
        async with bench_session(sim_cfg, simbench=sb) as rt:
            await enable_and_park(rt)
        travel_mm = leg4.travel_mm
        leg4.power_cycle()      # between sessions: P2-30 = 0, PUU re-zeroed at mid-stroke
        async with bench_session(sim_cfg, simbench=sb) as rt:
            await asyncio.sleep(1.0)       # a few cycles: legs read, attitude polled
            with pytest.raises(CommandRefused) as refused:
                rt.enable("op")
            await asyncio.sleep(1.0)
            return travel_mm, str(refused.value), rt.safety.state, leg4.travel_mm, leg4.alarm
    travel_mm, refused, state, after_mm, alarm = clock.run(go(), virtual=True)
    assert "enable refused: the legs' pose" in refused and "attitude sensor" in refused
    assert "leg4, reading 0.0 mm (the others 9" in refused, refused
    assert "origin is likely lost" in refused, refused
    assert state is State.DISABLED and alarm == 0
    assert after_mm == pytest.approx(travel_mm, abs=0.01)       # nothing moved


async def _silent_leg5(rt):
    """Park the bench, then silence leg5 until the bench faults and leg5's commissioning is
    forgotten (what a drive that stops answering does); leg5's twin."""
    await enable_and_park(rt)
    leg5 = rt.simbench.twins["leg5"]
    leg5.silent = True
    await wait_for(rt, {State.FAULT}, 2.0)
    await until(lambda: not rt.devices.drivers["leg5"].commissioned, 5.0)
    return leg5


def test_reset_names_a_drive_it_could_not_reach():
    """leg5 silent after a fault: Reset clears what it can and says that leg5's alarm was
    neither read nor cleared (re-commissioning), so the refused Enable after it is no
    surprise; once leg5 answers again, Reset and Enable park the bench."""
    async def go():
        async with bench_session(CFG, sim=True) as rt:
            leg5 = await _silent_leg5(rt)
            report = await rt.reset("op")
            with pytest.raises(CommandRefused) as refused:
                rt.enable("op")
            leg5.silent = False
            await until(lambda: rt.devices.drivers["leg5"].commissioned, 10.0)
            await rt.reset("op")
            await enable_and_park(rt, timeout_s=20.0)
            return report, str(refused.value), rt.safety.state
    report, refused, state = clock.run(go(), virtual=True)
    [line] = [x for x in report if x.startswith("leg5: ")]
    assert line.startswith("leg5: alarm not read nor cleared: ") and "Enable waits" in line
    assert "leg5: not commissioned" in refused or "leg5: re-commissioning" in refused, refused
    assert state is State.PARKED


@pytest.mark.parametrize("offset_ms", range(0, 200, 20))
def test_a_reset_returns_with_no_device_still_being_commissioned(offset_ms):
    """leg5 silent (Fault, its commissioning forgotten), answering again ``offset_ms`` before
    the Reset: the loop may start commissioning it again from a task while the Reset clears
    the alarms. The Reset ends only once that task is done, so a Reset then Enable (``bench
    play --reset``) is never refused "leg5: re-commissioning" (a CI run's failure, and here
    one offset of ten before the fix), whatever the timing."""
    async def go():
        async with bench_session(CFG, sim=True) as rt:
            leg5 = await _silent_leg5(rt)
            await asyncio.sleep(0.6)            # its attempts fail while it is silent
            leg5.silent = False
            await asyncio.sleep(offset_ms / 1000)
            await rt.reset("op")
            after = rt.not_ready()
            if rt.safety.state is State.DISABLED and not after:
                await enable_and_park(rt, who="op", timeout_s=20.0)
            return after, rt.safety.state
    after, state = clock.run(go(), virtual=True)
    assert not any("re-commissioning" in x for x in after), after
    # commissioned by then (the bench parks), or between two attempts, to be tried again
    # from the next cycle (Enable refused naming it, as before)
    assert state is State.PARKED or after == ["leg5: not commissioned"], (state, after)


def test_an_exception_reply_is_reported_with_its_code_not_as_silence():
    async def go() -> str:
        async with bench_session(CFG, sim=True) as rt:
            leg2, bus = rt.simbench.twins["leg2"], rt.simbench.buses[rt.devices.bus_of("leg2")]

            def refuse_reads(unit: int, reply: bytes) -> bytes:
                if unit == leg2.unit and reply[1] == rtu.READ_HOLDING:
                    return rtu.add_crc(bytes([unit, rtu.READ_HOLDING | 0x80, 2]))
                return reply
            await enable_and_park(rt)
            bus.manipulator = refuse_reads
            await wait_for(rt, {State.FAULT}, 2.0)
            return rt.safety.fault_cause
    cause = clock.run(go(), virtual=True)
    assert cause.startswith("leg2: exception 02 illegal data address at P0-09..P0-13 "
                            "(4 replies in a row)")
    assert "silent" not in cause


async def test_a_lost_port_faults_naming_it_and_the_bench_recovers_when_it_returns(tmp_path):
    from seabench.sim.pty import PtyBusServer
    sim_cfg, sb = make_simulated(CFG)
    links = {name: tmp_path / name for name in sb.buses}
    servers = {name: PtyBusServer(bus, link_path=links[name]) for name, bus in sb.buses.items()}
    paths = {name: server.start() for name, server in servers.items()}
    pty_cfg = on_ports(CFG, paths, timeout_ms=100)
    bus = next(d.bus for d in CFG.devices if d.name == "leg1")
    leg1 = sb.twins["leg1"]
    try:
        async with bench_session(pty_cfg) as rt:
            await enable_and_park(rt, timeout_s=30.0)
            servers[bus].stop()
            t0 = rt.now()
            await wait_for(rt, {State.FAULT}, 5.0)
            assert rt.now() - t0 < 2.0
            assert rt.safety.fault_cause == f"bus {bus}: port {links[bus]} lost"
            with pytest.raises(CommandRefused, match="leg1: "):
                await rt.reset("op")
                rt.enable()
            leg1.write_log.clear()
            servers[bus] = PtyBusServer(sb.buses[bus], link_path=links[bus])
            servers[bus].start()
            drv = rt.devices.drivers["leg1"]
            await until(lambda: drv.commissioned, 10.0)
            if rt.safety.state is State.FAULT:
                await rt.reset("op")
            await enable_and_park(rt, timeout_s=30.0)
            assert rt.safety.state is State.PARKED
        assert (P2_30, (RAM_ONLY,)) in list(leg1.write_log)  # re-commissioned, not trusted
        assert [leg1.holding[r.address] for r in MONITOR_SELECTS] == list(
            codes("leg1"))
    finally:
        for server in servers.values():
            server.stop()
