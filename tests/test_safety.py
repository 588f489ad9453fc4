"""Safety: the state machine, each fault tripped on the simulated bench (full stack, in-process
link, virtual time), the controlled stop, the latched state, and the emergency stop."""
from __future__ import annotations

import asyncio

import numpy as np
import pytest

from seabench.bench.config import load_config
from seabench.bench.loop.motionspec import plan_motion
from seabench.bench.loop.supervision import MAX_ALARM_DEFERRALS
from seabench.bench.loop.safety import CommandRefused, SafetyMachine, State
from seabench.bench.loop.session import bench_session, enable_and_park, wait_for
from seabench.drivers import clock
from seabench.drivers.asd_b2 import AsdB2Map

CFG = load_config()


# -- the state machine alone ---------------------------------------------------------------
def test_normal_cycle_and_history_with_causes():
    sm = SafetyMachine()
    sm.command("enable", 0.0, "op")
    sm.reached_neutral(1.0)
    sm.command("start", 2.0, "op")
    sm.command("stop", 3.0, "op")
    sm.motion_finished(4.0)
    assert [t.target for t in sm.history] == [State.ENABLED, State.PARKED, State.RUNNING,
                                              State.TAPERING_OUT, State.PARKED]
    assert all(t.cause for t in sm.history)
    assert sm.history[0].who == "op"


def test_fault_latches_until_an_explicit_reset():
    sm = SafetyMachine()
    sm.command("enable", 0.0)
    sm.fault("leg2 following error", 1.0)
    sm.fault("a second cause", 1.1)  # the first cause is kept while latched
    assert sm.state is State.FAULT and sm.fault_cause == "leg2 following error"
    for cmd in ("enable", "start", "park"):
        with pytest.raises(CommandRefused, match="reset first"):
            sm.command(cmd, 2.0)
    sm.command("reset", 3.0)
    assert sm.state is State.DISABLED


def test_start_is_refused_unless_parked():
    sm = SafetyMachine()
    with pytest.raises(CommandRefused, match="start refused in state disabled"):
        sm.command("start", 0.0)


# -- faults on the full simulated stack -----------------------------------------------------
def leg_twins(rt):
    return [rt.simbench.twins[d.name] for d in rt.config.legs()]


def commanded_rpm(twin) -> float:
    return twin.get(AsdB2Map.speed_cmd_1)


async def run_until_fault(rt, timeout_s: float = 10.0) -> str:
    await wait_for(rt, {State.FAULT}, timeout_s)
    return rt.safety.fault_cause


async def assert_controlled_stop(rt, within_s: float = 3.0) -> None:
    """After a fault every leg comes to rest with its servo off, and the state stays latched."""
    await asyncio.sleep(within_s)
    for tw in leg_twins(rt):
        assert not tw.servo_on, f"{tw.name} servo still on"
        assert abs(tw.speed_rpm) < 1e-9
    assert rt.safety.state is State.FAULT
    with pytest.raises(CommandRefused):
        rt.enable()


def play_then(inject, *, parked: bool = False):
    """Run a moderate sea state, call ``inject(rt)`` a few seconds in, return (cause, rt)."""
    async def go():
        async with bench_session(CFG, sim=True) as rt:
            await enable_and_park(rt)
            if not parked:
                planned = plan_motion({"preset": "moderate", "duration_s": 30}, default_taper_s=2)
                rt.start(planned.motion, planned.duration_s)
                await asyncio.sleep(6.0)
                assert rt.safety.state is State.RUNNING
            inject(rt)
            cause = await run_until_fault(rt)
            await assert_controlled_stop(rt)
            transitions = [t.as_dict() for t in rt.safety.history]
            return cause, transitions
    return clock.run(go(), virtual=True)


def test_following_error_trips_and_stops():
    def slip(rt):  # the cylinder slips 8 mm (a coupling let go): a following error
        leg_twins(rt)[2].position_mm += 8.0
    cause, history = play_then(slip)
    assert cause.startswith("leg3 following error") and "exceeds 5.00 mm" in cause
    assert history[-1]["to"] == "fault" and history[-1]["cause"] == cause


