"""Test campaigns: steps with declared measurements and limits, dry-run, run, resumed.

A campaign TOML (see ``campaigns/table7.toml`` and the README)::

    name = "table7"
    [limits]                                     # apply to every step (a step may override)
    max_tensile_stress_mpa = { max = 50.53 }
    [[steps]]
    name = "rough"
    preset = "rough"                             # or regular / irregular / profile (MotionSpec)
    duration_s = 120.0                           # or cycles; taper_s, prototype, c_l
    repeats = 1
    [steps.limits]
    lifting_end_deformation_mm = { min = 3.32, max = 4.98, informational = true }
    [steps.load_cylinder]                        # recorded, not applied (see LoadProgram)
    stages = [{ name = "start", from_s = 0, to_s = 2, speed_mm_s = 0.0 }, ...]

The campaign is a plan: ``plan_campaign`` is a generator of ``PlannedStep`` that touches no
hardware, so ``bench check`` dry-runs it (pre-flight of every step, estimated duration) and
``run_campaign`` refuses the whole campaign before anything moves if a step is outside the
envelope. Each step is recorded (``RunRecording``) and judged: PASS (every non-informational
limit met), FAIL (the response is out of limits), ERROR (the bench broke: fault, device or
recording error, or a measurement could not be made). The campaign state file
(``<runs>/campaigns/<name>/state.json``) keeps finished steps; a re-run skips PASS/FAIL steps
and re-runs from the first unfinished one (an ERROR step counts as unfinished).
"""
from __future__ import annotations

import argparse
import asyncio
import hashlib
import json
import logging
import re
import sys
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any, Callable, Iterator

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from seabench.controllers import kinematics as kin
from seabench.controllers.preflight import Bandwidth, Envelope, PreflightError, check as preflight_check
from seabench.controllers.seastate import MotionError, read_profile_text
from seabench.drivers.errors import ConfigError, DeviceError, SeabenchError

from seabench.bench.config import LimitsConfig, _line_of, read_toml
from seabench.bench.loop.motionspec import MotionSpec, PlannedMotion, plan_motion
from seabench.bench.store.recording import RecordingError, write_json_atomic
from seabench.bench.store.run_record import MEASUREMENTS, RunRecording, json_clean, measure_run
from seabench.bench.loop.runtime import Runtime

log = logging.getLogger(__name__)
OUTCOMES = ("PASS", "FAIL", "ERROR")
PARK_ESTIMATE_S = 10.0   # enable and park between steps, typical


class CampaignRefused(SeabenchError):
    """A step is outside the envelope (or cannot be planned): nothing was moved."""


class Limit(BaseModel):
    """Acceptance limits of one measurement, in its own unit: ``min <= value <= max``."""
    model_config = ConfigDict(extra="forbid")
    min: float | None = None
    max: float | None = None
    informational: bool = False

    @model_validator(mode="after")
    def _some(self) -> "Limit":
        if self.min is None and self.max is None:
            raise ValueError("give min, max or both")
        if self.min is not None and self.max is not None and self.min > self.max:
            raise ValueError(f"min {self.min} is above max {self.max}")
        return self

    def judge(self, value: float | None) -> str:
        """PASS / FAIL for a value; ERROR when there is no value to judge."""
        if value is None:
            return "ERROR"
        ok = (self.min is None or value >= self.min) and (self.max is None or value <= self.max)
        return "PASS" if ok else "FAIL"

    def text(self) -> str:
        lo = "" if self.min is None else f"{self.min:g} <= "
        hi = "" if self.max is None else f" <= {self.max:g}"
        return f"{lo}x{hi}" + (" (info)" if self.informational else "")


def _check_names(limits: dict[str, Limit]) -> dict[str, Limit]:
    for name in limits:
        if name not in MEASUREMENTS:
            raise ValueError(f"unknown measurement {name!r} (known: {', '.join(MEASUREMENTS)})")
    return limits


LOAD_SPEED_MAX_MM_S = Runtime.LOAD_SPEED_MAX_MM_S  # what the load loop clamps to


