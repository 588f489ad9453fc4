"""The long-lived bench service the dashboard owns.

``BenchService`` runs a ``bench_session`` in a dedicated thread with its own asyncio event
loop, so the control loop never shares a loop (or a slow handler) with HTTP and WebSocket
traffic. Commands are marshalled into that loop with ``run_coroutine_threadsafe`` and return
its result or raise what the runtime raised (``CommandRefused``, ``PreflightError``,
``ConfigError``). Reads (``status()``, ``telemetry``) never enter the bench loop: they read the
runtime's state from the caller's thread, and a sample listener publishes a compact telemetry
frame into a thread-safe latest-value slot at most ``telemetry_rate_hz`` times a second.

    with BenchService(load_config(None), sim=True) as svc:
        svc.enable("alice")
        svc.start({"preset": "moderate"}, "alice")
        frame = svc.telemetry.get()
"""
from __future__ import annotations

import asyncio
import concurrent.futures
import logging
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable

from seabench.controllers.preflight import PreflightReport
from seabench.drivers.asd_b2 import alarm_meaning
from seabench.drivers.errors import ConfigError

from seabench.bench.config import CAMPAIGN_NAME, BenchConfig, campaign_names, find_campaign
from seabench.bench.loop.motionspec import MotionSpec, PlannedMotion, parse_spec
from seabench.bench.loop.preflight_worker import START_WORKER, WORKER
from seabench.bench.loop.runtime import Runtime
from seabench.bench.loop.safety import CommandRefused, State, Transition
from seabench.bench.engine.service_views import (ArmDisplay, EventLog, LatestValue, allowed, device_health, or_nan,
                            pose_display, rounded)
from seabench.bench.store.recording import RecordingError
from seabench.bench.store.run_record import RunRecording
from seabench.bench.store.strain import load_geometry
from seabench.bench.analysis.similitude import Similitude
from seabench.controllers.seastate import DOFS
from seabench.bench.loop.session import bench_session, metrics as run_metrics

log = logging.getLogger(__name__)

MOVING = (State.RUNNING, State.TAPERING_OUT)
COMMAND_TIMEOUT_S = 10.0
#: a faulted run's record is closed when the platform is at rest, at the latest this long
#: (loop time) after the fault
FAULT_RECORD_S = 10.0

