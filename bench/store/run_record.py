"""Record everything while a motion runs: one ``Recorder`` run per played motion.

    rec = RunRecording.start(rt, planned, directory="runs", operator="ana")
    result = await play(rt, planned)
    rec.finish("completed", result)

``start`` hooks a sample listener into ``rt.sample_listeners`` (called every loop cycle; it only
copies numbers into a row and calls ``Recorder.record``, which touches memory only) and a
listener into ``rt.safety.listeners`` (every state transition and fault becomes an event).
Loop statistics go in as ``loop_stats`` events every ``STATS_EVERY_S`` of loop time; operator
commands as ``command`` events (``command``). ``finish`` unhooks both, writes ``metrics.json``
beside the samples and closes the recorder.

The manifest holds what the run depends on (``provenance_manifest``): the bench TOML, the
controller, the motion, and ``files`` (sha256 and text of controllers/presets.toml,
config/arm.toml and, in a campaign, its file), ``git_dirty``, and ``clock`` (``virtual`` or
``realtime``) with ``started_wall_unix_s`` and ``started_bench_s``: in virtual time the samples'
``t_s`` run faster than the wall clock. A simulated arm that took other values than
config/arm.toml's (``bench_session``'s ``arm_overrides``, a sweep case's ``arm.*`` factors)
adds ``arm_overrides`` (``{"loads.payload_kg": 10.0}``): the stresses are E·ε with its E, and
``measure_run`` reads the arm through them (``arm_of``).

Channels (``name_unit``; NaN until a device has answered):

* pose: ``{surge,sway,heave}_{cmd,meas}_mm``, ``{roll,pitch,yaw}_{cmd,meas}_deg``, and
  ``pose_t_s`` (loop time the legs were sampled: the pose's own instant); a drive played to
  reach a target (``reference``, drive iteration) records the target as ``*_cmd_*`` and what
  the loop played as ``{dof}_drive_{unit}``, the last channels;
* each leg ``L``: ``L_position_mm``, ``L_target_mm``, ``L_speed_cmd_mm_s``, ``L_speed_mm_s``,
  ``L_load_pct``, ``L_following_error_mm`` (target − position, the loop's),
  ``L_drive_following_error_mm`` (as the drive reports it);
* ``leg_read_failures_count``: legs whose feedback read failed in the cycle (their values are
  the last ones read). A cycle in which no leg answered is a row too, at the loop time of its
  compute (its ``pose_t_s`` is the last reading's), and a ``note`` event marks each such
  stretch;
* attitude: ``attitude_{roll,pitch,yaw}_deg``, ``attitude_acc_{x,y,z}_g``, ``attitude_t_s``;
* laser: ``laser_mm`` (the distance reported), ``laser_t_s`` (when it was read);
* strain, per logger channel ``c``: ``strain_c_ue``, ``stress_c_mpa`` (E·ε, E of the arm:
  config/arm.toml's, or its ``arm_overrides``), and ``strain_t_s``;
* load cylinder, when the bench has one (``rt.load_feedback``, an AsdB2Feedback, and the
  program's target ``rt.load_program(t)``): ``load_position_mm``, ``load_target_mm``,
  ``load_speed_mm_s``, ``load_load_pct``.
"""
from __future__ import annotations

import asyncio
import hashlib
import logging
import math
import re
import subprocess
import threading
import time
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from seabench.bench.store.recording import Recorder, RecordingError, check_recordable, write_json_atomic
from seabench.bench.store.strain import ArmGeometry, Material, load_geometry, load_material

log = logging.getLogger(__name__)

STATS_EVERY_S = 5.0
METRICS_FILE = "metrics.json"
_POSE = (("surge", "mm", 1e3), ("sway", "mm", 1e3), ("heave", "mm", 1e3),
         ("roll", "deg", 180 / math.pi), ("pitch", "deg", 180 / math.pi),
         ("yaw", "deg", 180 / math.pi))
_LEG = ("position_mm", "target_mm", "speed_cmd_mm_s", "speed_mm_s", "load_pct",
        "following_error_mm", "drive_following_error_mm")


def _ident(name: str) -> str:
    """A device or channel name as a channel-name part: lower case, letters and digits."""
    return re.sub(r"[^a-z0-9]", "", name.lower()) or "x"