class Stage(BaseModel):
    """One stage of a load-cylinder program: its speed ramps linearly from the previous
    stage's end speed (0 after a gap) to ``speed_mm_s`` between ``from_s`` and ``to_s``
    (seconds from the motion's start; positive extends)."""
    model_config = ConfigDict(extra="forbid")
    name: str
    from_s: float = Field(ge=0)
    to_s: float = Field(gt=0)
    speed_mm_s: float = Field(0.0, ge=-LOAD_SPEED_MAX_MM_S, le=LOAD_SPEED_MAX_MM_S)


class LoadProgram(BaseModel):
    """A load-cylinder program, e.g. the paper's lifting stages (start 0–2 s, constant 2–8 s,
    braking 8–10 s). Played as a position program (``Runtime.load_program``) from where the
    cylinder stands when the motion starts; recorded in the manifest either way."""
    model_config = ConfigDict(extra="forbid")
    stages: list[Stage] = Field(min_length=1)

    def displacement_mm(self, t_s: float) -> float:
        """Cylinder travel (mm) ``t_s`` after the motion's start: the integral of the speed."""
        x, v_prev, t_prev = 0.0, 0.0, 0.0
        for st in self.stages:
            v0 = v_prev if abs(st.from_s - t_prev) < 1e-9 else 0.0
            if t_s <= st.from_s:
                break
            tau, span = min(t_s, st.to_s) - st.from_s, st.to_s - st.from_s
            x += v0 * tau + 0.5 * (st.speed_mm_s - v0) / span * tau * tau
            v_prev, t_prev = st.speed_mm_s, st.to_s
        return x

    @model_validator(mode="after")
    def _ordered(self) -> "LoadProgram":
        t = 0.0
        for s in self.stages:
            if s.from_s < t - 1e-9 or s.to_s <= s.from_s:
                raise ValueError(f"stage {s.name!r}: stages must be in order and not overlap")
            t = s.to_s
        return self


class Step(MotionSpec):
    """One step: a motion (MotionSpec fields), repeats, limits, optional load program.

    A step's ``profile`` is a CSV file the operator installed next to the campaign: a path
    relative to the campaign file's folder (not absolute, no ``..``), read by the campaign
    machinery and handed to the planner as text."""
    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
    profile: str | None = Field(None, min_length=1, max_length=200,
                                description="CSV file relative to the campaign file's folder")
    repeats: int = Field(1, ge=1, le=100)
    limits: dict[str, Limit] = Field(default_factory=dict)
    load_cylinder: LoadProgram | None = None

    @model_validator(mode="after")
    def _names(self) -> "Step":
        _check_names(self.limits)
        if self.profile is not None:
            rel = PurePosixPath(self.profile.replace("\\", "/"))
            if rel.is_absolute() or ":" in self.profile:
                raise ValueError("profile: a CSV file relative to the campaign file's folder, "
                                 "not an absolute path")
        return self

    def motion_spec(self, folder: Path = Path("."), limits: LimitsConfig | None = None
                    ) -> MotionSpec:
        """The step's motion; a profile is read from ``folder`` (the campaign file's), within
        ``limits.max_profile_bytes``. Raises MotionError for an unreadable profile."""
        keys = MotionSpec.model_fields.keys()
        data = {k: getattr(self, k) for k in keys}
        if self.profile is not None:
            max_bytes = (limits or LimitsConfig()).max_profile_bytes
            data["profile"], data["profile_csv"] = None, read_profile_text(
                folder / self.profile, max_bytes)
        return MotionSpec.model_validate(data)