class BenchService:
    """A bench (simulated or real) running in its own thread and event loop.

    ``open()`` connects it (raises what connecting raised: a ``ConnectError`` with every
    failure, by bus and device) and ``close()`` stops the loop (servos off) and joins the
    thread; it is a context manager.
    Command methods are thread-safe and block the caller (never the bench loop) until the
    loop has applied them.
    """

    def __init__(self, cfg: BenchConfig, *, sim: bool, wire_timing: bool | None = None,
                 telemetry_rate_hz: float = 20.0, runs_dir: str | None = None,
                 config_text: str = "", campaigns_dir: str | None = None):
        self.cfg = cfg
        self.sim = sim
        self.wire_timing = wire_timing
        self.telemetry_rate_hz = float(telemetry_rate_hz)
        self.runs_dir = runs_dir or cfg.recording.directory
        self.campaigns_dir = campaigns_dir or cfg.limits.campaigns_dir
        self.config_text = config_text
        self.events = EventLog()
        self.telemetry = LatestValue()
        self.arm = ArmDisplay.load()
        geometry = load_geometry()
        #: where the lifting end sits on the deck, for the deformation the page computes
        self._geometry = {"lever_m": geometry.lever_m, "tilt_dof": DOFS[geometry.tilt_index],
                          "tilt_sign": geometry.tilt_sign, "length_scale": Similitude().c_l}
        self.rt: Runtime | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._quit: asyncio.Event | None = None
        self._error: BaseException | None = None
        self._recording: Any = None
        self._outcome_hint = ""
        self._finish_at_rest: tuple[str, float, float] | None = None  # outcome, fault, deadline
        self._rec_lock = threading.Lock()
        # finishing a run blocks (commit, close): done here, off the bench loop; its thread
        # sees the bench loop as current so that loop-clock reads (link utilisation) work
        self._workers = concurrent.futures.ThreadPoolExecutor(
            1, thread_name_prefix="bench-rec", initializer=lambda: asyncio.set_event_loop(self._loop))
        self._campaign: dict[str, Any] | None = None
        self._planned: PlannedMotion | None = None
        self._motion_t0 = 0.0
        self._last_frame_s = -1e9
        self._status_lock = threading.Lock()
        self._status_cache: tuple[float, dict | None] = (0.0, None)

    # -- lifecycle ------------------------------------------------------------------------
    def open(self, timeout_s: float = 60.0) -> "BenchService":
        """Start the bench thread and wait until the bench is connected and looping (a
        service already open is returned as it is)."""
        if self._thread is not None and self._thread.is_alive():
            return self
        sys.setswitchinterval(0.001)  # the GIL must not hold the loop thread for 5 ms
        self._thread = threading.Thread(target=self._thread_main, name="bench-loop")
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise TimeoutError(f"bench not connected after {timeout_s:.0f} s")
        if self._error is not None:
            self._thread.join()
            raise self._error
        self._workers.submit(lambda: None).result()  # its thread now, not mid-test or mid-run
        WORKER.warm()  # the first pre-flight (and start) does not wait for a cold worker
        START_WORKER.warm()
        self.events.add("service", f"bench connected ({'simulated' if self.sim else 'hardware'}, "
                        f"{self.cfg.loop.rate_hz:g} Hz loop)")
        return self

    def close(self) -> None:
        """Stop the loop (the runtime switches every servo off) and join the thread."""
        if self._thread is None:
            return
        if self._loop is not None and self._quit is not None and self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._quit.set)
        self._thread.join(30.0)
        self._thread = None
        self._finish_recording("stopped")
        self._workers.shutdown(wait=True)

    def __enter__(self) -> "BenchService":
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _thread_main(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._main())
        except BaseException as err:  # reported by open() (connect errors)
            self._error = err
        finally:
            loop.close()
            self._ready.set()

    async def _main(self) -> None:
        self._quit = asyncio.Event()
        async with bench_session(self.cfg, sim=self.sim, wire_timing=self.wire_timing) as rt:
            self.rt = rt
            rt.sample_listeners.append(self._publish)
            rt.sample_listeners.append(self._finish_when_at_rest)
            rt.safety.listeners.append(self._on_transition)
            # drive alarms found, cleared or persisting; devices re-commissioned
            def on_notice(item: dict) -> None:
                self.events.add("device", item["text"], severity=item["severity"],
                                t_s=item["t_s"])
            rt.notice_listeners.append(on_notice)
            for item in rt.notices:  # found at connect, before the listeners
                on_notice(item)
            for tr in rt.safety.history:
                self._on_transition(tr)
            ticker = asyncio.create_task(self._tick(rt), name="telemetry-tick")
            self._ready.set()
            await self._quit.wait()
            ticker.cancel()
            self._cancel_campaign()

    def _campaign_running(self) -> bool:
        return bool(self._campaign) and not self._campaign["task"].done()

    def _cancel_campaign(self) -> None:
        """Cancel the running campaign, if any (call in the bench loop)."""
        if self._campaign_running():
            self._campaign["task"].cancel()

    def _call(self, fn: Callable[[], Any], timeout_s: float = COMMAND_TIMEOUT_S) -> Any:
        """Run ``fn()`` in the bench loop and return its result (or raise its exception)."""
        if self._loop is None or self.rt is None or not self._ready.is_set():
            raise CommandRefused("bench not connected")

        async def inside() -> Any:
            return fn()
        return asyncio.run_coroutine_threadsafe(inside(), self._loop).result(timeout_s)

    # -- commands -------------------------------------------------------------------------
    def _command(self, name: str, who: str, fn: Callable[[], Any], **data: Any) -> Any:
        try:
            result = self._call(fn)
        except Exception as err:
            self.events.add("refused", f"{name} refused: {err}", who=who, severity="warning")
            raise
        self._status_cache = (0.0, None)  # the next status shows the command's effect
        self.events.add("command", name + (f" {data}" if data else ""), who=who)
        self._record_command(who, name, **data)
        return result

    def enable(self, who: str = "") -> None:
        """Servo on and move to neutral (Disabled -> Enabled -> Parked); raises CommandRefused."""
        rt = self._rt()
        self._command("enable", who, lambda: rt.enable(who))

    def disable(self, who: str = "") -> None:
        """Servos off from Parked or Enabled (Parked -> Disabled); raises CommandRefused."""
        rt = self._rt()
        self._command("disable", who, lambda: rt.safety.command("disable", rt.now(), who))

    def park(self, who: str = "") -> None:
        """Move to neutral and hold; raises CommandRefused."""
        rt = self._rt()
        self._command("park", who, lambda: rt.park(who))

    def stop(self, who: str = "") -> None:
        """Controlled stop: taper out to neutral (cancels a running campaign)."""
        rt = self._rt()
        self._outcome_hint = "stopped"

        def do() -> None:
            self._cancel_campaign()
            rt.stop(who)
        self._command("stop", who, do)

    def estop(self, who: str = "") -> None:
        """Zero every speed command and switch the servos off at once (latches Fault)."""
        rt = self._rt()

        def do() -> None:
            self._cancel_campaign()
            rt.estop(who)
        self._command("estop", who, do)

    def reset(self, who: str = "") -> list[str]:
        """Clear a latched fault: every drive alarm reset and re-read, then Fault -> Disabled.
        Returns the report (a line per drive alarm, cleared or persisting; each is also an
        event); raises CommandRefused in other states."""
        rt = self._rt()
        task = self._command("reset", who, lambda: rt.reset(who))

        async def done() -> list[str]:
            return await task
        assert self._loop is not None  # _command ran in it
        return asyncio.run_coroutine_threadsafe(done(), self._loop).result(COMMAND_TIMEOUT_S)

    def plan(self, spec: dict | MotionSpec, want_motion: bool = True, *, for_start: bool = False
             ) -> tuple[PlannedMotion | dict, PreflightReport]:
        """Validate a motion spec, then plan and pre-flight it in a worker process, within
        the configuration's ``[limits]``: (the planned motion, or only its description without
        ``want_motion``; the report). Raises ConfigError, or CommandRefused while another
        pre-flight runs in the same worker (one at a time: a client cannot queue unbounded
        work). A Start's (``for_start``) has a worker of its own: asked-for pre-flights,
        anyone's, do not hold it up."""
        data = parse_spec(spec).model_dump(exclude_none=True)
        worker = START_WORKER if for_start else WORKER
        return worker.call((data, self.cfg.platform, self.cfg.limits),
                           {"default_taper_s": self.cfg.loop.taper_s, "want_motion": want_motion,
                            "rate_hz": max(self.cfg.loop.rate_hz, 50.0), "loop": self.cfg.loop})

    def preflight(self, spec: dict | MotionSpec) -> dict[str, Any]:
        """Pre-flight a motion spec (nothing moves): the report as a dict plus the motion."""
        motion, report = self.plan(spec, want_motion=False)
        return {**report.as_dict(), "motion": motion}

    def start(self, spec: dict | MotionSpec, who: str = "") -> dict[str, Any]:
        """Pre-flight and start a motion from Parked, recording it as a run.

        Raises ConfigError (bad spec), PreflightError (out of envelope; nothing moves) or
        CommandRefused (not Parked, or the run cannot be recorded: nothing runs unrecorded).
        Returns the pre-flight report, the motion and run id."""
        try:
            planned, checked = self.preflight_or_raise(spec)  # reported in any state
            self._rt().safety.check("start")
            rt = self._rt()
        except Exception as err:
            self.events.add("refused", f"start refused: {err}", who=who, severity="warning")
            raise
        self._outcome_hint = ""
        # Opening the run's files takes ~0.1 s: done here, in the caller's thread, before the
        # motion starts (the first samples are the parked platform), never on the bench loop.
        run_id = self._start_recording(planned, who)

        def do() -> dict[str, Any]:
            report = rt.start(planned.motion, planned.duration_s, who, report=checked)
            with self._rec_lock:
                self._motion_t0 = rt.motion_t0
            return {"preflight": report, "motion": planned.as_dict(), "run_id": run_id}
        try:
            return self._command("start", who, do, motion=planned.description)
        except Exception:
            self._finish_recording("stopped")  # refused by the state machine: nothing moved
            raise

    def preflight_or_raise(self, spec: dict | MotionSpec) -> tuple[PlannedMotion, PreflightReport]:
        """The planned motion and its accepted pre-flight (the Start's worker process); raises
        PreflightError when it leaves the envelope, ConfigError or CommandRefused."""
        planned, report = self.plan(spec, for_start=True)
        report.raise_if_rejected()
        return planned, report  # type: ignore[return-value]

    def start_campaign(self, name: str, who: str = "", text: str | None = None) -> dict[str, Any]:
        """Run a campaign in the bench loop: ``<campaigns_dir>/NAME.toml`` by name only, or
        its TOML ``text`` as a client sent it (``bench run FILE`` while an engine serves the
        bench; NAME then only labels it). The campaign enables, plays and records its own
        steps. Raises ConfigError or CommandRefused."""
        from seabench.bench.campaigns.campaign import load_campaign, parse_campaign, run_campaign
        if text is None:
            path = self._campaign_path(name)
            campaign = load_campaign(path)
        else:
            if not CAMPAIGN_NAME.fullmatch(name or ""):
                raise ConfigError("not a campaign name (letters, digits, _ and -; no path)",
                                  field="campaign")
            path = Path(f"<{name}.toml sent by {who or 'a client'}>")
            campaign = parse_campaign(text, str(path))
            files = [s.name for s in campaign.steps if getattr(s, "profile", None)]
            if files:
                raise ConfigError(f"step(s) {', '.join(files)} name profile files: a campaign "
                                  "sent as text cannot make the engine open files; install it "
                                  "in the campaigns folder and start it by name",
                                  file=str(path), field="steps.profile")
        rt = self._rt()
        if self._campaign_running():
            raise CommandRefused(f"campaign {self._campaign['name']} is already running")
        progress: list[Any] = []

        def do() -> dict[str, Any]:
            if rt.safety.state not in (State.PARKED, State.DISABLED):
                rt.safety.check("start")
            coro = run_campaign(rt, campaign, runs_dir=self.runs_dir, operator=who or
                                self.cfg.operator, progress=progress.append)
            task = asyncio.get_running_loop().create_task(coro, name=f"campaign-{name}")
            self._campaign = {"name": name, "task": task, "progress": progress, "result": None}
            task.add_done_callback(self._campaign_done)
            return {"campaign": name, "path": str(path)}
        return self._command("campaign", who, do, campaign=name)

    def campaigns(self) -> list[str]:
        """Campaign names available to start: ``[limits] campaigns_dir`` (or
        ``--campaigns-dir``), then those shipped with seabench."""
        return campaign_names(self.campaigns_dir)

    def _campaign_path(self, name: str) -> Path:
        """The file of a campaign NAME: a client names one, never a path (no slash, no
        dots), so no request opens a file outside the campaign folders."""
        return find_campaign(name, self.campaigns_dir)

    def _campaign_done(self, task: asyncio.Task) -> None:
        c = self._campaign
        if c is None:
            return
        if task.cancelled():
            self.events.add("campaign", f"campaign {c['name']} cancelled", severity="warning")
        elif task.exception() is not None:
            self.events.add("campaign", f"campaign {c['name']} failed: {task.exception()}",
                            severity="alarm", needs_ack=True)
        else:
            c["result"] = task.result()
            steps = c["result"].get("steps", [])
            self.events.add("campaign", f"campaign {c['name']} done: " + ", ".join(
                f"{s.get('name')} {s.get('outcome')}" for s in steps))

    def settle(self, cycles: int = 2, timeout_s: float = 5.0) -> None:
        """Block until the loop has run ``cycles`` more cycles (commands reach the drives on
        the cycle after they are given)."""
        rt = self._rt()

        async def wait() -> None:
            start = rt.stats.cycles
            while 0 <= rt.stats.cycles - start < cycles:
                await asyncio.sleep(rt.period_s / 4)
        asyncio.run_coroutine_threadsafe(wait(), self._loop).result(timeout_s)  # type: ignore[arg-type]

    def flush_records(self, timeout_s: float = 30.0) -> None:
        """Wait until every finished run has been closed (its recorder thread joined)."""
        self._workers.submit(lambda: None).result(timeout_s)

    def acknowledge(self, event_id: int, who: str) -> dict[str, Any]:
        """Acknowledge an event of the log; raises KeyError for an unknown id."""
        return self.events.acknowledge(event_id, who)

    def _adopt_loop_clock(self) -> None:
        """Link utilisation reads ``asyncio.get_event_loop().time()``: give a reading thread
        that has no loop the bench loop (only its clock is read, which is thread-safe)."""
        try:
            asyncio.get_event_loop()
        except RuntimeError:
            asyncio.set_event_loop(self._loop)

    def _rt(self) -> Runtime:
        if self.rt is None:
            raise CommandRefused("bench not connected")
        return self.rt

    # -- runs -----------------------------------------------------------------------------
    def _start_recording(self, planned: PlannedMotion, who: str) -> str:
        """The run's recording, opened just before the start. Raises CommandRefused naming the
        runs directory and the cause when it cannot be (read-only, disk full, below the
        ``[recording] min_free_mb`` floor): nothing has moved, and nothing runs unrecorded."""
        self._adopt_loop_clock()  # the manifest's clock and bench time, read from this thread
        try:
            rec = RunRecording.start(self.rt, planned, directory=self.runs_dir,
                                     operator=who or self.cfg.operator,
                                     config_text=self.config_text)
        except Exception as err:
            if not isinstance(err, RecordingError):
                log.exception("run recording failed to start")
            text = f"start refused: the run cannot be recorded: {err}"
            self.events.add("refused", text, who=who, severity="alarm", needs_ack=True)
            raise CommandRefused(text) from err
        with self._rec_lock:
            self._recording = rec
            self._planned = planned
        self.events.add("run", f"run {rec.run_id} recording", who=who)
        return rec.run_id

    def _record_command(self, who: str, command: str, **data: Any) -> None:
        with self._rec_lock:
            rec = self._recording
        if rec is not None:
            try:
                rec.command(who, command, **data)
            except Exception:  # never let the record break a command (e.g. estop)
                log.exception("could not record command %s", command)

    def _finish_recording(self, outcome: str) -> None:
        with self._rec_lock:
            rec, self._recording = self._recording, None
        if rec is None:
            return

        planned, t0, rt = self._planned, self._motion_t0, self.rt

        def finish() -> None:
            result = None
            if outcome == "completed" and planned is not None and rt is not None:
                try:
                    result = run_metrics(rt, planned, t0)
                except Exception:  # the run is still finished, without metrics.json
                    log.exception("tracking metrics of the run failed")
            try:
                run_id = rec.finish(outcome, result)
                self.events.add("run", f"run {run_id} finished: {outcome}")
            except Exception as err:
                log.exception("run recording failed to finish")
                self.events.add("run", f"run recording failed to finish: {err}",
                                severity="alarm", needs_ack=True)
        try:
            self._workers.submit(finish)
        except RuntimeError:  # executor shut down: finish here
            finish()

    def _on_transition(self, tr: Transition) -> None:
        """Safety listener (bench loop): log it, and finish the run when the motion ends."""
        fault = tr.target is State.FAULT
        self._status_cache = (0.0, None)
        self.events.add("fault" if fault else "state",
                        f"{tr.source.value} → {tr.target.value}: {tr.cause}", who=tr.who,
                        severity="alarm" if fault else "info", needs_ack=fault, t_s=tr.t_s)
        if self._finish_at_rest is not None and tr.source is State.FAULT:
            # reset before the stop was over: the faulted run's record ends with its fault
            outcome, self._finish_at_rest = self._finish_at_rest[0], None
            self._finish_recording(outcome)
        if tr.source in MOVING and tr.target not in MOVING:
            outcome = "fault" if fault else (self._outcome_hint or "completed")
            if tr.source is State.TAPERING_OUT and not fault:
                outcome = "stopped"
            if fault:  # the record goes on through the controlled stop to servo off
                self._finish_at_rest = (outcome, tr.t_s, tr.t_s + FAULT_RECORD_S)
            else:
                self._finish_recording(outcome)

    def _finish_when_at_rest(self, t_s: float, rt: Runtime) -> None:
        """Sample listener (bench loop): close a faulted run's record once the platform is
        at rest (legs stand, servos off; that cycle's sample is still recorded), or after
        ``FAULT_RECORD_S`` whatever happens; never at a sample from before the fault (one a
        sensor's poller raised while the cycle was reading, the cycle's sample then carrying
        the cycle's earlier start), so the record always holds the fault's own instant."""
        pending = self._finish_at_rest
        if pending is None:
            return
        outcome, t_fault, deadline = pending
        if t_s >= t_fault and (rt.at_rest or t_s >= deadline):
            self._finish_at_rest = None
            with self._rec_lock:
                rec = self._recording
            if rec is not None:
                rec.command("bench", "at rest: legs stand, servos off" if rt.at_rest
                            else f"record closed {FAULT_RECORD_S:g} s after the fault, not at rest")
            # closed once this cycle's listeners are done: the record's own listener may come
            # after this one, and a worker closing it meanwhile would lose the at-rest sample
            try:
                asyncio.get_running_loop().call_soon(self._finish_recording, outcome)
            except RuntimeError:  # not on the loop (a listener called from elsewhere)
                self._finish_recording(outcome)

    # -- telemetry and status -------------------------------------------------------------
    def _publish(self, t_s: float, rt: Runtime) -> None:
        """Sample listener (bench loop): a compact frame at most every 1/telemetry_rate_hz."""
        now = time.monotonic()
        if now - self._last_frame_s < 0.95 / self.telemetry_rate_hz:
            return
        self._last_frame_s = now
        self.telemetry.put(self._frame(t_s, rt))

    async def _tick(self, rt: Runtime) -> None:
        """Publish between control cycles too: the sensors poll at 25 Hz, faster than a 10 Hz
        loop, and a frame is due every 1/telemetry_rate_hz even when a cycle overruns."""
        period_s = 1.0 / self.telemetry_rate_hz
        while True:
            await asyncio.sleep(period_s)
            if time.monotonic() - self._last_frame_s >= period_s:
                self._publish(rt.now(), rt)

    def _frame(self, t_s: float, rt: Runtime) -> dict[str, Any]:
        sensors = rt.sensors
        att = getattr(sensors.get("attitude"), "value", None)
        return {
            "t_s": round(t_s, 4), "wall_s": time.time(), "cycle": rt.stats.cycles,
            "state": rt.safety.state.value,
            "fault": rt.safety.fault_cause,
            "pose_cmd": pose_display(rt.pose_cmd), "pose_meas": pose_display(rt.pose_meas),
            # one cycle's values together, so a row of the legs table is never a mix of times
            "legs": {"position_mm": rounded(rt.pos_mm), "target_mm": rounded(rt.target_mm),
                     "speed_cmd_mm_s": rounded(rt.speed_cmd_mm_s),
                     "speed_mm_s": rounded([or_nan(getattr(fb, "speed_mm_s", None))
                                            for fb in rt.feedback]),
                     "following_error_mm": rounded(rt.target_mm - rt.pos_mm)},
            "lifting_end_mm": self.arm.displacement_mm(getattr(sensors.get("laser"), "value", None)),
            "stress_mpa": self.arm.stress_mpa(getattr(sensors.get("strain"), "value", None)),
            "attitude": None if att is None else {
                "roll_deg": round(att.roll_deg, 3), "pitch_deg": round(att.pitch_deg, 3),
                "yaw_deg": round(att.yaw_deg, 3)},
        }

    def state(self) -> str:
        """The safety state's name (``"parked"``, ``"running"``, ...)."""
        return self._rt().safety.state.value

    def status(self, max_age_s: float = 0.25) -> dict[str, Any]:
        """Everything the dashboard shows, JSON-ready, read without entering the bench loop.
        Shared for ``max_age_s`` between callers: ten polling browsers cost one build (its
        percentiles hold the GIL the bench thread needs)."""
        with self._status_lock:
            t, cached = self._status_cache
            if cached is not None and time.monotonic() - t < max_age_s:
                return cached
            fresh = self._build_status()
            self._status_cache = (time.monotonic(), fresh)
            return fresh

    def _build_status(self) -> dict[str, Any]:
        rt = self._rt()
        self._adopt_loop_clock()
        snap = rt.snapshot()
        for i, leg in enumerate(snap["legs"]):
            code = getattr(rt.legs[i], "alarm", None)
            leg["alarm_code"] = code
            leg["alarm"] = "" if code is None else alarm_meaning(code)
        sensors = snap.pop("sensors")
        laser = sensors.get("laser", {}).get("value")
        strain = sensors.get("strain", {}).get("value")
        c = self._campaign
        with self._rec_lock:
            run_id = getattr(self._recording, "run_id", None)
            planned, t0 = self._planned, self._motion_t0
        return {
            **snap, "simulated": self.sim, "operator": self.cfg.operator, "name": self.cfg.name,
            "attitude": sensors.get("attitude"),
            "lifting_end": {"displacement_mm": self.arm.displacement_mm(laser), "raw_mm": laser,
                            **self._geometry},
            # the motion being played and recorded: its progress is now_t_s - started_t_s
            "motion": None if planned is None or run_id is None else {
                "description": planned.description, "duration_s": planned.duration_s,
                "taper_s": planned.taper_s, "started_t_s": t0,
                "now_t_s": self._loop.time() if self._loop is not None else None},
            "strain": {"microstrain": strain, "stress_mpa": self.arm.stress_mpa(strain),
                       **self.arm.limits()},
            "sensors": {k: {kk: v[kk] for kk in ("t_s", "misses", "error")} for k, v in sensors.items()},
            "devices": device_health(rt),
            "history": [tr.as_dict() for tr in rt.safety.history[-50:]],
            "run_id": run_id, "recording": run_id is not None,
            "campaign": None if c is None else {
                "name": c["name"], "running": not c["task"].done(),
                "progress": [str(p) for p in c["progress"][-20:]],
                "progress_count": len(c["progress"]), "result": c["result"]},
            "allowed": allowed(rt.safety.state),
            "last_estop": dict(rt.last_estop) if rt.last_estop else None,
        }


__all__ = ["BenchService", "CommandRefused"]
