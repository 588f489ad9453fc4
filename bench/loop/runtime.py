"""The fixed-rate control loop: read every leg, compute, write every speed command.

Each cycle (rate from the configuration):
1. read phase: every leg's feedback, all buses concurrently (one request in flight per bus);
2. compute: measured pose (forward kinematics), the state machine's targets, the controllers;
3. write phase: every leg's speed command, all buses concurrently; then one drive per bus has
   its alarm register polled (round robin).
The attitude sensor, the laser and the strain logger are polled by their own tasks at their
own rates. Nothing that can block (disk, serialisation, plotting) runs here: the recorder and
the dashboard get non-blocking snapshots.

``Runtime`` is read in three files: this one (the commands, the loop and its phases, the
controllers), ``bench/loop/supervision.py`` (drive alarms, zeroing and switching off, the
devices that lost their settings) and ``bench/loop/sensors.py`` (the sensors' polling, what is
kept of them for metrics, the load cylinder), whose classes it inherits.
"""
from __future__ import annotations

import asyncio
import gc
import logging
import os
import time
from typing import Any, Callable

import numpy as np

from seabench.controllers import kinematics as kin
from seabench.controllers.apc import HALVINGS, Apc, ApcSettings, Proposal
from seabench.controllers.leg_control import LegController, ReversalCompensation, make_controller
from seabench.controllers.preflight import Bandwidth, Envelope, check as preflight_check
from seabench.controllers.seastate import DOFS
from seabench.drivers import rtu
from seabench.drivers.asd_b2 import AsdB2
from seabench.drivers.clock import sleep_until
from seabench.drivers.errors import DeviceError

from seabench.bench.config import BenchConfig
from seabench.bench.loop.devices import BenchDevices
from seabench.bench.loop.loopstats import LoopStats
from seabench.bench.loop.safety import CommandRefused, SafetyMachine, State
from seabench.bench.loop.taskdump import dump_tasks_on_sigusr1, task_stacks

from .sensors import Auxiliaries, History, SensorState
from .supervision import DriveSupervision, _alarm_text

log = logging.getLogger(__name__)

PARK_SPEED_MM_S = 20.0
LIMIT_MARGIN = 1.05     # measured pose may overshoot the envelope by 5 % before it trips
PARK_TOLERANCE_MM = 0.3
#: a leg whose measured speed is below this stands: a faulted run's record closes when all do
REST_SPEED_MM_S = 0.5
#: a cycle still unfinished after this long (and 10 periods) is reported as a stalled loop
STALL_S = 2.0
STOP_DECEL_MM_S2 = 400.0
#: a Reset waits at most this long for devices being re-commissioned
RESET_WAITS_COMMISSIONING_S = 5.0