def test_drive_alarm_trips():
    def alarm(rt):
        leg_twins(rt)[4].inject_alarm(6)  # AL006 overload
    cause, _ = play_then(alarm, parked=True)
    assert cause.startswith("leg5 drive alarm AL006")


def test_alarm_polls_yield_to_a_late_cycle_but_not_for_long():
    """At 15 Hz (66.7 ms) a leg bus's reads and writes take 57.3 ms, which leaves no room for
    the 13.2 ms alarm poll plus the next cycle's 10 ms silence: the poll is put off, at most
    MAX_ALARM_DEFERRALS cycles in a row, so an alarm is still caught. At the default 10 Hz
    there is room, and no poll is put off once parked (the cycles that switch the servos on
    write more, and may put theirs off)."""
    def at(rate_hz: float):
        return CFG.model_copy(update={"loop": CFG.loop.model_copy(update={"rate_hz": rate_hz})})

    async def go(cfg, inject: bool):
        async with bench_session(cfg, sim=True) as rt:
            await enable_and_park(rt)
            await asyncio.sleep(2.0)
            deferred, cycles0 = rt.stats.alarm_polls_deferred, rt.stats.cycles
            if not inject:
                await asyncio.sleep(5.0)
                return rt.stats.alarm_polls_deferred - deferred, rt.stats.cycles - cycles0, None
            leg_twins(rt)[4].inject_alarm(6)  # legs-c: leg5 and leg6 take turns
            cause = await run_until_fault(rt)
            return deferred, rt.stats.cycles - cycles0, cause
    deferred, cycles, cause = clock.run(go(at(15.0), True), virtual=True)
    assert deferred > 0
    assert cause.startswith("leg5 drive alarm AL006")
    assert cycles <= 2 * (MAX_ALARM_DEFERRALS + 1) + 1
    deferred, cycles, _ = clock.run(go(CFG, False), virtual=True)
    assert deferred == 0 and cycles >= 49


def test_a_stalled_cycle_faults_and_logs_where_it_waits(caplog):
    """Something else holds bus legs-b for 5 s (nothing in seabench does; a stuck client
    could): the cycle waits on it, the stall watch faults the bench after 2 s and logs the
    runtime task's chain of awaits, down to the bus lock."""
    async def go():
        async with bench_session(CFG, sim=True) as rt:
            await enable_and_park(rt)
            async with rt.devices.links["legs-b"]._lock:
                await asyncio.sleep(5.0)
            await asyncio.sleep(1.0)
            return rt.safety.state, rt.safety.fault_cause, rt.stalls
    state, cause, stalls = clock.run(go(), virtual=True)
    assert state is State.FAULT and cause.startswith("control loop stalled: a cycle unfinished")
    assert stalls == 1
    report = next(r.getMessage() for r in caplog.records if "control loop stalled" in r.getMessage()
                  and "tasks:" in r.getMessage())
    tasks = dict(line.strip().split(": ", 1) for line in report.splitlines()[1:])
    assert "_read_phase" in tasks["runtime"]
    assert "transact" in tasks["read legs-b"] and "acquire" in tasks["read legs-b"]


def test_sigusr1_logs_every_task_of_the_running_bench(caplog):
    import os
    import signal

    async def go():
        async with bench_session(CFG, sim=True) as rt:
            await enable_and_park(rt)
            os.kill(os.getpid(), signal.SIGUSR1)
            await asyncio.sleep(0.5)
    clock.run(go(), virtual=True)
    dump = next(r.getMessage() for r in caplog.records
                if r.getMessage().startswith("tasks (SIGUSR1)"))
    assert "runtime: " in dump and "poll-attitude: " in dump and "stall-watch: " in dump


def test_a_session_ends_even_when_its_runtime_cannot_stop(caplog):
    """A bus held for 60 s keeps the runtime in its cycle, and then in switching the servos
    off: leaving the session cancels it after STOP_TIMEOUT_S, then gives up on it after as
    long again, instead of hanging."""
    from seabench.bench.loop.session import STOP_TIMEOUT_S

    async def go():
        loop = asyncio.get_running_loop()
        lock = None

        async def hold() -> None:
            async with lock:
                await asyncio.sleep(60.0)
        async with bench_session(CFG, sim=True) as rt:
            await enable_and_park(rt)
            lock = rt.devices.links["legs-b"]._lock
            holder = asyncio.create_task(hold())
            await asyncio.sleep(1.0)
            t_exit = loop.time()
        took = loop.time() - t_exit
        await holder
        return took
    took = clock.run(go(), virtual=True)
    assert STOP_TIMEOUT_S < took <= 2 * STOP_TIMEOUT_S + 0.5
    messages = [r.getMessage() for r in caplog.records]
    assert any(m.startswith("the runtime did not stop within") for m in messages)
    assert any("abandoned" in m for m in messages)