def strain_channel_names(rt) -> list[str]:
    """The strain logger's channel names (``A``, ``B`` by default), or [] without a logger."""
    dev = rt.devices.role("strain")
    if dev is None:
        return []
    names = getattr(dev, "channel_names", None)
    return list(names) if names else list((rt.sensors.get("strain").value or {}).keys())


def channel_names(rt, drive: bool = False) -> list[str]:
    """Every channel a recording of ``rt`` has, in row order (``drive``: with the played
    drive's pose channels, see ``RunRecording``'s ``reference``)."""
    ch = [f"{d}_{kind}_{u}" for kind in ("cmd", "meas") for d, u, _ in _POSE] + ["pose_t_s"]
    ch += [f"{_ident(leg)}_{q}" for leg in rt.leg_names for q in _LEG]
    ch.append("leg_read_failures_count")
    if rt.devices.role("attitude") is not None:
        ch += [f"attitude_{a}_deg" for a in ("roll", "pitch", "yaw")]
        ch += [f"attitude_acc_{a}_g" for a in "xyz"] + ["attitude_t_s"]
    if rt.devices.role("laser") is not None:
        ch += ["laser_mm", "laser_t_s"]
    strains = strain_channel_names(rt)
    for c in strains:
        ch += [f"strain_{_ident(c)}_ue", f"stress_{_ident(c)}_mpa"]
    if strains:
        ch.append("strain_t_s")
    if rt.devices.role("load") is not None:
        ch += ["load_position_mm", "load_target_mm", "load_speed_mm_s", "load_load_pct"]
    if drive:
        ch += [f"{d}_drive_{u}" for d, u, _ in _POSE]
    return ch


def _num(x: Any) -> float:
    return float("nan") if x is None else float(x)


def _config_text(cfg, given: str) -> str:
    if given:
        return given
    try:
        return Path(cfg.source).read_text(encoding="utf-8") if cfg.source else ""
    except OSError:
        return ""


def file_manifest(path: str | Path, text: str | None = None) -> dict:
    """``{"path", "sha256", "text"}`` of a file the run depends on (``text``: its content,
    when already read); ``sha256`` and ``text`` are None with an ``error`` if unreadable."""
    try:
        text = Path(path).read_text(encoding="utf-8") if text is None else text
    except (OSError, UnicodeDecodeError) as err:
        return {"path": str(path), "sha256": None, "text": None, "error": str(err)}
    return {"path": str(path), "sha256": hashlib.sha256(text.encode()).hexdigest(), "text": text}