class Runtime(DriveSupervision, Auxiliaries):
    def __init__(self, config: BenchConfig, devices: BenchDevices, *,
                 controller: str | None = None):
        self.config = config
        self.devices = devices
        self.geom = kin.PlatformGeometry.from_config(config.platform)
        self.envelope = Envelope.from_config(config.platform)
        #: the measured pose's bound per DOF, the envelope's displacement with the margin
        self._trip_at = (self.envelope.limits()[0] * LIMIT_MARGIN).tolist()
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
        comp = config.compensation
        self.controller = LegController(
            make_controller(self.controller_name, self.n),
            speed_limit_m_s=config.platform.leg_speed_max_mm_s * 1e-3,
            compensation=ReversalCompensation(comp.reversal_mm * 1e-3, comp.backlash_mm * 1e-3,
                                              comp.switch_speed_mm_s * 1e-3)
            if comp.enabled else None)
        #: amplitude/phase control of the running motion (``[apc]``; None: off, or the motion
        #: is not periodic); its ``motion`` is what the legs are commanded, ``self.motion``
        #: stays the target the metrics compare with
        self.apc: Apc | None = None
        # the drive samples (or applies) a request when its last byte has arrived: one request
        # frame after the request went out (FC03 of 10 words: 8 B; FC10 P1-09: 13 B). Timed
        # from the request, not from the reply, because a host or a USB adapter's latency
        # timer delays the reply's arrival, not the drive's sampling.
        self._read_lag_s = np.array([devices.links[b].line.frame_s(8) for b in self.leg_bus])
        self._write_lag_s = np.array([devices.links[b].line.frame_s(13) for b in self.leg_bus])
        self.t_sample = np.zeros(self.n)
        #: each leg's measured speed at ``t_sample`` (mm/s; NaN: none), for ``_jumped``
        self._speed_at_sample = np.full(self.n, np.nan)
        self.t_applied = np.zeros(self.n)
        self.latency = np.full(self.n, 0.5 / config.loop.rate_hz)
        self._t_last_cycle: float | None = None
        self.safety = SafetyMachine()
        self.stats = LoopStats(self.rate_hz)
        self.history = History(config.loop.history_window_s)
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
        self.last_estop: dict | None = None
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
        self._estop_task: asyncio.Task | None = None    # an e-stop's zeroing under way
        self.events: list[dict] = []
        self.safety.listeners.append(lambda tr: self.events.append(tr.as_dict()))
        #: what the operator should know that is not a state change (alarms found, cleared or
        #: persisting, devices re-commissioned): ``{"t_s", "text", "severity"}``, and listeners
        self.notices: list[dict] = []
        self.notice_listeners: list[Callable[[dict], None]] = []
        self.drives: dict[str, AsdB2] = {name: d for name, d in devices.drivers.items()
                                         if isinstance(d, AsdB2)}
        #: each drive's alarm as last read (reported already); a poll faults on a new one
        self.known_alarm: dict[str, int] = {n: d.alarm_at_connect for n, d in self.drives.items()}
        self._commissioning: dict[str, asyncio.Task] = {}
        self._commission_retry_at: dict[str, float] = {}
        self._lost_reported: set[str] = set()
        self._reset_task: asyncio.Task | None = None
        #: added to a leg's decoded position: the origin carried over a drive's power cycle
        self.position_offset_mm = np.zeros(self.n)
        #: legs whose position jumped: no writes, feedback unused, until their settings read
        #: back (``_verify``); and legs whose next reading is trusted after that check
        self._suspect: dict[int, asyncio.Task] = {}
        self._trust_next: set[int] = set()
        #: the event loop the runtime runs on: its clock is the runtime's time, read by other
        #: threads too (a recording opened from the engine's worker stamps its events with it)
        try:
            self.loop: asyncio.AbstractEventLoop | None = asyncio.get_running_loop()
        except RuntimeError:
            self.loop = None
        self._report_connect_alarms()

    # -- operator commands (take effect on the next cycle) -------------------------------
    def now(self) -> float:
        return asyncio.get_running_loop().time()

    def enable(self, who: str = "") -> None:
        """Disabled -> Enabled. Raises CommandRefused in another state, and while a reset is
        under way, a device is not commissioned or a drive alarm persists (naming each)."""
        self.safety.check("enable")
        blockers = self.not_ready()
        if blockers:
            raise CommandRefused("enable refused: " + "; ".join(blockers))
        self.safety.command("enable", self.now(), who)

    def not_ready(self) -> list[str]:
        """Why the servos may not be switched on now (empty: nothing against it)."""
        out = ["reset in progress"] if self.resetting else []
        for name, drv in self.devices.drivers.items():
            if not drv.commissioned:
                out.append(f"{name}: " + ("re-commissioning" if name in self._commissioning
                                          else "not commissioned"))
        out += [f"{_alarm_text(n, code)} persists; Reset clears it"
                for n, code in self.known_alarm.items() if code]
        disagreement = self._pose_disagreement()
        return out + [disagreement] if disagreement else out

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
                                     rate_hz=max(self.rate_hz, 50.0), duration_s=duration_s,
                                     bandwidth=Bandwidth.from_config(self.config.loop))
        report.raise_if_rejected()
        self.motion, self.motion_duration_s = motion, duration_s
        self.apc = (Apc.for_motion(motion, ApcSettings.from_config(self.config.apc))
                    if self.config.apc.enabled else None)
        self.motion_t0 = self.now() + self.period_s  # first commanded sample on the next cycle
        self.stop_t0 = None
        self.history = History(self.config.loop.history_window_s)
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
        if self._estop_task is not None and not self._estop_task.done():
            # the zeroing under way serves this one too: a burst of e-stops (a held key, many
            # clients) queues one set of writes, not one per request, so the buses and the
            # loop's reads are not starved behind copies of the same command
            self.last_estop["joined"] += 1
            return
        #: when the e-stop was taken and when every drive acknowledged its zero speed
        #: (``time.monotonic()``, the same clock in every process of this host); ``joined``:
        #: e-stops that came while its zeroing was under way, which it served
        self.last_estop = {"who": who, "requested_monotonic_s": time.monotonic(),
                           "zeroed_monotonic_s": None, "drives_zeroed": 0,
                           "drives": len(self.drives), "zeroed_after_ms": {}, "joined": 0}
        self._estop_task = self._spawn(self._all_off(), "estop")

    def reset(self, who: str = "") -> asyncio.Task:
        """Clear a latched fault: a task on the loop clears every drive alarm
        (``clear_drive_alarms``), then the state goes Fault -> Disabled. Returns the task
        (its result: the report lines). Raises CommandRefused unless in Fault, or while a
        reset is under way."""
        self.safety.check("reset")
        if self.resetting:
            raise CommandRefused("reset refused: a reset is in progress")
        self._reset_task = self._spawn(self._reset(who), "reset")
        return self._reset_task

    def _spawn(self, coro, name: str) -> asyncio.Task:
        """A task on the loop that the runtime cancels when it stops (done ones forgotten)."""
        task = asyncio.get_running_loop().create_task(coro, name=name)
        self._tasks = [t for t in self._tasks if not t.done()] + [task]
        return task

    async def _commissioning_done(self) -> bool:
        """Wait for the devices being commissioned again now (at most
        ``RESET_WAITS_COMMISSIONING_S``); whether there were any."""
        running = [t for t in self._commissioning.values() if not t.done()]
        if running:
            await asyncio.wait(running, timeout=RESET_WAITS_COMMISSIONING_S)
        return bool(running)

    @property
    def resetting(self) -> bool:
        return self._reset_task is not None and not self._reset_task.done()

    async def reset_done(self) -> None:
        """Wait for a reset under way, if any (re-raises what it raised)."""
        if self._reset_task is not None:
            await self._reset_task

    async def _reset(self, who: str) -> list[str]:
        # a device being re-commissioned reads its alarm there: let it finish first, so that
        # its alarm is known and cleared here too
        await self._commissioning_done()
        lines = await self.clear_drive_alarms()
        # and one the loop started commissioning again while the alarms were cleared: the
        # state changes after it (or the bench would be Disabled with it still being
        # commissioned, and an Enable right after the Reset refused), and the alarm it read
        # there is cleared too
        if await self._commissioning_done():
            lines += await self.clear_drive_alarms()
        self.misses[:] = 0
        if self.safety.state is State.FAULT:
            self.safety.command("reset", self.now(), who)
        return lines


    def _notice(self, text: str, severity: str = "info") -> str:
        item = {"t_s": self.now(), "text": text, "severity": severity}
        (log.warning if severity != "info" else log.info)("%s", text)
        self.notices.append(item)
        for fn in self.notice_listeners:
            fn(item)
        return text


    # -- the loop -----------------------------------------------------------------------
    async def run(self) -> None:
        """Run until ``shutdown()``; sensor pollers run beside it."""
        self._tasks += [asyncio.create_task(self._poll_sensor(role), name=f"poll-{role}")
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
            await self._arm_watchdogs()      # the cycles below feed them from now on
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
            await self._disarm_watchdogs()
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

    @property
    def at_rest(self) -> bool:
        """Every speed command is zero, every servo is off (after a fault's controlled stop,
        an e-stop or a disable) and every leg that answered this cycle stands (its measured
        speed below ``REST_SPEED_MM_S``: a leg coasts on after its servo goes off): what a
        run's record waits for before it closes."""
        if self._servo_on or np.any(self.speed_cmd_mm_s):
            return False
        # (a leg whose read failed or was not trusted this cycle has no feedback: None)
        return all(fb is None or fb.speed_mm_s is None or abs(fb.speed_mm_s) < REST_SPEED_MM_S
                   for fb in self.feedback)

    def shutdown(self) -> None:
        self._stop.set()

    async def _cycle(self, t: float) -> None:
        self._supervise_links()
        await self._read_phase()
        c0 = time.perf_counter()
        self._compute(t)
        self._compute_s = time.perf_counter() - c0
        await self._write_phase()

    # -- devices that may have lost their settings ---------------------------------------


    async def _read_phase(self) -> None:
        async def read(i: int) -> None:
            leg = self.legs[i]
            # None until this cycle's reading is accepted: a leg that did not answer, or whose
            # reading is not trusted, has no speed or load this cycle (NaN in the record, the
            # dashboard), not the last good one; its position stays the last trusted one
            self.feedback[i] = None
            try:
                fb = await leg.read_feedback()
            except DeviceError as err:
                self.misses[i] += 1
                self._missed(self.leg_names[i], self.misses[i], err)
                return
            self.misses[i] = 0
            # its monitors may not be ours; and while it is re-commissioned its count is not
            # trusted until the origin check has run (a power-cycled drive counts from zero,
            # and after the cycles it was skipped the jump check's window is seconds wide)
            if (not leg.commissioned or i in self._suspect
                    or self.leg_names[i] in self._commissioning):
                return
            t_sample = leg.channel.stats.last_request_s + self._read_lag_s[i]
            why = self._implausible(i, fb, t_sample)
            if why:
                self._fault(why)
                leg.forget_commissioning()
                return
            if i not in self._trust_next and self._jumped(i, fb, t_sample):
                self._suspect[i] = self._spawn(self._verify(i), f"verify {self.leg_names[i]}")
                return
            self._trust_next.discard(i)
            self.feedback[i] = fb
            self.pos_mm[i] = fb.position_mm + self.position_offset_mm[i]
            self.t_sample[i] = t_sample
            self._speed_at_sample[i] = np.nan if fb.speed_mm_s is None else fb.speed_mm_s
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

    def _motion_pose(self, t: np.ndarray, motion=None) -> np.ndarray:
        """Commanded pose at times ``t`` (loop time), with the stop taper applied; of the
        target, or of ``motion`` (APC's drive)."""
        tm = np.atleast_1d(t) - self.motion_t0
        motion = self.motion if motion is None else motion
        pose = np.atleast_2d(motion.pose(np.minimum(np.maximum(tm, 0.0), self.motion_duration_s)))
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
        ahead = self.t_sample + self.latency + self.config.loop.drive_lag_s
        t_meas = sum(self.t_sample.tolist()) / self.n
        times = np.concatenate([self.t_sample, ahead, ahead + T, [t_meas]])
        if self.apc is None:
            poses = self._motion_pose(times)
        else:   # the legs play APC's drive; the target stays what the response is compared with
            poses = self._motion_pose(times[:-1], self.apc.motion)
            poses = np.vstack([poses, self._motion_pose(times[-1:])])
            self._adapt(t_meas)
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

    def _adapt(self, t_meas: float) -> None:
        """APC: hand this cycle's measured pose to it (not while stopping: the stop taper is
        not the motion), and pre-flight any correction it proposes off the loop."""
        if self.stop_t0 is not None or self.safety.state is not State.RUNNING:
            return
        proposal = self.apc.observe(t_meas - self.motion_t0, self.pose_meas)
        if proposal is not None:
            self._spawn(self._check_correction(self.apc, proposal), "apc pre-flight")

    async def _check_correction(self, apc: Apc, proposal: Proposal) -> None:
        """Pre-flight a correction from its blend to the end of the motion (in a thread: a
        minute of motion takes tens of ms); a refused one is tried with half the step, up to
        ``controllers.apc.HALVINGS`` times, then the DOFs keep their drive (a notice says so)."""
        report = None
        try:
            for _ in range(HALVINGS + 1):
                rest = proposal.remaining()
                report = await asyncio.to_thread(
                    preflight_check, rest, self.geom, self.envelope,
                    rate_hz=max(self.rate_hz, 50.0), duration_s=rest.duration_s,
                    bandwidth=Bandwidth.from_config(self.config.loop))
                if report.accepted:
                    break
                proposal = proposal.halved()
        except Exception as err:  # noqa: BLE001 - a failed check applies nothing
            log.error("apc: pre-flight of a correction failed: %s", err, exc_info=True)
            apc.drop()
            return
        if apc is not self.apc or self.motion is None:   # the motion ended meanwhile
            apc.drop()
            return
        dofs = ", ".join(DOFS[d] for d in proposal.dofs)
        if not report.accepted:
            apc.refuse(proposal, report.message)
            self._notice(f"apc: a correction of {dofs} refused by pre-flight even at "
                         f"1/{2 ** HALVINGS} of its step, kept as it was and no longer adapted "
                         f"(from the correction's start: {report.message})", "warning")
            return
        if not apc.accept(proposal, self.now() - self.motion_t0):
            log.info("apc: correction of %s pre-flighted too late, measured again", dofs)
        elif proposal.fraction < 1:
            self._notice(f"apc: a correction of {dofs} limited to {proposal.fraction:g} of its "
                         f"step by pre-flight", "warning")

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
        excess = [abs(v) / bound for v, bound in zip(self.pose_meas.tolist(), self._trip_at)]
        i = max(range(6), key=excess.__getitem__)
        if excess[i] > 1.0:
            limits = self.envelope.limits()[0]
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
            if not leg.commissioned or i in self._suspect:  # a power-cycled drive would
                return                                       # put P1-09 in its EEPROM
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
                self._missed(self.leg_names[i], self.misses[i], err)

        async def run_bus(bus: str, idx: list[int]) -> None:
            for i in idx:
                await write(i)
            await self._poll_alarm(bus, idx)

        await asyncio.gather(*(asyncio.create_task(run_bus(bus, idx), name=f"write {bus}")
                               for bus, idx in self._bus_legs.items()))
        self._servo_on = want_on


    # -- the load cylinder -------------------------------------------------------------
    #: ``fn(t_s) -> position_mm`` for the load cylinder (None: hold where it was at start)
    load_program = None
    LOAD_GAIN_PER_S = 2.0
    LOAD_SPEED_MAX_MM_S = 50.0


    # -- snapshots ----------------------------------------------------------------------
    def _record(self, t: float) -> None:
        if self.safety.state in (State.RUNNING, State.TAPERING_OUT):
            self.history.add_cycle(t, self.pose_cmd, self.pose_meas, self.target_mm,
                                   self.pos_mm)
        for fn in tuple(self.sample_listeners):  # a recording unhooks from a worker thread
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