def test_silent_leg_trips_after_the_configured_cycles():
    def unplug(rt):
        leg_twins(rt)[0].silent = True
    cause, _ = play_then(unplug)
    n = CFG.loop.silent_cycles + 1
    assert cause.startswith(f"leg1 silent for {n} cycles") and "DeviceTimeout" in cause


def test_stale_attitude_sensor_trips():
    def unplug(rt):
        rt.simbench.twins["attitude"].silent = True
    cause, _ = play_then(unplug)
    assert cause.startswith("attitude sensor stale")


def test_envelope_limit_trips():
    def drift(rt):
        # every leg jumps to the lengths of heave +110 mm: the measured pose leaves the envelope
        from seabench.controllers import kinematics as kin
        pose = np.array([0, 0, 0.110, 0, 0, 0])
        ext = (kin.inverse_kinematics(rt.geom, pose) - rt.geom.leg_min_m) * 1e3
        for tw, e in zip(leg_twins(rt), ext):
            tw.position_mm = float(e)
    cause, _ = play_then(drift, parked=True)
    assert cause.startswith("limit: heave measured 110.0 mm exceeds the envelope +-100.0 mm")


async def _playing_rough(rt) -> None:
    """Parked, then 5.3 s into a 30 s rough play (past its 2 s taper in: the legs move)."""
    await enable_and_park(rt)
    planned = plan_motion({"preset": "rough", "duration_s": 30}, default_taper_s=2)
    rt.start(planned.motion, planned.duration_s)
    await asyncio.sleep(5.3)


def test_emergency_stop_zeroes_every_leg_within_one_loop_period():
    async def go():
        async with bench_session(CFG, sim=True) as rt:
            await _playing_rough(rt)
            moving = [abs(commanded_rpm(tw)) for tw in leg_twins(rt)]
            assert max(moving) > 1.0, "legs should be moving before the stop"
            loop = asyncio.get_running_loop()
            t_stop = loop.time()
            rt.estop("test")
            while any(commanded_rpm(tw) for tw in leg_twins(rt)):
                await asyncio.sleep(0.0005)
            zeroed = loop.time() - t_stop
            while any(tw.servo_on for tw in leg_twins(rt)):
                await asyncio.sleep(0.0005)
            servo_off = loop.time() - t_stop
            await asyncio.sleep(1.0)  # nothing writes a speed again afterwards
            speeds = [commanded_rpm(tw) for tw in leg_twins(rt)]
            return zeroed, servo_off, speeds, rt.safety.state, rt.safety.fault_cause
    zeroed, servo_off, speeds, state, cause = clock.run(go(), virtual=True)
    period = 1.0 / CFG.loop.rate_hz
    print(f"e-stop: speed commands zeroed after {zeroed * 1e3:.1f} ms, servos off after "
          f"{servo_off * 1e3:.1f} ms (period {period * 1e3:.1f} ms)")
    assert zeroed <= period, f"speed commands zeroed after {zeroed * 1e3:.1f} ms"
    assert servo_off <= 2 * period, f"servos off after {servo_off * 1e3:.1f} ms"
    assert speeds == [0.0] * 6
    assert state is State.FAULT and cause == "emergency stop requested"