def git_dirty(where: str | Path = Path(__file__).parent) -> bool | None:
    """True when ``git status --porcelain`` lists anything (uncommitted or untracked files) in
    the checkout holding ``where``; None outside a checkout or without git."""
    try:
        done = subprocess.run(["git", "status", "--porcelain"], cwd=where, capture_output=True,
                              text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return bool(done.stdout.strip()) if done.returncode == 0 else None


def _bench_loop() -> asyncio.AbstractEventLoop | None:
    """The running loop, or the bench loop a worker thread was given (``set_event_loop``, as
    the dashboard's threads are: reading its clock is thread-safe); None if neither. The main
    thread is not asked for a set loop: asyncio would create one."""
    try:
        return asyncio.get_running_loop()
    except RuntimeError:
        pass
    if threading.current_thread() is threading.main_thread():
        return None
    try:
        return asyncio.get_event_loop_policy().get_event_loop()
    except RuntimeError:
        return None


def clock_manifest() -> dict:
    """Which clock the run is timed by and both times at its start: ``clock`` ``virtual``
    (a simulated bench faster than real time, ``drivers.clock``) or ``realtime``,
    ``started_wall_unix_s`` (time.time()) and ``started_bench_s`` (the loop's clock, the
    samples' ``t_s``). Without a bench loop (``_bench_loop``) ``clock`` and
    ``started_bench_s`` are None."""
    from seabench.drivers import clock
    loop = _bench_loop()
    if loop is None:
        return {"clock": None, "started_wall_unix_s": time.time(), "started_bench_s": None}
    return {"clock": "virtual" if clock.is_virtual(loop) else "realtime",
            "started_wall_unix_s": time.time(), "started_bench_s": loop.time()}


def provenance_manifest(campaign_file: str | None, clock_info: dict) -> dict:
    """The manifest's provenance entries: ``files`` (sha256 and text of the presets, the arm
    configuration and, in a campaign, its file), ``git_dirty`` and the clock (see
    ``clock_manifest``)."""
    from seabench.controllers.arm_config import ARM_CONFIG
    presets = resources.files("seabench.controllers").joinpath("presets.toml")
    files = {"presets": file_manifest("controllers/presets.toml",
                                      presets.read_text(encoding="utf-8")),
             "arm": file_manifest(ARM_CONFIG)}
    if campaign_file:
        files["campaign"] = file_manifest(campaign_file)
    return {"files": files, "git_dirty": git_dirty(), **clock_info}


def controller_manifest(name: str) -> dict:
    """Controller name, its parameters and (fuzzy) the rule tables' TOML text."""
    from seabench.controllers.leg_control import DEFAULT_PARAMS
    out: dict[str, Any] = {"name": name, "params": dict(DEFAULT_PARAMS.get(name, {}))}
    if name == "fuzzy":
        out["fuzzy_rules_toml"] = resources.files("seabench.controllers").joinpath(
            "fuzzy_rules.toml").read_text(encoding="utf-8")
    return out


class RunRecording:
    """One recorded run of a planned motion on a live runtime (see the module docstring)."""

    def __init__(self, rt, recorder: Recorder, channels: list[str], reference=None):
        self.rt, self.recorder, self.channels = rt, recorder, channels
        self._reference = reference
        self.run_id: str = recorder.run_id
        self.path: Path = recorder.path
        self._strains = strain_channel_names(rt)
        # stress = E eps with the E of the arm the strains come from (a simulated arm may
        # take other config/arm.toml values: ``bench_session``'s ``arm_overrides``)
        overrides = getattr(rt, "arm_overrides", None)
        self._e_pa = (arm_of(overrides)[0] if overrides else load_material()).e_pa
        self._row = np.full(len(channels), np.nan)
        self._t_stats = -math.inf
        self._last_t = self._last_t_now = -math.inf
        self._errors = 0
        self._finished = False
        self._recorder_faulted = False
        self._unread_cycles = 0  # cycles in a row in which no leg answered

    @classmethod
    def start(cls, rt, planned, *, directory: str, operator: str, config_text: str = "",
              campaign: str | None = None, step: str | None = None,
              extra: dict | None = None, reference=None) -> "RunRecording":
        """Open ``directory/<run_id>`` and hook into ``rt``. ``planned``: the PlannedMotion to
        be played; ``config_text``: the bench TOML (default: read from ``rt.config.source``);
        ``extra``: more manifest entries (JSON); ``reference``: the target motion ``planned``
        (a drive) aims at, recorded as the commanded pose (see the module docstring). Blocks
        for the directory, SQLite, fsync and ``git rev-parse`` (about 0.1 s): call it while
        parked, or use ``start_async`` from the loop. Raises RecordingError, also when ``directory`` cannot be written or has less free
        space than ``[recording] min_free_mb`` (nothing may run unrecorded)."""
        check_recordable(directory, rt.config.recording.min_free_mb)
        self = cls._open(rt, planned, directory=directory, operator=operator,
                         config_text=config_text, campaign=campaign, step=step, extra=extra,
                         reference=reference)
        self._hook()
        return self

    @classmethod
    async def start_async(cls, rt, planned, **kwargs) -> "RunRecording":
        """``start`` with the blocking part in a worker thread, so the control loop running
        on this event loop never stalls; same arguments. Raises RecordingError."""
        await asyncio.to_thread(check_recordable, kwargs["directory"],
                                rt.config.recording.min_free_mb)
        kwargs.setdefault("clock_info", clock_manifest())   # the loop's clock, on its thread
        self = await asyncio.to_thread(cls._open, rt, planned, **kwargs)
        self._hook()
        return self

    @classmethod
    def _open(cls, rt, planned, *, directory: str, operator: str, config_text: str = "",
              campaign: str | None = None, step: str | None = None,
              extra: dict | None = None, clock_info: dict | None = None,
              reference=None) -> "RunRecording":
        """``clock_info``: ``clock_manifest()`` taken on the loop's thread (this may run in a
        worker thread); taken here when None."""
        cfg = rt.config
        text = _config_text(cfg, config_text)
        motion = planned.as_dict()
        campaign_file = (extra or {}).get("campaign_file") if campaign else None
        provenance = provenance_manifest(campaign_file, clock_info or clock_manifest())
        manifest: dict[str, Any] = {
            "config_text": text, "config_file": cfg.source or None,
            "config_file_sha256": cfg.sha256 or None, "bench": cfg.name,
            "controller": controller_manifest(rt.controller_name),
            "sea_state": {"name": motion["description"], **motion}, "seed": planned.seed,
            "operator": operator, "campaign": campaign, "step": step,
            "loop_rate_hz": rt.rate_hz, "simulated": bool(getattr(rt, "simbench", None)),
            **provenance, **(extra or {})}
        if getattr(rt, "arm_overrides", None):
            manifest["arm_overrides"] = dict(rt.arm_overrides)
        channels = channel_names(rt, drive=reference is not None)
        rec = Recorder.open(directory, channels=channels, manifest=manifest,
                            flush_s=cfg.recording.flush_s)
        self = cls(rt, rec, channels, reference)
        self._motion = motion
        return self

    def _hook(self) -> None:
        self.rt.sample_listeners.append(self._on_sample)
        self.rt.safety.listeners.append(self._on_transition)
        self._event("note", f"recording started: {self._motion['description']}",
                    motion=self._motion)

    def _unhook(self) -> None:
        for listeners, fn in ((self.rt.sample_listeners, self._on_sample),
                              (self.rt.safety.listeners, self._on_transition)):
            if fn in listeners:
                listeners.remove(fn)

    # -- listeners (loop thread; memory only) --------------------------------------------
    def _on_sample(self, t_s: float, rt) -> None:
        self._check_recorder(rt)
        if t_s <= self._last_t:  # the legs' sampling instants did not move: no leg answered
            t_s = self._now()
            if t_s <= self._last_t:
                return
        try:
            self._last_t_now = t_s
            self._fill(rt, t_s)
            self.recorder.record(t_s, self._row)
            self._last_t = t_s
            self._mark_unread(t_s, rt)
            if t_s - self._t_stats >= STATS_EVERY_S:
                self._t_stats = t_s
                self.recorder.event(t_s, "loop_stats", "loop statistics", **rt.stats.summary())
        except (RecordingError, TypeError, ValueError) as err:  # never break the loop
            self._errors += 1
            if self._errors == 1:
                log.error("run %s: sample not recorded: %s", self.run_id, err)

    def _fill(self, rt, t_s: float) -> None:
        row, k = self._row, 0
        for pose in (self._commanded(rt, t_s), rt.pose_meas):
            row[k:k + 6] = np.asarray(pose, float) * [s for _, _, s in _POSE]
            k += 6
        row[k] = float(np.mean(rt.t_sample))
        k += 1
        for i in range(rt.n):
            fb = rt.feedback[i]
            row[k:k + 7] = (rt.pos_mm[i], rt.target_mm[i], rt.speed_cmd_mm_s[i],
                            _num(getattr(fb, "speed_mm_s", None)),
                            _num(getattr(fb, "load_pct", None)), rt.target_mm[i] - rt.pos_mm[i],
                            _num(getattr(fb, "following_error_mm", None)))
            k += 7
        # after the read phase a leg's miss count is non-zero only if this cycle's read failed
        # (a good read zeroes it)
        row[k] = np.count_nonzero(rt.misses)
        k += 1
        k = self._fill_sensors(rt, row, k)
        if self._reference is not None:
            row[k:k + 6] = np.asarray(rt.pose_cmd, float) * [s for _, _, s in _POSE]

    def _commanded(self, rt, t_s: float) -> np.ndarray:
        """The pose recorded as commanded: the loop's, or, with a ``reference``, the target's
        at the sample's instant while the drive plays (a stopped or faulted motion's fade is
        the loop's own: then the loop's)."""
        if (self._reference is None or rt.motion is None or rt.stop_t0 is not None
                or rt.safety.state.value not in ("running", "tapering_out")):
            return rt.pose_cmd
        tm = min(max(t_s - rt.motion_t0, 0.0), rt.motion_duration_s)
        return self._reference.pose(tm)[0]

    def _check_recorder(self, rt) -> None:
        """Fault the bench (a controlled stop) once the recorder says it cannot write: an
        attribute read, no I/O on the loop."""
        failure = self.recorder.failure
        if failure and not self._recorder_faulted:
            self._recorder_faulted = True
            log.error("run %s: recorder failed: %s", self.run_id, failure)
            rt.safety.fault(f"recorder: {failure}", self._now())

    def _mark_unread(self, t_s: float, rt) -> None:
        """A ``note`` where a stretch of cycles without any leg reading starts and ends."""
        if np.count_nonzero(rt.misses) == rt.n:
            self._unread_cycles += 1
            if self._unread_cycles == 1:
                self._event("note", f"no leg answered: cycle recorded with "
                            f"leg_read_failures_count = {rt.n}, positions as last read",
                            t_s=t_s, legs=rt.n)
        elif self._unread_cycles:
            self._event("note", f"leg readings back after {self._unread_cycles} cycles in "
                        "which no leg answered", t_s=t_s, cycles=self._unread_cycles)
            self._unread_cycles = 0

    def _fill_sensors(self, rt, row: np.ndarray, k: int) -> int:
        if rt.devices.role("attitude") is not None:
            s = rt.sensors.get("attitude")
            v = s.value if s else None
            if v is not None:
                row[k:k + 7] = (v.roll_deg, v.pitch_deg, v.yaw_deg, *v.acc_g, _num(s.t_s))
            k += 7
        if rt.devices.role("laser") is not None:
            s = rt.sensors.get("laser")
            if s and s.value is not None:
                row[k:k + 2] = (float(s.value), _num(s.t_s))
            k += 2
        if self._strains:
            s = rt.sensors.get("strain")
            v = (s.value if s else None) or {}
            for c in self._strains:
                ue = _num(v.get(c))
                row[k:k + 2] = (ue, ue * 1e-6 * self._e_pa / 1e6)
                k += 2
            row[k] = _num(s.t_s) if s else math.nan
            k += 1
        if rt.devices.role("load") is not None:
            fb = getattr(rt, "load_feedback", None)
            prog = getattr(rt, "load_program", None)
            try:
                target = prog(self._last_t_now) if prog else math.nan
            except (RuntimeError, TypeError, ValueError):
                target = math.nan
            row[k:k + 4] = (_num(getattr(fb, "position_mm", None)), target,
                            _num(getattr(fb, "speed_mm_s", None)),
                            _num(getattr(fb, "load_pct", None)))
            k += 4
        return k

    def _on_transition(self, tr) -> None:
        d = tr.as_dict()
        text = f"{d['from']} -> {d['to']}" + (f": {d['cause']}" if d["cause"] else "")
        self._event("state", text, t_s=tr.t_s, **{k: v for k, v in d.items() if k != "t_s"})
        if d["to"] == "fault":
            self._event("fault", d["cause"] or "fault", t_s=tr.t_s, who=d["who"])

    def _event(self, kind: str, text: str, t_s: float | None = None, **data: Any) -> None:
        try:
            self.recorder.event(self._now() if t_s is None else t_s, kind, text, **data)
        except RecordingError as err:
            log.warning("run %s: event not recorded: %s", self.run_id, err)

    def _now(self) -> float:
        """The runtime's time: its loop's clock, also from another thread (the engine opens
        and closes runs from its workers; a loop's ``time()`` only reads a clock)."""
        try:
            return asyncio.get_running_loop().time()
        except RuntimeError:
            loop = getattr(self.rt, "loop", None)
            if loop is not None and not loop.is_closed():
                return loop.time()
            return self._last_t if math.isfinite(self._last_t) else 0.0

    # -- the caller's side ---------------------------------------------------------------
    def command(self, who: str, command: str, **data) -> None:
        """Record an operator command (``who``: operator or client, ``command``: e.g.
        ``stop``; ``data``: JSON arguments) as a ``command`` event."""
        self._event("command", f"{command} by {who or 'unknown'}", who=who, command=command,
                    **data)

    def finish(self, outcome: str, metrics: dict | None = None) -> str:
        """Unhook, write ``metrics.json`` (strict JSON; NaN as null; ``motion_t0_s`` added),
        close the recorder with ``outcome`` (completed, stopped, fault, crashed) and return
        the run id. Idempotent. Blocks for the final commit and fsync (about 0.1 s): use
        ``finish_async`` from the loop. Raises RecordingError for another outcome or samples
        that could not be committed."""
        if self._finished:
            return self.run_id
        self._unhook()
        return self._close(outcome, self._with_t0(metrics))

    async def finish_async(self, outcome: str, metrics: dict | None = None) -> str:
        """``finish`` with the blocking part in a worker thread; same arguments."""
        if self._finished:
            return self.run_id
        self._unhook()
        return await asyncio.to_thread(self._close, outcome, self._with_t0(metrics))

    def _with_t0(self, metrics: dict | None) -> dict | None:
        return None if metrics is None else {"motion_t0_s": self.rt.motion_t0, **metrics}

    def _close(self, outcome: str, metrics: dict | None) -> str:
        if self._finished:
            return self.run_id
        self._finished = True
        if metrics is not None:
            clean = json_clean(metrics)
            try:
                write_json_atomic(self.path / METRICS_FILE, clean)
            except OSError as err:  # a full disk: the recorder is closed all the same
                log.error("run %s: %s not written: %s", self.run_id, METRICS_FILE, err)
            self._event("note", "metrics", metrics=clean)
        if self._errors:
            self._event("recorder", f"{self._errors} samples could not be recorded")
        self.recorder.close(outcome)
        return self.run_id


def recorded_rate_hz(manifest: dict, metrics: dict) -> float:
    """The loop rate a run was recorded at: its manifest's, else its metrics'."""
    return float(manifest.get("loop_rate_hz") or metrics["loop"]["rate_hz"])


def json_clean(obj: Any) -> Any:
    """``obj`` as strict JSON data: numpy to Python, NaN/inf to None, unknown objects to str."""
    if isinstance(obj, dict):
        return {str(k): json_clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_clean(v) for v in obj]
    if hasattr(obj, "tolist"):
        return json_clean(obj.tolist())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if obj is None or isinstance(obj, (bool, int, str)):
        return obj
    value = getattr(obj, "value", None)   # enums
    return value if isinstance(value, str) else str(obj)





# -- reading a recorded run back into measurements ------------------------------------------
DOF_UNITS = {"surge": "mm", "sway": "mm", "heave": "mm", "roll": "deg", "pitch": "deg",
             "yaw": "deg"}
#: fidelity figures (bench.analysis.metrics.fidelity), steady window: (key, unit, what); unit "dof"
#: means the DOF's own (mm or deg), added to the measurement's name
_FIDELITY = (
    ("hs_cmd", "dof", "significant height 4 sigma of the command"),
    ("hs_meas", "dof", "significant height 4 sigma of the measured motion"),
    ("hs_error_pct", "", "measured vs commanded significant height, %"),
    ("tp_cmd_s", "", "peak period of the command's Welch PSD, s"),
    ("tp_meas_s", "", "peak period of the measured Welch PSD, s"),
    ("rms_error_pct", "", "rms of measured - commanded over sigma of commanded, %"),
    ("coherence", "", "mean magnitude-squared coherence over the commanded band"),
    ("gain", "", "mean transfer-function gain (H1) over the commanded band"),
    ("phase_deg", "", "mean transfer-function phase over the commanded band (negative: lag), deg"),
)
#: Measurement name (unit last) -> what it is. Campaign limits may name any of these.
MEASUREMENTS: dict[str, str] = {
    "lifting_end_deformation_mm": "half peak-to-peak of laser minus the deck's rigid motion of "
                                  "the lifting end, steady window (section 5.3)",
    "lifting_end_deformation_beat_mm": "the same fit's half peak-to-peak over its full beat "
                                       "period: independent of the run's length",
    "max_tensile_stress_mpa": "largest tension at any gauge during the motion, model scale",
    "max_compressive_stress_mpa": "largest compression (magnitude), model scale",
    "prototype_max_tensile_stress_mpa": "max_tensile_stress_mpa x C_E (Table 5)",
    "prototype_max_compressive_stress_mpa": "max_compressive_stress_mpa x C_E (Table 5)",
    "stress_utilisation_pct": "largest stress / allowable (strength / safety factor), %",
    **{f"{d}_amplitude_error_pct": f"{d}: measured vs commanded amplitude, %" for d in DOF_UNITS},
    **{f"{d}_phase_lag_deg": f"{d}: phase lag of measured behind commanded, deg"
       for d in DOF_UNITS},
    **{f"{d}_{name}{'_' + u if unit == 'dof' else ''}": f"{d}: {text}"
       for d, u in DOF_UNITS.items() for name, unit, text in _FIDELITY},
    "max_leg_rms_following_error_mm": "worst leg's rms following error in the steady window",
    "attitude_pitch_max_error_deg": "attitude sensor pitch vs commanded pitch, largest error",
    "loop_overruns_count": "control cycles that overran their period",
}


def arm_of(overrides: Mapping[str, Any] | None = None) -> tuple[Material, ArmGeometry]:
    """(material, lifting-end geometry) of config/arm.toml as the strain and deformation
    readings take them; ``overrides``: fields by TOML path (``{"loads.payload_kg": 10.0}``)
    replacing the file's, as a run's manifest records them (``arm_overrides``). Without
    overrides exactly ``load_material()`` and ``load_geometry()``. Raises ConfigError."""
    if not overrides:
        return load_material(), load_geometry()
    from seabench.controllers.arm_config import load_arm_params
    arm = load_arm_params(fields=overrides)
    return Material.of(arm), ArmGeometry(arm.lifting_end_m + arm.support_offset_m, *arm.tilt)


def measure_run(run_dir, planned, metrics: dict) -> dict[str, float | None]:
    """Every MEASUREMENTS entry that the run allows (None where it cannot be measured).

    ``planned``: the PlannedMotion played (or its ``as_dict()``); ``metrics``: ``play``'s
    result with ``motion_t0_s`` (loop time of the motion's t = 0). The deformation is read
    from the *recorded* laser signal with ``bench.store.strain.lifting_end_deformation_mm``, the
    fidelity figures from the recorded poses with ``bench.analysis.metrics.fidelity``; only the
    channels these need are read. Raises RecordingError if the run cannot be read."""
    from seabench.bench.store.dhdas import imported_stress_channels
    from seabench.bench.analysis.metrics import fidelity
    from seabench.bench.store.runread import RunReader
    from seabench.bench.store.strain import check_allowable, lifting_end_deformation_readings
    p = planned.as_dict() if hasattr(planned, "as_dict") else dict(planned)
    t0, dur, taper = float(metrics["motion_t0_s"]), float(p["duration_s"]), float(p["taper_s"])
    freqs = [f for f in p.get("freqs_hz") or [] if f]
    out: dict[str, float | None] = {k: None for k in MEASUREMENTS}
    pose = [f"{d}_{kind}_{u}" for kind in ("cmd", "meas") for d, u in DOF_UNITS.items()]
    with RunReader(run_dir) as run:
        # the arm the run was made with: config/arm.toml, with the fields the run's manifest
        # says its (simulated) arm took instead of the file's
        material, geom = arm_of(run.manifest.get("arm_overrides"))
        tilt = "pitch" if geom.tilt_index == 4 else "roll"
        rate_hz = recorded_rate_hz(run.manifest, metrics)
        wanted = pose + [c for c in run.channels if c.startswith("stress_")
                         or c in ("pose_t_s", "laser_mm", "laser_t_s")]
        a = read_channels(run, wanted)
    a.update(imported_stress_channels(run_dir, a["t_s"], material.e_pa, existing=list(a)))
    t = a["t_s"]
    if "laser_mm" in a:
        try:
            (out["lifting_end_deformation_mm"],
             out["lifting_end_deformation_beat_mm"]) = lifting_end_deformation_readings(
                a["laser_t_s"], a["laser_mm"], a["pose_t_s"], a["heave_meas_mm"],
                a[f"{tilt}_meas_deg"], settle_s=t0 + taper, end_s=t0 + dur - taper,
                period_s=1.0 / min(freqs) if freqs else None, geometry=geom,
                freqs_hz=sorted(set(freqs)) or None)
        except ValueError as err:
            log.warning("run %s: no deformation reading: %s", run_dir, err)
    stresses = [a[c][(t >= t0) & (t <= t0 + dur)] for c in a if c.startswith("stress_")]
    if stresses and any(s.size for s in stresses):
        chk = check_allowable(stresses, material)
        c_e = material.similitude.ratio("stress")
        out.update(max_tensile_stress_mpa=chk.max_tensile_stress_mpa,
                   max_compressive_stress_mpa=chk.max_compressive_stress_mpa,
                   prototype_max_tensile_stress_mpa=chk.max_tensile_stress_mpa * c_e,
                   prototype_max_compressive_stress_mpa=chk.max_compressive_stress_mpa * c_e,
                   stress_utilisation_pct=100.0 * chk.utilisation)
    fid = fidelity(t, np.column_stack([a[c] for c in pose[:6]]),
                   np.column_stack([a[c] for c in pose[6:]]), t0 + taper, t0 + dur - taper,
                   rate_hz)
    out.update(_fidelity(fid))
    out.update(_tracking(metrics))
    return json_clean(out)


def read_channels(run, channels: list[str], t_from: float = -math.inf,
                  t_to: float = math.inf) -> dict[str, np.ndarray]:
    """``t_s`` and ``channels`` of the rows of ``run`` (a RunReader) with t_from <= t_s <
    t_to, one float64 array each (NaN for NULL; views of ``read_block``'s block)."""
    t, block = read_block(run, channels, t_from, t_to)
    return {"t_s": t, **{c: block[:, i] for i, c in enumerate(channels)}}


def read_block(run, channels: list[str], t_from: float = -math.inf,
               t_to: float = math.inf, *, spare_rows: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(t_s, values) of the k rows of ``run`` with t_from <= t_s < t_to: values (k +
    spare_rows, len(channels)), NaN for NULL, both views of one array whose last
    ``spare_rows`` rows are left for the caller to fill (unset). Read row by row into that
    array, so a long run costs its numbers (8 bytes each), not a Python list of rows."""
    buf = np.empty((run.sample_count + spare_rows, len(channels) + 1))
    k = 0
    for row in run.iter_rows(channels):
        if k == len(buf) - spare_rows:   # rows committed since the count: not read
            break
        if t_from <= row[1] < t_to:
            buf[k] = [math.nan if v is None else v for v in row[1:]]
            k += 1
    return buf[:k + spare_rows, 0], buf[:k + spare_rows, 1:]


def _fidelity(fid: dict) -> dict[str, float | None]:
    """The fidelity figures as measurements (``heave_coherence``, ``pitch_hs_cmd_deg``, ...)."""
    out: dict[str, float | None] = {}
    for dof, m in fid.items():
        for key, unit, _ in _FIDELITY:
            name = f"{dof}_{key}" + (f"_{DOF_UNITS[dof]}" if unit == "dof" else "")
            out[name] = m.get(key)
    return out


def _tracking(metrics: dict) -> dict[str, float | None]:
    out: dict[str, float | None] = {}
    for dof, m in (metrics.get("dof") or {}).items():
        if m.get("amplitude_error_pct") is not None:
            out[f"{dof}_amplitude_error_pct"] = abs(float(m["amplitude_error_pct"]))
            out[f"{dof}_phase_lag_deg"] = m.get("phase_lag_deg")
    legs = [m.get("rms_following_error_mm") for m in (metrics.get("legs") or {}).values()]
    legs = [x for x in legs if x is not None]
    if legs:
        out["max_leg_rms_following_error_mm"] = max(legs)
    att = metrics.get("attitude") or {}
    if att.get("samples"):
        out["attitude_pitch_max_error_deg"] = att.get("pitch_max_abs_error_deg")
    if "loop" in metrics:
        out["loop_overruns_count"] = metrics["loop"].get("overruns")
    return out

__all__ = ["RunRecording", "arm_of", "channel_names", "controller_manifest", "json_clean",
           "METRICS_FILE", "MEASUREMENTS", "measure_run", "read_block", "read_channels"]