class Campaign(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
    description: str = ""
    limits: dict[str, Limit] = Field(default_factory=dict)
    steps: list[Step] = Field(min_length=1)
    source: str = Field("", exclude=True)
    sha256: str = Field("", exclude=True)

    @model_validator(mode="after")
    def _unique(self) -> "Campaign":
        _check_names(self.limits)
        names = [s.name for s in self.steps]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ValueError(f"step names must be unique (repeated: {', '.join(sorted(dup))})")
        return self

    def limits_of(self, step: Step) -> dict[str, Limit]:
        return {**self.limits, **step.limits}


def parse_campaign(text: str, source: str = "<string>") -> Campaign:
    """Validate campaign TOML text; raises ConfigError naming file, line and field."""
    data = read_toml(text, source)
    try:
        camp = Campaign.model_validate(data)
    except ValidationError as err:
        first = err.errors()[0]
        loc = tuple(first["loc"])
        unknown = re.search(r"unknown measurement '([^']+)'", first["msg"])
        if unknown:   # raised by a model validator: point at the offending key
            loc = loc + ("limits", unknown.group(1))
        field = ".".join(f"[{p}]" if isinstance(p, int) else str(p) for p in loc).replace(".[", "[")
        more = f" (and {err.error_count() - 1} more problem(s))" if err.error_count() > 1 else ""
        msg = first["msg"]
        if "input" in first and not isinstance(first["input"], (dict, list)):
            msg += f" (got {first['input']!r})"
        raise ConfigError(msg + more, file=source, field=field, line=_line_of(text, loc)) from None
    camp.source, camp.sha256 = source, hashlib.sha256(text.encode()).hexdigest()
    return camp


def load_campaign(path) -> Campaign:
    """Read and validate a campaign file; raises ConfigError naming file, line and field."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(f"cannot read: {err.strerror}", file=str(path)) from None
    return parse_campaign(text, str(path))


def list_campaigns(directory="campaigns") -> list[str]:
    """Campaign files (``*.toml``) in ``directory``, sorted; [] if it does not exist."""
    d = Path(directory)
    return sorted(str(p) for p in d.glob("*.toml")) if d.is_dir() else []


# -- the plan --------------------------------------------------------------------------------
@dataclass
class PlannedStep:
    key: str                      # step name, with "#k" for repeat k > 1
    step: Step
    planned: PlannedMotion | None
    accepted: bool
    message: str
    limits: dict[str, Limit]


def plan_campaign(campaign: Campaign, cfg) -> Iterator[PlannedStep]:
    """Yield every step (repeats expanded), planned and pre-flighted within ``cfg.limits``;
    touches no hardware. Step profiles are read from the campaign file's folder."""
    geom = kin.PlatformGeometry.from_config(cfg.platform)
    env = Envelope.from_config(cfg.platform)
    folder = Path(campaign.source).parent if campaign.source else Path(".")
    for step in campaign.steps:
        try:
            planned = plan_motion(step.motion_spec(folder, cfg.limits),
                                  default_taper_s=cfg.loop.taper_s, limits=cfg.limits,
                                  profile_source=step.profile or "")
            rep = preflight_check(planned.motion, geom, env, rate_hz=100.0,
                                  duration_s=planned.duration_s,
                                  memory_mb=cfg.limits.preflight_memory_mb,
                                  bandwidth=Bandwidth.from_config(cfg.loop))
            ok, msg = rep.accepted, rep.message
        except (ConfigError, MotionError) as err:
            planned, ok, msg = None, False, f"cannot plan: {err}"
        for k in range(1, step.repeats + 1):
            key = step.name if k == 1 else f"{step.name}#{k}"
            yield PlannedStep(key, step, planned, ok, msg, campaign.limits_of(step))


def estimated_duration_s(plan: list[PlannedStep]) -> float:
    """Motion time plus enabling and parking, s."""
    return sum((p.planned.duration_s if p.planned else 0.0) + PARK_ESTIMATE_S for p in plan)


def refuse_if_outside(plan: list[PlannedStep]) -> None:
    bad = [p for p in plan if not p.accepted]
    if bad:
        raise CampaignRefused("; ".join(f"step {p.key}: {p.message}" for p in bad)
                              + "; nothing was moved")


# -- state file ------------------------------------------------------------------------------
def campaign_dir(runs_dir, name: str) -> Path:
    return Path(runs_dir) / "campaigns" / name


def load_state(runs_dir, campaign: Campaign) -> dict:
    """The campaign's state, or a fresh one (also when the campaign file changed)."""
    path = campaign_dir(runs_dir, campaign.name) / "state.json"
    fresh = {"campaign": campaign.name, "sha256": campaign.sha256, "source": campaign.source,
             "steps": {}}
    try:
        state = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return fresh
    if state.get("sha256") != campaign.sha256:
        log.warning("campaign %s changed since its last run: starting over", campaign.name)
        return fresh
    return state


def save_state(runs_dir, state: dict) -> None:
    d = campaign_dir(runs_dir, state["campaign"])
    d.mkdir(parents=True, exist_ok=True)
    write_json_atomic(d / "state.json", json_clean(state))


# -- running ---------------------------------------------------------------------------------
Progress = Callable[[dict], None]


async def run_campaign(rt, campaign, *, runs_dir: str, operator: str, resume: bool = True,
                       progress=None) -> dict:
    """Run every step on ``rt`` (a live Runtime), recording each. Returns
    ``{"campaign", "steps": [{"name", "outcome", "run_id", "measurements", "limits",
    "skipped", "error"}...]}``. Raises CampaignRefused before anything moves if a step is
    outside the envelope; an interruption (cancel, KeyboardInterrupt) closes the step's run
    as ``stopped`` and leaves the state file so that a re-run resumes."""
    # every step's pre-flight (100 Hz samples of the whole step: seconds for an hour-long
    # one) off the loop's thread: the loop keeps holding the platform meanwhile
    plan = await asyncio.to_thread(lambda: list(plan_campaign(campaign, rt.config)))
    refuse_if_outside(plan)
    state = load_state(runs_dir, campaign) if resume else {
        "campaign": campaign.name, "sha256": campaign.sha256, "source": campaign.source,
        "steps": {}}
    say = progress or (lambda ev: None)
    results = []
    for i, p in enumerate(plan):
        done = state["steps"].get(p.key)
        if resume and done and done.get("outcome") in ("PASS", "FAIL"):
            say({"event": "skipped", "index": i, "count": len(plan), "step": p.key,
                 "outcome": done["outcome"], "run_id": done.get("run_id")})
            results.append({**done, "name": p.key, "skipped": True})
            continue
        say({"event": "started", "index": i, "count": len(plan), "step": p.key,
             "duration_s": p.planned.duration_s})
        res = await _run_step(rt, campaign, p, runs_dir, operator)
        state["steps"][p.key] = res
        save_state(runs_dir, state)
        say({"event": "finished", "index": i, "count": len(plan), "step": p.key,
             "outcome": res["outcome"], "run_id": res["run_id"]})
        results.append({**res, "name": p.key, "skipped": False})
    return {"campaign": campaign.name, "source": campaign.source, "steps": results}


async def _run_step(rt, campaign, p: PlannedStep, runs_dir, operator) -> dict:
    from seabench.bench.loop.safety import CommandRefused, State
    from seabench.bench.loop.session import SessionError, enable_and_park, play
    out: dict[str, Any] = {"name": p.key, "outcome": "ERROR", "run_id": None,
                           "measurements": {}, "limits": {}, "error": None}
    program = p.step.load_cylinder
    has_load = rt.devices.role("load") is not None
    extra = {"load_cylinder": {"program": program.model_dump(), "applied": has_load}
             if program else None, "campaign_file": campaign.source}
    rec = None
    try:
        if rt.safety.state is State.FAULT:
            out["reset"] = await rt.reset("campaign")  # which drive alarms cleared, which not
        await enable_and_park(rt, who="campaign")
        rec = await RunRecording.start_async(rt, p.planned, directory=runs_dir,
                                             operator=operator, campaign=campaign.name,
                                             step=p.key, extra=extra)
        out["run_id"] = rec.run_id
        if program:
            rec.command(operator, "load_program", applied=has_load, **program.model_dump())
        rec.command(operator, "start", step=p.key)
        if program and has_load:
            _apply_load_program(rt, program)
        metrics = await play(rt, p.planned, who="campaign")
        metrics["motion_t0_s"] = rt.motion_t0
        faulted = metrics["state"] != "parked"
        await rec.finish_async("fault" if faulted else "completed", metrics)
        if faulted:
            out["error"] = f"bench {metrics['state']}: {metrics.get('fault')}"
            return out
        out["measurements"] = measure_run(Path(runs_dir) / rec.run_id, p.planned, metrics)
        out["outcome"], out["limits"] = judge(out["measurements"], p.limits)
    except (asyncio.CancelledError, KeyboardInterrupt):
        if rec is not None:
            rec.finish("stopped")
        raise
    except (SessionError, DeviceError, PreflightError, CommandRefused, RecordingError,
            ValueError) as err:
        out["error"] = f"{type(err).__name__}: {err}"
        if rec is not None:
            await rec.finish_async("fault")
    finally:
        if program:
            rt.load_program = None
    return out


def _apply_load_program(rt, program: LoadProgram) -> None:
    """Hand the runtime a position program that starts with the motion (the runtime calls
    it with loop time; until ``start`` sets ``motion_t0`` it holds the current position)."""
    fb = getattr(rt, "load_feedback", None)
    p0 = float(fb.position_mm) if fb is not None and fb.position_mm is not None else None
    armed_t0 = rt.motion_t0   # the previous motion's start: not ours yet

    def position_mm(t_s: float) -> float:
        if p0 is None:
            raise RuntimeError("no load-cylinder feedback")
        if rt.motion_t0 == armed_t0:
            return p0
        return p0 + program.displacement_mm(max(0.0, t_s - rt.motion_t0))
    rt.load_program = position_mm if p0 is not None else None


def judge(measurements: dict, limits: dict[str, Limit]) -> tuple[str, dict]:
    """(outcome, per-limit verdicts): FAIL if a non-informational limit is not met, ERROR if
    a limited measurement is missing (nothing to judge), else PASS."""
    verdicts = {}
    for name, lim in limits.items():
        value = measurements.get(name)
        verdicts[name] = {"value": value, "min": lim.min, "max": lim.max,
                          "informational": lim.informational, "verdict": lim.judge(value)}
    hard = [v["verdict"] for v in verdicts.values() if not v["informational"]]
    outcome = "ERROR" if "ERROR" in hard else "FAIL" if "FAIL" in hard else "PASS"
    return outcome, verdicts


# -- judging again (after a DHDAS import) ------------------------------------------------------
def rejudge_step(runs_dir, step: dict) -> dict:
    """``step`` (a state-file entry) re-measured from its run's recording and judged again
    against the limits it was judged on, e.g. after ``bench runs import`` brought the
    DH5902N's strain: an ERROR for a missing stress becomes PASS or FAIL. Raises
    RecordingError (naming the run) when the step has no recorded motion to measure: no run,
    a run that faulted or was stopped, or no limits."""
    from seabench.bench.store.run_record import METRICS_FILE
    from seabench.bench.store.runread import RunReader
    rid = step.get("run_id")
    if not rid or not step.get("limits"):
        raise RecordingError(f"step {step.get('name')}: nothing to judge again "
                             f"({step.get('error') or 'no run or no limits'})")
    run_dir = Path(runs_dir) / rid
    with RunReader(run_dir) as run:
        manifest = run.manifest
    if manifest.get("outcome") != "completed":
        raise RecordingError(f"run {rid}: outcome {manifest.get('outcome')}, not completed: "
                             "its step stays ERROR")
    try:
        metrics = json.loads((run_dir / METRICS_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise RecordingError(f"run {rid}: cannot read {METRICS_FILE}: {err}") from err
    limits = {k: Limit(min=v["min"], max=v["max"], informational=v["informational"])
              for k, v in step["limits"].items()}
    measurements = measure_run(run_dir, manifest["sea_state"], metrics)
    outcome, verdicts = judge(measurements, limits)
    return {**step, "outcome": outcome, "measurements": measurements, "limits": verdicts,
            "error": None, "previous_outcome": step.get("outcome")}


def judge_target(runs_dir, target: str) -> tuple[str, list[dict]]:
    """Judge again every step of campaign ``target`` (its state file), or the campaign step
    recorded by run ``target`` (id, prefix, ``latest`` or path); the state file is updated.
    Returns (campaign name, [{"step", "run_id", "before", "after", "error"}]). Raises
    RecordingError for an unknown target or a run outside any campaign."""
    from seabench.bench.store.runread import RunReader
    from seabench.bench.store.runread import resolve_run
    runs_dir = Path(runs_dir)
    name, keys = target, None
    if not (campaign_dir(runs_dir, target) / "state.json").is_file():
        with RunReader(resolve_run(target, runs_dir)) as run:
            name, key = run.manifest.get("campaign"), run.manifest.get("step")
        if not name:
            raise RecordingError(f"run {target} is not a campaign step: nothing to judge")
        keys = [str(key)]
    path = campaign_dir(runs_dir, name) / "state.json"
    try:
        state = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise RecordingError(f"campaign {name}: cannot read {path}: {err}") from err
    report = []
    for key in keys or list(state["steps"]):
        step = state["steps"][key]
        row = {"step": key, "run_id": step.get("run_id"), "before": step["outcome"],
               "after": step["outcome"], "error": None}
        try:
            state["steps"][key] = rejudge_step(runs_dir, {**step, "name": key})
            row["after"] = state["steps"][key]["outcome"]
        except RecordingError as err:
            row["error"] = str(err)
        report.append(row)
    save_state(runs_dir, state)
    return name, report


def main_judge(argv: list[str]) -> int:
    """``bench runs judge RUN|CAMPAIGN [--dir RUNS] [--json]``: exit 0 when every judged step
    passes, 1 when one fails, 4 when one is still ERROR (as ``bench run``), 2 for an unknown
    target."""
    from seabench.bench.store.runread import default_runs_dir
    ap = argparse.ArgumentParser(prog="bench runs judge",
                                 description="judge campaign steps again from their recordings "
                                             "(after `bench runs import`)")
    ap.add_argument("target", help="campaign name, or a run id / prefix / 'latest' / path")
    ap.add_argument("--dir", help="runs directory (default: the bench's [recording] directory)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    args.dir = args.dir or default_runs_dir()
    try:
        name, rows = judge_target(args.dir, args.target)
    except RecordingError as err:
        print(f"bench runs judge: {err}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({"campaign": name, "steps": rows}))
    else:
        for r in rows:
            why = f"  ({r['error']})" if r["error"] else ""
            print(f"{name} {r['step']}: {r['before']} -> {r['after']}{why}")
    got = {r["after"] for r in rows}
    return 4 if "ERROR" in got else 1 if "FAIL" in got else 0


def campaign_outcome(steps: list[dict]) -> str:
    """ERROR if any step errored, else FAIL if any failed, else PASS."""
    got = {s["outcome"] for s in steps}
    return "ERROR" if "ERROR" in got else "FAIL" if "FAIL" in got else "PASS"


# -- command line ----------------------------------------------------------------------------
def cli_parser(prog: str, run: bool) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=prog)
    ap.add_argument("campaign", help="campaign TOML, e.g. campaigns/table7.toml")
    ap.add_argument("--config", help="bench TOML (default: config/bench.sim.toml)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    if run:
        ap.add_argument("--sim", action="store_true", help="on the simulated bench")
        ap.add_argument("--fast", action="store_true", help="virtual time (simulated bench)")
        ap.add_argument("--runs-dir", help="where runs go (default: [recording] directory)")
        ap.add_argument("--operator", help="default: the configuration's operator")
        ap.add_argument("--controller", choices=("fuzzy", "pid"))
        ap.add_argument("--no-resume", action="store_true", help="start over")
        ap.add_argument("--no-report", action="store_true", help="skip the HTML report")
    return ap


def main_check_campaign(argv) -> int:
    """``bench check CAMPAIGN``: pre-flight every step, print the estimated duration; exit 0
    when every step is inside the envelope, 3 otherwise (nothing moves either way)."""
    from seabench.bench.config import load_config
    args = cli_parser("bench check", run=False).parse_args(argv)
    cfg = load_config(args.config)
    camp = load_campaign(args.campaign)
    plan = list(plan_campaign(camp, cfg))
    total = estimated_duration_s(plan)
    if args.json:
        print(json.dumps({"campaign": camp.name, "accepted": all(p.accepted for p in plan),
                          "estimated_duration_s": total,
                          "steps": [{"name": p.key, "accepted": p.accepted,
                                     "message": p.message,
                                     "duration_s": p.planned.duration_s if p.planned else None,
                                     "limits": {k: v.text() for k, v in p.limits.items()}}
                                    for p in plan]}))
    else:
        for p in plan:
            dur = f"{p.planned.duration_s:7.1f} s" if p.planned else "      ? s"
            mark = "ok     " if p.accepted else "REFUSED"
            print(f"{mark} {p.key:<16} {dur}  {p.message}")
        print(f"campaign {camp.name}: {len(plan)} step(s), estimated {total / 60:.1f} min")
    return 0 if all(p.accepted for p in plan) else 3


__all__ = ["Campaign", "Step", "Limit", "LoadProgram", "PlannedStep", "CampaignRefused",
           "load_campaign", "parse_campaign", "list_campaigns", "plan_campaign",
           "run_campaign", "judge", "campaign_outcome", "main_check_campaign", "cli_parser",
           "OUTCOMES", "MEASUREMENTS"]