def test_a_burst_of_estops_queues_one_zeroing_and_the_loop_keeps_its_period():
    """600 e-stops at once (a held key, many clients): the zeroing under way serves them all
    (one set of writes, not 600 queued on the buses), every leg is zeroed within a period as
    for one, the loop's cycles keep their period, and an e-stop after it zeroes again."""
    async def go():
        async with bench_session(CFG, sim=True) as rt:
            await _playing_rough(rt)
            loop = asyncio.get_running_loop()
            ok = [leg.channel.stats.ok for leg in rt.legs]
            t_stop, cycles = loop.time(), rt.stats.cycles
            for i in range(600):
                rt.estop(f"client {i}")
            first = rt.last_estop
            while any(commanded_rpm(tw) for tw in leg_twins(rt)):
                await asyncio.sleep(0.0005)
            zeroed = loop.time() - t_stop
            await asyncio.sleep(1.0)
            sent = [leg.channel.stats.ok - n for leg, n in zip(rt.legs, ok)]
            period_max_ms = rt.stats.summary()["period_max_ms"]
            ran = rt.stats.cycles - cycles
            rt.estop("again")
            again = rt.last_estop
            while again["zeroed_monotonic_s"] is None:
                await asyncio.sleep(0.01)
            return zeroed, first, sent, period_max_ms, ran, again
    zeroed, first, sent, period_max_ms, ran, again = clock.run(go(), virtual=True)
    period = 1.0 / CFG.loop.rate_hz
    assert zeroed <= period, f"speed commands zeroed after {zeroed * 1e3:.1f} ms"
    assert first["who"] == "client 0" and first["joined"] == 599
    assert first["drives_zeroed"] == first["drives"] and first["zeroed_monotonic_s"]
    # over the 1.1 s after the burst each leg did one zeroing (speed 0, servo off) and the
    # cycles' reads, as after a single e-stop (27 transactions): 600 queued zeroings were
    # 1200 writes per leg, and the last leg was zeroed 8.3 s after the burst
    assert all(n < 40 for n in sent), sent
    # the cycles go on: one slot missed, as a single e-stop's writes miss it
    assert ran >= 9 and period_max_ms <= 2e3 * period + 1.0, (ran, period_max_ms)
    assert again is not first and again["who"] == "again" and again["joined"] == 0


def test_reset_then_enable_again_after_a_fault():
    async def go():
        async with bench_session(CFG, sim=True) as rt:
            await enable_and_park(rt)
            rt.estop()
            await asyncio.sleep(0.5)
            rt.reset("op")
            await enable_and_park(rt)
            return rt.safety.state, [t.target.value for t in rt.safety.history]
    state, targets = clock.run(go(), virtual=True)
    assert state is State.PARKED
    assert targets[-4:] == ["fault", "disabled", "enabled", "parked"]


# -- the state machine alone, command by command (the diagram in bench/safety.py) -----------
D, E, P, R, T, F = (State.DISABLED, State.ENABLED, State.PARKED, State.RUNNING,
                    State.TAPERING_OUT, State.FAULT)
#: (state, command) -> the state it leads to, or None when accepted and nothing changes;
#: a pair not listed is refused
ACCEPTED = {
    (D, "enable"): E,
    (E, "park"): E, (P, "park"): None,          # park again from Enabled restarts the move
    (P, "start"): R,
    (R, "stop"): T, (T, "stop"): None, (P, "stop"): None, (E, "stop"): None,
    (P, "disable"): D, (E, "disable"): D, (D, "disable"): None,
    (F, "reset"): D, (D, "reset"): None,        # in Disabled: clears drive alarms only
    **{(s, "estop"): F for s in State},
}
COMMANDS = ("enable", "park", "start", "stop", "disable", "reset", "estop")


def machine_in(state: State) -> SafetyMachine:
    """A machine brought to ``state`` by the documented path (not by assignment)."""
    sm = SafetyMachine()
    path = {D: [], E: ["enable"], P: ["enable", "neutral"], R: ["enable", "neutral", "start"],
            T: ["enable", "neutral", "start", "stop"], F: ["enable", "fault"]}[state]
    for step in path:
        if step == "neutral":
            sm.reached_neutral(0.5)
        elif step == "fault":
            sm.fault("leg4 following error", 0.5)
        else:
            sm.command(step, 0.5)
    assert sm.state is state
    return sm


