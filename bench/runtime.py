"""The fixed-rate control loop: read every leg, compute, write every speed command.

Each cycle (rate from the configuration):
1. read phase: every leg's feedback, all buses concurrently (one request in flight per bus);
2. compute: measured pose (forward kinematics), the state machine's targets, the controllers;
3. write phase: every leg's speed command, all buses concurrently; then one drive per bus has
   its alarm register polled (round robin).
The attitude sensor, the laser and the strain logger are polled by their own tasks at their
own rates. Nothing that can block (disk, serialisation, plotting) runs here: the recorder and
the dashboard get non-blocking snapshots.
"""
from __future__ import annotations

import asyncio
import gc
import logging
import os
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from controllers import kinematics as kin
from controllers.leg_control import DRIVE_LAG_S, LegController, make_controller
from controllers.preflight import Envelope, check as preflight_check
from controllers.seastate import DOFS
from drivers import rtu
from drivers.clock import sleep_until
from drivers.errors import DeviceError

from .config import BenchConfig
from .devices import BenchDevices
from .loopstats import LoopStats
from .safety import CommandRefused, SafetyMachine, State
from .taskdump import dump_tasks_on_sigusr1, task_stacks

log = logging.getLogger(__name__)

PARK_SPEED_MM_S = 20.0
LIMIT_MARGIN = 1.05     # measured pose may overshoot the envelope by 5 % before it trips
PARK_TOLERANCE_MM = 0.3
#: a drive's alarm poll waits for a cycle with time for it at most this many cycles in a row
MAX_ALARM_DEFERRALS = 3
#: a cycle still unfinished after this long (and 10 periods) is reported as a stalled loop
STALL_S = 2.0
STOP_DECEL_MM_S2 = 400.0


@dataclass
class SensorState:
    value: Any = None
    t_s: float | None = None
    misses: int = 0
    error: str = ""


@dataclass
class History:
    """What the runtime keeps in memory for metrics (the recorder keeps everything)."""

    t_s: list[float] = field(default_factory=list)
    pose_cmd: list[np.ndarray] = field(default_factory=list)
    pose_meas: list[np.ndarray] = field(default_factory=list)
    leg_target_mm: list[np.ndarray] = field(default_factory=list)
    leg_meas_mm: list[np.ndarray] = field(default_factory=list)
    attitude: list[tuple[float, float, float, float]] = field(default_factory=list)  # t, r, p, y
    laser: list[tuple[float, float]] = field(default_factory=list)
    strain: list[tuple[float, dict]] = field(default_factory=list)


