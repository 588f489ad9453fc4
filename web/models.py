"""Request and response bodies of the dashboard's JSON API (they make ``/openapi.json``)."""
from __future__ import annotations

import math
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, model_validator

from seabench.bench.engine.protocol import MotionSpec


def finite_or_text(value: Any) -> Any:
    """``value`` with NaN and ±Infinity (which Python's json reads) spelled as text: the field
    still refuses them (422, "should be a finite number"), and the error, which quotes its
    input, stays JSON that can be sent (a bare NaN there made FastAPI answer 500)."""
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, dict):
        return {k: finite_or_text(v) for k, v in value.items()}
    if isinstance(value, list):
        return [finite_or_text(v) for v in value]
    return value


class StartRequest(BaseModel):
    """What to play: a motion spec at the top level (``{"preset": "moderate"}``), or under
    ``motion``, or a campaign by name (``{"campaign": "table7"}``). A top-level spec is moved
    under ``motion`` before validation, so ``MotionSpec`` alone says what a motion may be."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"preset": "moderate", "duration_s": 60},
        {"motion": {"regular": {"heave_mm": 18, "heave_period_s": 6}, "duration_s": 30}},
        {"motion": {"irregular": {"hs_m": 2.0, "tp_s": 8.0, "gamma": 3.3, "seed": 1},
                    "prototype": True}},
        {"profile_csv": "t_s,surge_mm,sway_mm,heave_mm,roll_deg,pitch_deg,yaw_deg\n"
                        "0,0,0,0,0,0,0\n10,0,0,5,0,0,0\n", "taper_s": 2},
        {"campaign": "table7"}]})

    motion: MotionSpec | None = None
    campaign: str | None = Field(None, pattern=r"^[A-Za-z0-9][A-Za-z0-9_-]{0,99}$",
                                 description="a campaign NAME in the campaigns folder, not a path")

    @model_validator(mode="before")
    @classmethod
    def _top_level_spec(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        data = finite_or_text(data)
        top = {k: v for k, v in data.items() if k in MotionSpec.model_fields}
        if not top:
            return data
        if "motion" in data or "campaign" in data:
            raise ValueError("give exactly one of: motion, campaign, or a motion spec at the top "
                             f"level (got {', '.join(k for k in ('motion', 'campaign') if k in data)}"
                             ", a top-level motion spec)")
        rest = {k: v for k, v in data.items() if k not in top}
        return {**rest, "motion": top}

    @model_validator(mode="after")
    def _one_kind(self) -> "StartRequest":
        given = [k for k in ("motion", "campaign") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError("give exactly one of: motion, campaign, or a motion spec at the top "
                             f"level (got {', '.join(given) or 'none'})")
        return self


class PreflightRequest(BaseModel):
    """A motion to pre-flight: a motion spec at the top level or under ``motion`` (campaigns
    are checked with ``bench check CAMPAIGN``)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"preset": "moderate", "duration_s": 60},
        {"motion": {"regular": {"heave_mm": 18, "heave_period_s": 6}, "duration_s": 30}}]})

    motion: MotionSpec

    @model_validator(mode="before")
    @classmethod
    def _top_level_spec(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        data = finite_or_text(data)  # before any error: the error quotes its input
        if "campaign" in data:
            raise ValueError("pre-flight a campaign with `bench check CAMPAIGN`")
        top = {k: v for k, v in data.items() if k in MotionSpec.model_fields}
        if not top:
            return data
        if "motion" in data:
            raise ValueError("give the motion spec either at the top level or under motion, "
                             "not both")
        return {**{k: v for k, v in data.items() if k not in top}, "motion": top}


class CommandResult(BaseModel):
    """The state after a command was applied."""

    ok: bool = True
    command: str
    state: str
    who: str
    detail: dict[str, Any] = Field(default_factory=dict)


class PreflightFinding(BaseModel):
    item: str
    quantity: str
    time_s: float
    value: float
    limit: float
    unit: str
    headroom_pct: float


class PreflightResult(BaseModel):
    """The pre-flight of a motion: accepted or not, the worst margin, every violation."""

    accepted: bool
    message: str
    worst: PreflightFinding
    violations: list[PreflightFinding]
    duration_s: float
    rate_hz: float
    n_samples: int
    motion: dict[str, Any]


class Problem(BaseModel):
    """An error: ``detail`` says what and why (and for a refused command, the state)."""

    detail: str
    state: str | None = None
    preflight: dict[str, Any] | None = None


class ValidationIssue(BaseModel):
    """One field FastAPI refused: where (``loc``), why (``msg``, ``type``) and the input."""

    type: str
    loc: list[str | int]
    msg: str
    input: Any = None
    ctx: dict[str, Any] | None = None


class Invalid(BaseModel):
    """A 422: a body or parameter that fails its schema (``detail`` is FastAPI's list of
    issues), or a motion the bench refuses (``detail`` says why; a pre-flight carries its
    report): nothing was moved."""

    detail: str | list[ValidationIssue]
    state: str | None = None
    preflight: dict[str, Any] | None = None


class LeaseInfo(BaseModel):
    client: str
    since_utc: str
    idle_s: float
    expires_in_s: float


class ControlInfo(BaseModel):
    holder: LeaseInfo | None
    timeout_s: float


class Event(BaseModel):
    id: int
    utc: str
    wall_s: float
    t_s: float | None
    kind: str
    severity: str
    who: str
    text: str
    needs_ack: bool
    acked_by: str | None
    acked_utc: str | None
    #: the same alarm again within a minute, counted here instead of a new entry (a burst of
    #: e-stops): how many more times, the last one's time and who
    repeats: int = 0
    last_utc: str | None = None
    last_who: str | None = None


class Pose(BaseModel):
    surge_mm: float
    sway_mm: float
    heave_mm: float
    roll_deg: float
    pitch_deg: float
    yaw_deg: float


class LegRow(BaseModel):
    name: str
    position_mm: float | None
    target_mm: float | None
    following_error_mm: float | None
    speed_cmd_mm_s: float | None
    speed_mm_s: float | None
    load_pct: float | None
    alarm_code: int | None
    alarm: str


class WebCounters(BaseModel):
    """This web process's own limits now (an engine's are under ``engine``, when one serves
    the bench): the ``/ws/telemetry`` clients served, their limit, and what each limit
    refused since the start."""

    telemetry_clients: int = Field(ge=0, description="telemetry WebSockets served now")
    max_telemetry_clients: int = Field(ge=1, description="telemetry WebSockets served at once "
                                                         "(bench serve --max-telemetry-clients)")
    telemetry_refused: int = Field(ge=0, description="telemetry WebSockets refused as busy "
                                                     "(closed with 1013) since the start")
    telemetry_stalled: int = Field(ge=0, description="telemetry clients closed because they "
                                                     "stopped reading, since the start")
    csv_exports_refused: int = Field(ge=0, description="CSV exports refused as busy (503: "
                                                       "too many at once), since the start")
    bodies_refused: int = Field(ge=0, description="request bodies refused as over their limit "
                                                  "(413), since the start")
    audit_dropped: int = Field(ge=0, description="audit entries dropped because the backlog "
                                                 "waiting for the event log was full, since "
                                                 "the start")


class Status(BaseModel):
    """The bench now: state, poses, legs, sensors, loop and bus health, history, control."""

    model_config = ConfigDict(extra="allow")
    state: str
    fault: str
    simulated: bool
    pose_cmd: Pose
    pose_meas: Pose
    legs: list[LegRow]
    attitude: dict[str, Any] | None
    lifting_end: dict[str, Any]
    strain: dict[str, Any]
    loop: dict[str, Any]
    devices: dict[str, Any]
    history: list[dict[str, Any]]
    allowed: list[str]
    run_id: str | None
    role: str
    control: ControlInfo
    unacknowledged: int
    web: WebCounters


class RunRow(BaseModel):
    model_config = ConfigDict(extra="allow")
    run_id: str
    started_utc: str | None
    outcome: str
    duration_s: float | None
    sample_count: int | None
    operator: str | None
    sea_state: str | None
    links: dict[str, str]


# -- the telemetry frame (``/ws/telemetry``; built by ``BenchService._frame``) -----------------
class PoseFrame(BaseModel):
    """A pose, each DOF in its unit (null: no reading)."""

    model_config = ConfigDict(extra="forbid")
    surge_mm: float | None
    sway_mm: float | None
    heave_mm: float | None
    roll_deg: float | None
    pitch_deg: float | None
    yaw_deg: float | None


class AttitudeFrame(BaseModel):
    """The IMU's attitude, degrees."""

    model_config = ConfigDict(extra="forbid")
    roll_deg: float
    pitch_deg: float
    yaw_deg: float


SixLegs = Annotated[list[float | None], Field(min_length=6, max_length=6,
                                              description="leg1..leg6; null: no reading")]


class LegsFrame(BaseModel):
    """One control cycle's leg values, leg1..leg6 in order."""

    model_config = ConfigDict(extra="forbid")
    position_mm: SixLegs
    target_mm: SixLegs
    speed_cmd_mm_s: SixLegs
    speed_mm_s: SixLegs
    following_error_mm: SixLegs


class TelemetryFrame(BaseModel):
    """One JSON text frame of ``/ws/telemetry`` (about 10 Hz, newest only to a slow client).
    Every field names its unit (the poses and the attitude are objects whose fields do);
    ``null`` is a value the bench has no reading of."""

    model_config = ConfigDict(extra="forbid", title="TelemetryFrame")
    seq: int = Field(ge=1, description="the hub's frame number (gaps: frames this client skipped)")
    t_s: float = Field(description="bench loop time, s")
    wall_s: float = Field(description="Unix time the frame was built, s")
    cycle: int = Field(ge=0, description="control cycles since the loop started")
    state: str = Field(description="the safety state (disabled, parked, running, fault, ...)")
    fault: str | None = Field(description="the latched fault's cause ('' without one)")
    pose_cmd: PoseFrame = Field(description="commanded pose")
    pose_meas: PoseFrame = Field(description="measured pose (forward kinematics of the legs)")
    legs: LegsFrame
    lifting_end_mm: float | None = Field(description="upward displacement of the lifting end "
                                                     "(laser reading less its standoff), mm")
    stress_mpa: dict[str, float] | None = Field(description="bending stress per strain-gauge "
                                                            "channel (tension positive), MPa")
    attitude: AttitudeFrame | None = Field(description="the IMU's roll, pitch and yaw")