class TestStateMachine:
    @pytest.mark.parametrize("state", list(State), ids=lambda s: s.value)
    @pytest.mark.parametrize("command", COMMANDS)
    def test_each_command_in_each_state(self, state, command):
        sm = machine_in(state)
        seen = []
        sm.listeners.append(seen.append)
        before = len(sm.history)
        if (state, command) not in ACCEPTED:
            with pytest.raises(CommandRefused, match=rf"^{command} refused in state "
                                                     rf"{state.value}"):
                sm.command(command, 7.0, "op")
            assert sm.state is state and len(sm.history) == before and not seen
            return
        target = ACCEPTED[(state, command)]
        tr = sm.command(command, 7.0, "op")
        if target is None:
            assert tr is None and sm.state is state and len(sm.history) == before
            assert not seen
            return
        assert (tr.t_s, tr.source, tr.target, tr.who) == (7.0, state, target, "op")
        assert sm.state is target and sm.history[-1] is tr and seen == [tr]
        assert command in tr.cause or (command == "estop" and "emergency stop" in tr.cause)

    def test_a_refusal_says_where_the_command_is_allowed(self):
        sm = machine_in(R)
        with pytest.raises(CommandRefused) as err:
            sm.command("enable", 1.0)
        assert str(err.value) == "enable refused in state running; allowed in: disabled"
        with pytest.raises(CommandRefused) as err:
            machine_in(D).command("stop", 1.0)
        assert str(err.value).endswith("allowed in: enabled, parked, running, tapering_out")

    def test_in_fault_a_refusal_gives_the_cause_and_asks_for_a_reset(self):
        with pytest.raises(CommandRefused) as err:
            machine_in(F).command("enable", 1.0)
        assert str(err.value) == ("enable refused in state fault (fault: leg4 following error; "
                                  "reset first); allowed in: disabled")

    def test_an_unknown_command_is_refused_by_name(self):
        with pytest.raises(CommandRefused, match=r"^unknown command 'jump'$"):
            SafetyMachine().command("jump", 0.0)

    def test_estop_latches_with_its_cause_and_reset_clears_both(self):
        sm = machine_in(R)
        tr = sm.command("estop", 2.0, "panel")
        assert (tr.target, tr.cause, tr.who, tr.t_s) == (F, "emergency stop requested", "panel",
                                                         2.0)
        assert sm.estopped is True and sm.fault_cause == "emergency stop requested"
        sm.fault("a later cause", 2.5)                   # latched: the first cause stays
        assert sm.fault_cause == "emergency stop requested" and sm.history[-1] is tr
        reset = sm.command("reset", 3.0, "op")
        assert (reset.source, reset.target, reset.cause) == (F, D, "reset by operator")
        assert sm.estopped is False and sm.fault_cause == ""

    def test_a_fault_records_its_cause_and_time(self):
        sm = machine_in(P)
        tr = sm.fault("attitude sensor stale", 4.25)
        assert (tr.source, tr.target, tr.cause, tr.t_s, tr.who) == \
            (P, F, "attitude sensor stale", 4.25, "")
        assert sm.fault_cause == "attitude sensor stale" and not sm.estopped
        assert sm.fault("again", 5.0) is None

    def test_who_defaults_to_nobody(self):
        sm = SafetyMachine()
        assert sm.command("enable", 0.0).who == ""

    @pytest.mark.parametrize("state", list(State), ids=lambda s: s.value)
    def test_neutral_and_motion_end_only_act_where_the_diagram_says(self, state):
        sm = machine_in(state)
        tr = sm.reached_neutral(9.0)
        if state is E:
            assert (tr.target, tr.cause, tr.t_s) == (P, "at neutral", 9.0)
        else:
            assert tr is None and sm.state is state
        sm = machine_in(state)
        tr = sm.motion_finished(9.0)
        if state in (R, T):
            assert (tr.target, tr.t_s) == (P, 9.0) and "finished" in tr.cause
        else:
            assert tr is None and sm.state is state

    @pytest.mark.parametrize("state", list(State), ids=lambda s: s.value)
    def test_servos_are_on_from_enable_until_disable_or_a_fault(self, state):
        assert machine_in(state).servos_should_be_on is (state in (E, P, R, T))

    def test_a_transition_as_plain_data(self):
        tr = machine_in(E).history[-1]
        assert tr.as_dict() == {"t_s": 0.5, "from": "disabled", "to": "enabled",
                                "cause": tr.cause, "who": ""}
        assert tr.cause.startswith("enable")
