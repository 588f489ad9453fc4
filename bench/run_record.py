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

Channels (``name_unit``; NaN until a device has answered):

* pose: ``{surge,sway,heave}_{cmd,meas}_mm``, ``{roll,pitch,yaw}_{cmd,meas}_deg``, and
  ``pose_t_s`` (loop time the legs were sampled: the pose's own instant);
* each leg ``L``: ``L_position_mm``, ``L_target_mm``, ``L_speed_cmd_mm_s``, ``L_speed_mm_s``,
  ``L_load_pct``, ``L_following_error_mm`` (target − position, the loop's),
  ``L_drive_following_error_mm`` (as the drive reports it);
* attitude: ``attitude_{roll,pitch,yaw}_deg``, ``attitude_acc_{x,y,z}_g``, ``attitude_t_s``;
* laser: ``laser_mm`` (the distance reported), ``laser_t_s`` (when it was read);
* strain, per logger channel ``c``: ``strain_c_ue``, ``stress_c_mpa`` (E·ε, E of
  config/arm.toml), and ``strain_t_s``;
* load cylinder, when the bench has one (``rt.load_feedback``, an AsdB2Feedback, and the
  program's target ``rt.load_program(t)``): ``load_position_mm``, ``load_target_mm``,
  ``load_speed_mm_s``, ``load_load_pct``.
"""
from __future__ import annotations

import asyncio
import logging
import math
import re
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .recording import Recorder, RecordingError, write_json_atomic
from .strain import load_material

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


def channel_names(rt) -> list[str]:
    """Every channel a recording of ``rt`` has, in row order."""
    ch = [f"{d}_{kind}_{u}" for kind in ("cmd", "meas") for d, u, _ in _POSE] + ["pose_t_s"]
    ch += [f"{_ident(leg)}_{q}" for leg in rt.leg_names for q in _LEG]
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


def controller_manifest(name: str) -> dict:
    """Controller name, its parameters and (fuzzy) the rule tables' TOML text."""
    from controllers.leg_control import DEFAULT_PARAMS
    out: dict[str, Any] = {"name": name, "params": dict(DEFAULT_PARAMS.get(name, {}))}
    if name == "fuzzy":
        out["fuzzy_rules_toml"] = resources.files("controllers").joinpath(
            "fuzzy_rules.toml").read_text(encoding="utf-8")
    return out


class RunRecording:
    """One recorded run of a planned motion on a live runtime (see the module docstring)."""

    def __init__(self, rt, recorder: Recorder, channels: list[str]):
        self.rt, self.recorder, self.channels = rt, recorder, channels
        self.run_id: str = recorder.run_id
        self.path: Path = recorder.path
        self._strains = strain_channel_names(rt)
        self._e_pa = load_material().e_pa
        self._row = np.full(len(channels), np.nan)
        self._t_stats = -math.inf
        self._last_t = self._last_t_now = -math.inf
        self._errors = 0
        self._finished = False

    @classmethod
    def start(cls, rt, planned, *, directory: str, operator: str, config_text: str = "",
              campaign: str | None = None, step: str | None = None,
              extra: dict | None = None) -> "RunRecording":
        """Open ``directory/<run_id>`` and hook into ``rt``. ``planned``: the PlannedMotion to
        be played; ``config_text``: the bench TOML (default: read from ``rt.config.source``);
        ``extra``: more manifest entries (JSON). Blocks for the directory, SQLite, fsync and
        ``git rev-parse`` (about 0.1 s): call it while parked, or use ``start_async`` from the
        loop. Raises RecordingError."""
        self = cls._open(rt, planned, directory=directory, operator=operator,
                         config_text=config_text, campaign=campaign, step=step, extra=extra)
        self._hook()
        return self

    @classmethod
    async def start_async(cls, rt, planned, **kwargs) -> "RunRecording":
        """``start`` with the blocking part in a worker thread, so the control loop running
        on this event loop never stalls; same arguments. Raises RecordingError."""
        self = await asyncio.to_thread(cls._open, rt, planned, **kwargs)
        self._hook()
        return self

    @classmethod
    def _open(cls, rt, planned, *, directory: str, operator: str, config_text: str = "",
              campaign: str | None = None, step: str | None = None,
              extra: dict | None = None) -> "RunRecording":
        cfg = rt.config
        text = _config_text(cfg, config_text)
        motion = planned.as_dict()
        manifest: dict[str, Any] = {
            "config_text": text, "config_file": cfg.source or None,
            "config_file_sha256": cfg.sha256 or None, "bench": cfg.name,
            "controller": controller_manifest(rt.controller_name),
            "sea_state": {"name": motion["description"], **motion}, "seed": planned.seed,
            "operator": operator, "campaign": campaign, "step": step,
            "loop_rate_hz": rt.rate_hz, "simulated": bool(getattr(rt, "simbench", None)),
            **(extra or {})}
        channels = channel_names(rt)
        rec = Recorder.open(directory, channels=channels, manifest=manifest,
                            flush_s=cfg.recording.flush_s)
        self = cls(rt, rec, channels)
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
        if t_s <= self._last_t:
            return
        try:
            self._last_t_now = t_s
            self._fill(rt)
            self.recorder.record(t_s, self._row)
            self._last_t = t_s
            if t_s - self._t_stats >= STATS_EVERY_S:
                self._t_stats = t_s
                self.recorder.event(t_s, "loop_stats", "loop statistics", **rt.stats.summary())
        except (RecordingError, TypeError, ValueError) as err:  # never break the loop
            self._errors += 1
            if self._errors == 1:
                log.error("run %s: sample not recorded: %s", self.run_id, err)

    def _fill(self, rt) -> None:
        row, k = self._row, 0
        for pose in (rt.pose_cmd, rt.pose_meas):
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
        k = self._fill_sensors(rt, row, k)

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
        try:
            return asyncio.get_running_loop().time()
        except RuntimeError:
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
            write_json_atomic(self.path / METRICS_FILE, clean)
            self._event("note", "metrics", metrics=clean)
        if self._errors:
            self._event("recorder", f"{self._errors} samples could not be recorded")
        self.recorder.close(outcome)
        return self.run_id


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
#: Measurement name (unit last) -> what it is. Campaign limits may name any of these.
MEASUREMENTS: dict[str, str] = {
    "lifting_end_deformation_mm": "half peak-to-peak of laser minus the deck's rigid motion of "
                                  "the lifting end, steady window (section 5.3)",
    "max_tensile_stress_mpa": "largest tension at any gauge during the motion, model scale",
    "max_compressive_stress_mpa": "largest compression (magnitude), model scale",
    "prototype_max_tensile_stress_mpa": "max_tensile_stress_mpa x C_E (Table 5)",
    "prototype_max_compressive_stress_mpa": "max_compressive_stress_mpa x C_E (Table 5)",
    "stress_utilisation_pct": "largest stress / allowable (strength / safety factor), %",
    **{f"{d}_amplitude_error_pct": f"{d}: measured vs commanded amplitude, %" for d in DOF_UNITS},
    **{f"{d}_phase_lag_deg": f"{d}: phase lag of measured behind commanded, deg"
       for d in DOF_UNITS},
    "max_leg_rms_following_error_mm": "worst leg's rms following error in the steady window",
    "attitude_pitch_max_error_deg": "attitude sensor pitch vs commanded pitch, largest error",
    "loop_overruns_count": "control cycles that overran their period",
}


def measure_run(run_dir, planned, metrics: dict) -> dict[str, float | None]:
    """Every MEASUREMENTS entry that the run allows (None where it cannot be measured).

    ``planned``: the PlannedMotion played (or its ``as_dict()``); ``metrics``: ``play``'s
    result with ``motion_t0_s`` (loop time of the motion's t = 0). The deformation is read
    from the *recorded* laser signal with ``bench.strain.lifting_end_deformation_mm``.
    Raises RecordingError if the run cannot be read."""
    from .runread import RunReader
    from .strain import check_allowable, lifting_end_deformation_mm, load_geometry
    p = planned.as_dict() if hasattr(planned, "as_dict") else dict(planned)
    t0, dur, taper = float(metrics["motion_t0_s"]), float(p["duration_s"]), float(p["taper_s"])
    freqs = [f for f in p.get("freqs_hz") or [] if f]
    out: dict[str, float | None] = {k: None for k in MEASUREMENTS}
    geom = load_geometry()
    tilt = "pitch" if geom.tilt_index == 4 else "roll"
    material = load_material()
    with RunReader(run_dir) as run:
        a = run.arrays()
    t = a["t_s"]
    if "laser_mm" in a:
        try:
            out["lifting_end_deformation_mm"] = lifting_end_deformation_mm(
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
    out.update(_tracking(metrics))
    return json_clean(out)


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

__all__ = ["RunRecording", "channel_names", "controller_manifest", "json_clean", "METRICS_FILE",
           "MEASUREMENTS", "measure_run"]