class Runtime:
    def __init__(self, config: BenchConfig, devices: BenchDevices, *,
                 controller: str | None = None):
        self.config = config
        self.devices = devices
        self.geom = kin.PlatformGeometry.from_config(config.platform)
        self.envelope = Envelope.from_config(config.platform)
        self.rate_hz = config.loop.rate_hz
        self.period_s = 1.0 / self.rate_hz
        self.legs = devices.legs
        self.n = len(self.legs)
        self.leg_names = [d.name for d in config.legs()]
        self.leg_bus = [d.bus for d in config.legs()]
        self._bus_legs: dict[str, list[int]] = {}  # bus -> indices of its legs
        for i, b in enumerate(self.leg_bus):
            self._bus_legs.setdefault(b, []).append(i)
        self.controller_name = controller or config.loop.controller
        self.controller = LegController(make_controller(self.controller_name, self.n),
                                        speed_limit_m_s=config.platform.leg_speed_max_mm_s * 1e-3)
        # the drive samples (or applies) a request when its last byte has arrived: one request
        # frame after the request went out (FC03 of 10 words: 8 B; FC10 P1-09: 13 B). Timed
        # from the request, not from the reply, because a host or a USB adapter's latency
        # timer delays the reply's arrival, not the drive's sampling.
        self._read_lag_s = np.array([devices.links[b].line.frame_s(8) for b in self.leg_bus])
        self._write_lag_s = np.array([devices.links[b].line.frame_s(13) for b in self.leg_bus])
        self.t_sample = np.zeros(self.n)
        self.t_applied = np.zeros(self.n)
        self.latency = np.full(self.n, 0.5 / config.loop.rate_hz)
        self._t_last_cycle: float | None = None
        self.safety = SafetyMachine()
        self.stats = LoopStats(self.rate_hz)
        self.history = History()
        #: called as ``fn(t_s, runtime)`` at the end of every cycle's compute (the recorder and
        #: the dashboard read what they need; they must not block)
        self.sample_listeners: list[Callable[[float, "Runtime"], None]] = []
        neutral = np.atleast_2d(kin.inverse_kinematics(self.geom, np.zeros(6)))[0]
        self.neutral_mm = (neutral - self.geom.leg_min_m) * 1e3
        self.pos_mm = np.full(self.n, np.nan)
        self.speed_cmd_mm_s = np.zeros(self.n)
        self.target_mm = self.neutral_mm.copy()
        self.pose_meas = np.zeros(6)
        self._pose_rate = np.zeros(6)
        self.pose_cmd = np.zeros(6)
        self.feedback: list[Any] = [None] * self.n
        self.misses = np.zeros(self.n, dtype=int)
        self.sensors: dict[str, SensorState] = {}
        self.load_feedback = None
        self.motion = None
        self.motion_t0 = 0.0
        self.motion_duration_s = 0.0
        self.stop_t0: float | None = None
        self._servo_on = False
        #: per bus: the next drive whose alarm register is read, and how many cycles in a row
        #: that poll has been put off for lack of time
        self._alarm_next = dict.fromkeys(self._bus_legs, 0)
        self._alarm_deferred = dict.fromkeys(self._bus_legs, 0)
        # an alarm poll's bus time, plus the silence the next cycle's first request then needs
        self._alarm_poll_s = [
            rtu.transaction_s(leg.channel.link.line, rtu.READ_HOLDING, 1,
                              silence_s=leg.channel.settings.silence_s)
            + max(leg.channel.link.line.t35_s, leg.channel.settings.silence_s)
            for leg in self.legs]
        self._deadline = 0.0  # loop time the running cycle should end by
        self._cycle_start: float | None = None  # loop time the running cycle began
        self.stalls = 0
        self._stop = asyncio.Event()
        self._tasks: list[asyncio.Task] = []
        self.events: list[dict] = []
        self.safety.listeners.append(lambda tr: self.events.append(tr.as_dict()))

    # -- operator commands (take effect on the next cycle) -------------------------------
    def now(self) -> float:
        return asyncio.get_running_loop().time()

    def enable(self, who: str = "") -> None:
        self.safety.command("enable", self.now(), who)

    def park(self, who: str = "") -> None:
        self.safety.command("park", self.now(), who)

    def start(self, motion, duration_s: float, who: str = "", *, report=None) -> dict:
        """Pre-flight the whole trajectory, then start it. Raises PreflightError (nothing
        moves) or CommandRefused.

        ``report``: the accepted pre-flight of this same motion, computed off the loop by the
        caller (a 120 s motion takes ~20 ms to check: more than the loop's slack)."""
        self.safety.check("start")
        if report is None or report.duration_s < duration_s - 1e-9:
            report = preflight_check(motion, self.geom, self.envelope,
                                     rate_hz=max(self.rate_hz, 50.0), duration_s=duration_s)
        report.raise_if_rejected()
        self.motion, self.motion_duration_s = motion, duration_s
        self.motion_t0 = self.now() + self.period_s  # first commanded sample on the next cycle
        self.stop_t0 = None
        self.history = History()
        self.stats.reset()
        self.safety.command("start", self.now(), who)
        return report.as_dict()

    def stop(self, who: str = "") -> None:
        if self.safety.state is State.RUNNING:
            self.stop_t0 = self.now()
        self.safety.command("stop", self.now(), who)

    def estop(self, who: str = "") -> None:
        """Zero every speed command and switch the servos off at once: the zero commands go
        out on every bus now, behind at most the one transaction in flight, not at the next
        cycle's write phase."""
        self.safety.command("estop", self.now(), who)
        self.speed_cmd_mm_s[:] = 0.0
        task = asyncio.get_running_loop().create_task(self._all_off(), name="estop")
        self._tasks.append(task)

    def reset(self, who: str = "") -> None:
        self.safety.command("reset", self.now(), who)
        self.misses[:] = 0

    # -- the loop -----------------------------------------------------------------------
    async def run(self) -> None:
        """Run until ``shutdown()``; sensor pollers run beside it."""
        self._tasks = [asyncio.create_task(self._poll_sensor(role), name=f"poll-{role}")
                       for role in ("attitude", "laser", "strain") if self.devices.role(role)]
        if self.devices.role("load") is not None:
            self._tasks.append(asyncio.create_task(self._load_loop(), name="load-cylinder"))
        self._tasks.append(asyncio.create_task(self._stall_watch(), name="stall-watch"))
        loop = asyncio.get_running_loop()
        undo_dump = dump_tasks_on_sigusr1(loop)
        t_next = loop.time()
        # A full collection of this process's ~90,000 objects takes ~45 ms, a whole loop
        # period: freeze what exists after start-up, turn automatic collection off, and collect
        # the young generations in each cycle's slack instead (well under a millisecond).
        gc.collect()
        gc.freeze()
        gc_was_enabled = gc.isenabled()
        gc.disable()
        self._set_realtime(self.config.loop.realtime_priority)
        try:
            while not self._stop.is_set():
                start = self._cycle_start = loop.time()
                self._deadline = t_next + self.period_s
                await self._cycle(start)
                self._cycle_start = None
                gc.collect(1 if self.stats.cycles % 16 == 0 else 0)
                end = loop.time()
                t_next += self.period_s
                overrun = end > t_next
                if overrun:  # skip the slots we missed, keep the phase
                    t_next += self.period_s * int((end - t_next) / self.period_s + 1)
                self.stats.cycle(start, self._compute_s, end, overrun)
                await sleep_until(t_next)
        finally:
            for task in self._tasks:
                task.cancel()
            await asyncio.gather(*self._tasks, return_exceptions=True)
            await self._all_off()
            gc.unfreeze()
            if gc_was_enabled:
                gc.enable()
            undo_dump()

    async def _stall_watch(self) -> None:
        """A cycle waits only on bounded things (every transaction has a timeout). Should one
        hang all the same, say where: the stacks of every task go to the log, and the bench
        faults (the drives' own comm watchdog, P3-04, stops them if nothing reaches them)."""
        loop = asyncio.get_running_loop()
        limit_s = max(STALL_S, 10 * self.period_s)
        reported: float | None = None
        while not self._stop.is_set():
            await asyncio.sleep(limit_s / 4)
            start = self._cycle_start
            if start is None or start == reported or loop.time() - start < limit_s:
                continue
            reported = start
            self.stalls += 1
            log.error("control loop stalled: cycle %d unfinished after %.1f s; tasks:\n%s",
                      self.stats.cycles + 1, loop.time() - start, task_stacks())
            self._fault(f"control loop stalled: a cycle unfinished after "
                        f"{loop.time() - start:.1f} s (task stacks in the log)")

    @staticmethod
    def _set_realtime(priority: int) -> None:
        """Run this thread (the loop's) under SCHED_FIFO at ``priority`` if asked and allowed."""
        if priority <= 0 or not hasattr(os, "sched_setscheduler"):
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            log.info("control loop at SCHED_FIFO priority %d", priority)
        except OSError as err:
            log.warning("realtime_priority %d not applied (%s): running at normal priority",
                        priority, err.strerror)

    def shutdown(self) -> None:
        self._stop.set()

    async def _cycle(self, t: float) -> None:
        await self._read_phase()
        c0 = time.perf_counter()
        self._compute(t)
        self._compute_s = time.perf_counter() - c0
        await self._write_phase()

    async def _per_bus(self, fn) -> None:
        """``await fn(i)`` for every leg: the legs of one bus in turn, all buses at once (one
        task per bus, named after ``fn`` and the bus, e.g. ``read legs-a``)."""
        async def run_bus(idx: list[int]) -> None:
            for i in idx:
                await fn(i)

        await asyncio.gather(*(asyncio.create_task(run_bus(idx), name=f"{fn.__name__} {bus}")
                               for bus, idx in self._bus_legs.items()))

    async def _read_phase(self) -> None:
        async def read(i: int) -> None:
            try:
                fb = await self.legs[i].read_feedback()
            except DeviceError as err:
                self.misses[i] += 1
                if self.misses[i] > self.config.loop.silent_cycles:
                    self._fault(f"{self.leg_names[i]} silent for {self.misses[i]} cycles: {err}")
                return
            self.misses[i] = 0
            self.feedback[i] = fb
            self.pos_mm[i] = fb.position_mm
            self.t_sample[i] = self.legs[i].channel.stats.last_request_s + self._read_lag_s[i]
        await self._per_bus(read)

    def _compute(self, t: float) -> None:
        st = self.safety.state
        self._t_pose = t
        if np.isnan(self.pos_mm).any():
            self.speed_cmd_mm_s[:] = 0.0
            return
        lengths = self.pos_mm * 1e-3 + self.geom.leg_min_m
        dt = self.period_s if self._t_last_cycle is None else t - self._t_last_cycle
        seed = self.pose_meas + self._pose_rate * dt  # predicted: Newton needs a step or two
        try:
            pose = kin.forward_kinematics(self.geom, lengths, seed, tol=1e-8)
            self._pose_rate = (pose - self.pose_meas) / dt
            self.pose_meas = pose
        except Exception as err:  # FK failure means the legs disagree with the geometry
            self._fault(f"forward kinematics failed: {err}")
        if st is not State.DISABLED:
            self._check_limits()
        if st in (State.RUNNING, State.TAPERING_OUT):
            self._track(t)
        elif st in (State.ENABLED, State.PARKED):
            self._park(t)
        elif st is State.FAULT:
            self._controlled_stop()
        else:
            self.speed_cmd_mm_s[:] = 0.0
        self._record(self._t_pose)
        self._t_last_cycle = t

    def _motion_pose(self, t: np.ndarray) -> np.ndarray:
        """Commanded pose at times ``t`` (loop time), with the stop taper applied."""
        tm = np.atleast_1d(t) - self.motion_t0
        pose = np.atleast_2d(self.motion.pose(np.clip(tm, 0.0, self.motion_duration_s)))
        if self.stop_t0 is not None:
            u = np.clip((np.atleast_1d(t) - self.stop_t0) / max(self.config.loop.taper_s, 1e-6), 0, 1)
            pose = pose * (0.5 * (1 + np.cos(np.pi * u)))[:, None]
        return pose


    def _track(self, t: float) -> None:
        """Feedforward with latency preview plus feedback (see controllers.leg_control): each
        leg's reference is taken at the instant its position was sampled, and its feedforward is
        the mean velocity over the period its next command will act on."""
        T = self.period_s
        dt = T if self._t_last_cycle is None else t - self._t_last_cycle
        ahead = self.t_sample + self.latency + DRIVE_LAG_S
        t_meas = float(np.mean(self.t_sample))
        poses = self._motion_pose(np.concatenate([self.t_sample, ahead, ahead + T, [t_meas]]))
        refs = (np.atleast_2d(kin.inverse_kinematics(self.geom, poses[:-1]))
                - self.geom.leg_min_m) * 1e3
        idx = np.arange(self.n)
        self.target_mm = refs[idx, idx]
        v_ff = (refs[2 * self.n + idx, idx] - refs[self.n + idx, idx]) / T
        self.pose_cmd = poses[-1]
        self._t_pose = t_meas
        self._check_following()
        cmd = self.controller.step(self.target_mm * 1e-3, self.pos_mm * 1e-3, v_ff * 1e-3, dt)
        self.speed_cmd_mm_s = np.asarray(cmd) * 1e3
        done_motion = t - self.motion_t0 >= self.motion_duration_s
        done_taper = self.stop_t0 is not None and t - self.stop_t0 >= self.config.loop.taper_s
        if done_motion or done_taper:
            self.motion = None
            self.stop_t0 = None
            self.safety.motion_finished(t)
            self.controller.reset()

    def _park(self, t: float) -> None:
        err = self.neutral_mm - self.pos_mm
        self.target_mm = self.neutral_mm.copy()
        self.pose_cmd = np.zeros(6)
        if self.safety.state is State.PARKED:
            self._check_following()
        self.speed_cmd_mm_s = np.clip(2.0 * err, -PARK_SPEED_MM_S, PARK_SPEED_MM_S)
        if self.safety.state is State.ENABLED and np.all(np.abs(err) < PARK_TOLERANCE_MM):
            self.safety.reached_neutral(t)
            self.controller.reset()

    def _controlled_stop(self) -> None:
        if self.safety.estopped:
            self.speed_cmd_mm_s[:] = 0.0
            return
        dv = STOP_DECEL_MM_S2 * self.period_s
        v = self.speed_cmd_mm_s
        self.speed_cmd_mm_s = np.sign(v) * np.maximum(np.abs(v) - dv, 0.0)

    def _check_limits(self) -> None:
        """The measured pose must stay inside the Table 6 displacement envelope."""
        limits = self.envelope.limits()[0]
        excess = np.abs(self.pose_meas) / (limits * LIMIT_MARGIN)
        i = int(np.argmax(excess))
        if excess[i] > 1.0:
            scale, unit = (1e3, "mm") if i < 3 else (np.degrees(1.0), "deg")
            self._fault(f"limit: {DOFS[i]} measured {self.pose_meas[i] * scale:.1f} {unit} "
                        f"exceeds the envelope +-{limits[i] * scale:.1f} {unit} "
                        f"(+{(LIMIT_MARGIN - 1) * 100:.0f} % margin)")

    def _check_following(self) -> None:
        err = np.abs(self.target_mm - self.pos_mm)
        worst = int(np.argmax(err))
        limit = self.config.loop.following_error_limit_mm
        if err[worst] > limit:
            self._fault(f"{self.leg_names[worst]} following error {err[worst]:.2f} mm exceeds "
                        f"{limit:.2f} mm")

    def _fault(self, cause: str) -> None:
        if self.safety.fault(cause, self.now()):
            log.error("fault: %s", cause)

    async def _write_phase(self) -> None:
        want_on = self.safety.servos_should_be_on
        stopped = not np.any(self.speed_cmd_mm_s)
        if self.safety.state is State.FAULT and stopped:
            want_on = False
        switch = want_on != self._servo_on

        async def write(i: int) -> None:
            leg = self.legs[i]
            try:
                if switch and want_on:
                    await leg.servo_on()
                await leg.set_speed_mm_s(float(self.speed_cmd_mm_s[i]), clamp=True)
                t_applied = leg.channel.stats.last_request_s + self._write_lag_s[i]
                # measured delay from sampling the position to the command taking effect
                self.latency[i] += 0.2 * (t_applied - self.t_sample[i] - self.latency[i])
                if switch and not want_on:
                    await leg.servo_off()
            except DeviceError as err:
                self.misses[i] += 1
                if self.misses[i] > self.config.loop.silent_cycles:
                    self._fault(f"{self.leg_names[i]} silent for {self.misses[i]} cycles: {err}")

        async def run_bus(bus: str, idx: list[int]) -> None:
            for i in idx:
                await write(i)
            await self._poll_alarm(bus, idx)

        await asyncio.gather(*(asyncio.create_task(run_bus(bus, idx), name=f"write {bus}")
                               for bus, idx in self._bus_legs.items()))
        self._servo_on = want_on

    async def _poll_alarm(self, bus: str, idx: list[int]) -> None:
        """Read one drive's alarm register on ``bus``, the drives in turn, after the bus's
        speed commands. It is the least urgent transaction of the cycle (an alarm also
        switches the servo off, which the following-error check sees), so it is put off when
        it would not end, with the next cycle's silence, before the cycle's deadline; but never
        more than ``MAX_ALARM_DEFERRALS`` cycles in a row."""
        i = idx[self._alarm_next[bus] % len(idx)]
        late = asyncio.get_running_loop().time() + self._alarm_poll_s[i] > self._deadline
        if late and self._alarm_deferred[bus] < MAX_ALARM_DEFERRALS:
            self._alarm_deferred[bus] += 1
            self.stats.alarm_polls_deferred += 1
            return
        self._alarm_deferred[bus] = 0
        self._alarm_next[bus] += 1
        try:
            code, meaning = await self.legs[i].read_alarm()
        except DeviceError:
            return
        if code:
            self._fault(f"{self.leg_names[i]} drive alarm AL{code:03d}: {meaning}")

    async def _all_off(self) -> None:
        """Every leg's speed command to zero first (all buses at once), then every servo off."""
        async def zero(i: int) -> None:
            try:
                await self.legs[i].set_speed_mm_s(0.0)
            except DeviceError as err:
                log.error("could not zero %s: %s", self.leg_names[i], err)

        async def off(i: int) -> None:
            try:
                await self.legs[i].servo_off()
            except DeviceError as err:
                log.error("could not switch %s off: %s", self.leg_names[i], err)
        await self._per_bus(zero)
        await self._per_bus(off)
        self._servo_on = False

    # -- the load cylinder -------------------------------------------------------------
    #: ``fn(t_s) -> position_mm`` for the load cylinder (None: hold where it was at start)
    load_program = None
    LOAD_GAIN_PER_S = 2.0
    LOAD_SPEED_MAX_MM_S = 50.0

    async def _load_loop(self) -> None:
        """The load cylinder follows its position program at the loop rate, on its own task
        (its bus is not the legs'); it is read every cycle, which also keeps the drive's
        communication watchdog (P3-04) fed."""
        drive = self.devices.role("load")
        name = self.devices.roles["load"]
        loop = asyncio.get_running_loop()
        t_next = loop.time()
        hold_mm: float | None = None
        misses = 0
        on = False
        while not self._stop.is_set():  # cancelled too; stopping does not rely on it alone
            try:
                fb = await drive.read_feedback()
                self.load_feedback = fb
                misses = 0
                if hold_mm is None:
                    hold_mm = fb.position_mm
                want_on = self.safety.servos_should_be_on and not self.safety.estopped
                target = self.load_program(loop.time()) if self.load_program else hold_mm
                speed = 0.0
                if want_on:
                    if not on:
                        await drive.servo_on()
                    speed = max(-self.LOAD_SPEED_MAX_MM_S, min(self.LOAD_SPEED_MAX_MM_S,
                                self.LOAD_GAIN_PER_S * (target - fb.position_mm)))
                await drive.set_speed_mm_s(speed, clamp=True)
                if on and not want_on:
                    await drive.servo_off()
                on = want_on
            except DeviceError as err:
                misses += 1
                if misses > self.config.loop.silent_cycles:
                    self._fault(f"{name} silent for {misses} cycles: {err}")
            t_next += self.period_s
            await sleep_until(max(t_next, loop.time()))

    # -- sensors ------------------------------------------------------------------------
    async def _poll_sensor(self, role: str) -> None:
        dev = self.devices.role(role)
        state = self.sensors.setdefault(role, SensorState())
        rate = getattr(getattr(dev, "options", None), "rate_hz", 20.0)
        period = 1.0 / rate
        loop = asyncio.get_running_loop()
        t_next = loop.time()
        while not self._stop.is_set():  # cancelled too; stopping does not rely on it alone
            try:
                if role == "attitude":
                    value = await dev.read()
                elif role == "laser":
                    value = await dev.read_mm()
                else:
                    value = await dev.read_microstrain()
            except DeviceError as err:
                state.misses += 1
                state.error = str(err)
            else:
                state.value, state.t_s, state.misses, state.error = value, loop.time(), 0, ""
                self._keep_sensor(role, state)
            if (self.safety.state in (State.RUNNING, State.TAPERING_OUT) and state.t_s is not None
                    and loop.time() - state.t_s > self.config.loop.stale_sensor_s):
                self._fault(f"{role} sensor stale: no reading for "
                            f"{loop.time() - state.t_s:.2f} s ({state.error or 'no error'})")
            t_next += period
            await sleep_until(max(t_next, loop.time()))

    def _keep_sensor(self, role: str, state: SensorState) -> None:
        if self.safety.state not in (State.RUNNING, State.TAPERING_OUT):
            return
        v = state.value
        if role == "attitude":
            self.history.attitude.append((state.t_s, v.roll_deg, v.pitch_deg, v.yaw_deg))
        elif role == "laser":
            self.history.laser.append((state.t_s, float(v)))
        else:
            self.history.strain.append((state.t_s, dict(v)))

    # -- snapshots ----------------------------------------------------------------------
    def _record(self, t: float) -> None:
        if self.safety.state in (State.RUNNING, State.TAPERING_OUT):
            h = self.history
            h.t_s.append(t)
            h.pose_cmd.append(self.pose_cmd.copy())
            h.pose_meas.append(self.pose_meas.copy())
            h.leg_target_mm.append(self.target_mm.copy())
            h.leg_meas_mm.append(self.pos_mm.copy())
        for fn in self.sample_listeners:
            fn(t, self)

    def snapshot(self) -> dict:
        """A cheap, JSON-ready view of the bench now."""
        def pose_dict(p):
            return {"surge_mm": p[0] * 1e3, "sway_mm": p[1] * 1e3, "heave_mm": p[2] * 1e3,
                    "roll_deg": float(np.degrees(p[3])), "pitch_deg": float(np.degrees(p[4])),
                    "yaw_deg": float(np.degrees(p[5]))}
        legs = []
        for i, name in enumerate(self.leg_names):
            fb = self.feedback[i]
            legs.append({
                "name": name, "position_mm": _f(self.pos_mm[i]), "target_mm": _f(self.target_mm[i]),
                "following_error_mm": _f(self.target_mm[i] - self.pos_mm[i]),
                "speed_cmd_mm_s": _f(self.speed_cmd_mm_s[i]),
                "speed_mm_s": _f(getattr(fb, "speed_mm_s", float("nan"))),
                "load_pct": _f(getattr(fb, "load_pct", float("nan"))),
            })
        sensors = {}
        for role, s in self.sensors.items():
            v = s.value
            sensors[role] = {"t_s": s.t_s, "misses": s.misses, "error": s.error,
                             "value": v.__dict__ if hasattr(v, "__dict__") else v}
        return {"state": self.safety.state.value, "fault": self.safety.fault_cause,
                "pose_cmd": pose_dict(self.pose_cmd), "pose_meas": pose_dict(self.pose_meas),
                "legs": legs, "sensors": sensors, "loop": self.stats.summary()}


def _f(x: float) -> float | None:
    x = float(x)
    return None if np.isnan(x) else x


__all__ = ["Runtime", "CommandRefused", "DOFS"]
