"""What an operator, a script or a campaign asks the platform to play, validated, and turned
into a tapered ``controllers.seastate`` motion.

One spec serves the CLI (``bench play``), the JSON API (``POST /api/start``) and campaign
steps, so they accept the same fields and give the same errors:

    {"preset": "moderate"}
    {"regular": {"heave_mm": 18, "heave_period_s": 6, "pitch_deg": 2, "pitch_period_s": 10}}
    {"irregular": {"hs_m": 2.0, "tp_s": 8.0, "gamma": 3.3, "seed": 1}, "prototype": true}
    {"rao": {"table": "box_barge", "hs_m": 2.0, "tp_s": 8.0, "heading_deg": 180,
             "point_m": [40, 10, 3], "seed": 1}, "prototype": true}
    {"rao": {..., "relative_to": {"table": "box_barge", "point_m": [0, -10, 3],
                                   "offset_m": [0, -70]}}, "prototype": true}
    {"profile": "deck"}                      # <[limits] profiles_dir>/deck.csv, by name only
    {"profile_csv": "t_s,surge_mm,...\n0,0,0,0,0,0,0\n..."}   # the CSV text itself
with optional "duration_s" (or "cycles"), "taper_s", and "prototype" (convert a prototype-scale
motion to model scale by similitude, C_L from "c_l", default 50).

A spec never names a server path: a client sends its CSV text or the name of a profile the
operator installed in ``[limits] profiles_dir`` (a relative folder is taken from the bench's
working directory, like ``[recording] directory``); an RAO ``table`` is the name of one bundled
in ``controllers/raos`` (see ``controllers.rao``). ``bench play --profile FILE`` reads the
local user's file in the CLI and sends its text. Every number must be finite, and the work a
spec asks for (duration, cycles, a profile's own length, rows and bytes) is checked against
``[limits]`` before anything is sampled.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, create_model, model_validator

from seabench.controllers import kinematics as kin
from seabench.controllers import rao as rao_tables
from seabench.controllers import seastate as ss
from seabench.controllers.preflight import Bandwidth, Envelope, PreflightReport, check
from seabench.drivers.errors import ConfigError

from seabench.bench.config import LimitsConfig, LoopConfig

DEFAULT_DURATION_S = 60.0
KINDS = ("preset", "regular", "irregular", "rao", "profile", "profile_csv")
PROFILE_NAME = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$"
_FINITE = ConfigDict(extra="forbid", allow_inf_nan=False)


class IrregularSpec(BaseModel):
    model_config = _FINITE
    hs_m: float = Field(gt=0, le=30)
    tp_s: float = Field(gt=0, le=40)
    gamma: float = Field(3.3, ge=1, le=10)
    seed: int = Field(0, ge=0, lt=2 ** 32)
    spectrum: Literal["jonswap", "pm"] = "jonswap"


_COORD_M = Annotated[float, Field(ge=-1000, le=1000)]     # a deck point, m from the reference
_OFFSET_M = Annotated[float, Field(ge=-10_000, le=10_000)]  # a barge's place in the sea, m


class RaoBodySpec(BaseModel):
    """One barge's deck point: a bundled table (by name), its body (multibody tables), the
    point in the table's frame (x forward, y port, z up, m) and the barge's offset (x, y) in
    the sea's frame (single-body tables placed apart; keep 0 for a multibody table's bodies)."""
    model_config = _FINITE
    table: str = Field("box_barge", pattern=rao_tables.TABLE_NAME,
                       description="name of a table in controllers/raos (no path)")
    body: str | None = Field(None, pattern=f"^{rao_tables.BODY_NAME}$")
    point_m: tuple[_COORD_M, _COORD_M, _COORD_M] = (0.0, 0.0, 0.0)
    offset_m: tuple[_OFFSET_M, _OFFSET_M] = (0.0, 0.0)


class RaoSpec(IrregularSpec, RaoBodySpec):
    """An irregular sea (as ``irregular``) seen at a deck point through an RAO table, from
    waves travelling towards ``heading_deg`` (180: head seas); with ``relative_to``, the
    motion of that point relative to a point on a second barge in the same waves."""
    heading_deg: float = Field(180.0, ge=0, le=360)
    relative_to: RaoBodySpec | None = None


def _regular_fields() -> dict[str, Any]:
    """The keys ``RegularMotion.from_units`` knows, each optional, finite and bounded:
    amplitudes up to 20 m / 90 deg (prototype scale too), periods 0 (still) to 1 h."""
    fields: dict[str, Any] = {"duration_s": (float | None, Field(None, gt=0, le=48 * 3600))}
    for dof, unit in zip(ss.DOFS, ss.UNITS):
        bound = 20_000.0 if unit == "mm" else 90.0
        fields[f"{dof}_{unit}"] = (float | None, Field(None, ge=-bound, le=bound))
        fields[f"{dof}_period_s"] = (float | None, Field(None, ge=0, le=3600))
        fields[f"{dof}_phase_deg"] = (float | None, Field(None, ge=-360, le=360))
    return fields


def _known_keys(cls: type[BaseModel], data: Any) -> Any:
    """Name unknown keys the way ``RegularMotion.from_units`` does (a typo is the usual cause)."""
    unknown = sorted(set(data) - set(cls.model_fields)) if isinstance(data, dict) else []
    if unknown:
        raise ValueError(f"unknown key(s) {', '.join(map(str, unknown))} (expected e.g. heave_mm, "
                         "heave_period_s, heave_phase_deg, duration_s)")
    return data


RegularSpec = create_model(
    "RegularSpec", __config__=_FINITE, **_regular_fields(),
    __validators__={"_known": model_validator(mode="before")(classmethod(_known_keys))})
RegularSpec.__doc__ = "A regular motion in boundary units (see RegularMotion.from_units)."


class MotionSpec(BaseModel):
    model_config = _FINITE

    preset: str | None = Field(None, max_length=64)
    regular: RegularSpec | None = None  # type: ignore[valid-type]
    irregular: IrregularSpec | None = None
    rao: RaoSpec | None = None
    profile: str | None = Field(None, pattern=PROFILE_NAME,
                                description="name of a CSV in [limits] profiles_dir (no path)")
    profile_csv: str | None = Field(None, description="the CSV text (t_s, surge_mm, ..., yaw_deg)")
    duration_s: float | None = Field(None, gt=0, le=48 * 3600)
    cycles: float | None = Field(None, gt=0, le=10_000)
    taper_s: float | None = Field(None, ge=0, le=120)
    prototype: bool = False
    c_l: float = Field(50.0, ge=1, le=1000, description="length scale of the model, 1:C_L")

    @model_validator(mode="after")
    def _one_kind(self) -> "MotionSpec":
        kinds = [k for k in KINDS if getattr(self, k)]
        if len(kinds) != 1:
            raise ValueError(f"give exactly one of {', '.join(KINDS)} "
                             f"(got {', '.join(kinds) or 'none'})")
        if self.profile and ".." in self.profile:
            raise ValueError("profile must not contain '..' (a name, not a path)")
        if (self.duration_s is not None and self.taper_s is not None
                and 2 * self.taper_s > self.duration_s):
            raise ValueError(f"taper_s {self.taper_s:g} s is more than half of duration_s "
                             f"{self.duration_s:g} s")
        return self

    @property
    def kind(self) -> str:
        return next(k for k in KINDS if getattr(self, k))


@dataclass
class PlannedMotion:
    motion: Any               # tapered, model scale, SI
    duration_s: float
    freqs_hz: list[float | None]   # per DOF, for the tracking metrics
    taper_s: float
    description: str
    seed: int | None = None

    def as_dict(self) -> dict:
        return {"description": self.description, "duration_s": self.duration_s,
                "taper_s": self.taper_s, "seed": self.seed,
                "freqs_hz": self.freqs_hz}


def _over_cap(field: str, value_s: float, limits: LimitsConfig, what: str = "") -> None:
    """Raise ConfigError naming ``field`` when ``value_s`` of motion exceeds the cap."""
    if value_s > limits.max_motion_s:
        raise ConfigError(f"{what}{value_s:g} s exceeds the configured limit "
                          f"{limits.max_motion_s:g} s ([limits] max_motion_s)", field=field)


def profile_path(name: str, limits: LimitsConfig) -> Path:
    """``<profiles_dir>/NAME.csv`` (a trailing ``.csv`` in the name is not doubled); the name
    is re-checked here so that no caller can slip a path through."""
    if not re.fullmatch(PROFILE_NAME, name) or ".." in name:
        raise ConfigError("not a profile name (letters, digits, _ . -; no path)", field="profile")
    stem = name[:-4] if name.endswith(".csv") else name
    return Path(limits.profiles_dir) / f"{stem}.csv"


def _profile_text(spec: MotionSpec, limits: LimitsConfig) -> tuple[str, str]:
    """(CSV text, source for messages) of a profile spec, size-checked before it is parsed."""
    if spec.profile_csv is not None:
        text = spec.profile_csv
        if len(text) > limits.max_profile_bytes or len(text.encode()) > limits.max_profile_bytes:
            raise ConfigError(f"{len(text.encode())} bytes exceeds the configured limit "
                              f"{limits.max_profile_bytes} bytes ([limits] max_profile_bytes)",
                              field="profile_csv")
        return text, "profile_csv"
    path = profile_path(spec.profile or "", limits)
    if not path.is_file():
        raise ConfigError(f"no profile {spec.profile!r} in {limits.profiles_dir}", field="profile")
    return ss.read_profile_text(path, limits.max_profile_bytes), f"profile {spec.profile}"


def _base_motion(spec: MotionSpec, limits: LimitsConfig,
                 profile_source: str = "") -> tuple[Any, str, int | None]:
    if spec.preset:
        presets = ss.load_presets()
        if spec.preset not in presets:
            raise ConfigError(f"unknown preset {spec.preset!r} (have: {', '.join(presets)})",
                              field="preset")
        return presets[spec.preset], f"preset {spec.preset}", None
    if spec.regular is not None:
        table = spec.regular.model_dump(exclude_none=True)
        return ss.RegularMotion.from_units("regular", **table), "regular motion", None
    if spec.irregular is not None:
        i = spec.irregular
        gamma = 1.0 if i.spectrum == "pm" else i.gamma
        m = ss.IrregularSea(i.hs_m, i.tp_s, gamma, seed=i.seed)
        return m, f"irregular {i.spectrum} Hs={i.hs_m} m Tp={i.tp_s} s gamma={gamma} seed={i.seed}", i.seed
    if spec.rao is not None:
        return _rao_motion(spec.rao)
    text, source = _profile_text(spec, limits)
    motion = ss.ProfileMotion.from_csv_text(text, profile_source or source,
                                            max_rows=limits.max_profile_rows)
    return motion, f"profile {profile_source}" if profile_source else source, None


def _rao_table(body: RaoBodySpec, field: str) -> rao_tables.RaoTable:
    try:
        return rao_tables.bundled_table(body.table, body.body)
    except ss.MotionError as err:
        raise ConfigError(str(err), field=field) from None


def _rao_motion(r: RaoSpec) -> tuple[Any, str, int | None]:
    """A RaoSea (or RelativeRaoSea) at prototype scale, and its description."""
    gamma = 1.0 if r.spectrum == "pm" else r.gamma
    table = _rao_table(r, "rao.table")

    def where(b: RaoBodySpec) -> str:
        point = ",".join(f"{c:g}" for c in b.point_m)
        off = f" offset {b.offset_m[0]:g},{b.offset_m[1]:g} m" if any(b.offset_m) else ""
        return f"{b.table}{'.' + b.body if b.body else ''} at ({point}) m{off}"

    sea = (f"{r.spectrum} Hs={r.hs_m} m Tp={r.tp_s} s gamma={gamma} heading={r.heading_deg:g} "
           f"deg seed={r.seed}")
    if r.relative_to is None:
        m = rao_tables.RaoSea(r.hs_m, r.tp_s, gamma, seed=r.seed, table=table,
                              heading_deg=r.heading_deg, point_m=r.point_m, offset_m=r.offset_m)
        return m, f"rao {where(r)}, {sea}", r.seed
    other = _rao_table(r.relative_to, "rao.relative_to.table")
    m = rao_tables.RelativeRaoSea(r.hs_m, r.tp_s, gamma, seed=r.seed, table_a=table,
                                  table_b=other, heading_deg=r.heading_deg,
                                  point_a_m=r.point_m, point_b_m=r.relative_to.point_m,
                                  offset_a_m=r.offset_m, offset_b_m=r.relative_to.offset_m)
    return m, f"rao {where(r)} relative to {where(r.relative_to)}, {sea}", r.seed


def parse_spec(data: MotionSpec | dict) -> MotionSpec:
    """A validated MotionSpec; raises ConfigError naming the first bad field (one line, no
    pydantic report)."""
    if isinstance(data, MotionSpec):
        return data
    try:
        return MotionSpec.model_validate(data)
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(x) for x in first["loc"]) or "motion"
        raise ConfigError(first["msg"], field=where) from None


def plan_motion(spec: MotionSpec | dict, *, default_taper_s: float = 5.0,
                limits: LimitsConfig | None = None, profile_source: str = "") -> PlannedMotion:
    """Build the tapered, model-scale motion a spec asks for. Raises ConfigError or
    seastate.MotionError naming the field; a duration, a number of cycles or a profile longer
    than ``limits.max_motion_s`` is refused here, before anything is sampled.
    ``profile_source``: what messages call a ``profile_csv`` (the CLI's file name)."""
    limits = limits or LimitsConfig()
    spec = parse_spec(spec)
    if spec.duration_s is not None:
        _over_cap("duration_s", spec.duration_s, limits)
    motion, text, seed = _base_motion(spec, limits, profile_source)
    if spec.prototype:
        motion = ss.to_model_scale(motion, spec.c_l)
        text += f" (prototype scale, C_L={spec.c_l:g})"
    own = getattr(motion, "duration_s", math.inf)
    if spec.kind in ("profile", "profile_csv"):
        _over_cap(spec.kind, own, limits, "the profile's own length ")
    freqs = _frequencies(motion)
    taper = default_taper_s if spec.taper_s is None else spec.taper_s
    duration = spec.duration_s
    if spec.cycles is not None:
        f = min((x for x in freqs if x), default=None)
        if not f:
            raise ConfigError("cycles needs a periodic motion; give duration_s", field="cycles")
        duration = spec.cycles / f + 2 * taper  # whole cycles between the tapers
        _over_cap("cycles", duration, limits,
                  f"{spec.cycles:g} cycles at {f:g} Hz with the tapers: ")
    if duration is None:
        duration = own if math.isfinite(own) else DEFAULT_DURATION_S
        _over_cap("duration_s", duration, limits, "the motion's own duration ")
    tapered = ss.Tapered(motion, taper, taper, duration)
    return PlannedMotion(tapered, duration, freqs, taper, text, seed)


def steady_window_problem(planned: PlannedMotion, limits: LimitsConfig | None = None) -> str | None:
    """Why the steady window of ``planned`` (after the taper in, before the taper out) is too
    short to measure its tracking, or None when it is long enough. It must hold one period of
    the longest regular component; a motion without one (irregular sea, profile, still) needs
    ``limits.min_steady_s``. The message names the window and the duration to play instead."""
    limits = limits or LimitsConfig()
    steady_s = planned.duration_s - 2 * planned.taper_s
    freqs = [f for f in planned.freqs_hz if f]
    if freqs:
        need_s, what = 1.0 / min(freqs), "the longest period"
    else:
        need_s, what = limits.min_steady_s, "the minimum steady window ([limits] min_steady_s)"
    if steady_s >= need_s - 1e-9:    # 1/(1/T) is T only to rounding
        return None
    return (f"steady window {max(steady_s, 0.0):g} s (duration {planned.duration_s:g} s minus "
            f"2 x {planned.taper_s:g} s taper) is shorter than {what} {need_s:g} s: "
            f"play at least {need_s + 2 * planned.taper_s:g} s")


PREFLIGHT_RATE_HZ = 100.0


def preflight(planned: PlannedMotion, platform_config: Any, limits: LimitsConfig | None = None,
              rate_hz: float = PREFLIGHT_RATE_HZ, loop: LoopConfig | None = None
              ) -> PreflightReport:
    """Every sample of the planned trajectory (at 100 Hz) against the platform's envelope and
    its legs' stroke and speed, in blocks within ``limits.preflight_memory_mb``, and each DOF's
    commanded variance above the band the loop (``loop``, default ``[loop]``'s defaults)
    follows; nothing moves."""
    geom = kin.PlatformGeometry.from_config(platform_config)
    return check(planned.motion, geom, Envelope.from_config(platform_config),
                 rate_hz=rate_hz, duration_s=planned.duration_s,
                 memory_mb=(limits or LimitsConfig()).preflight_memory_mb,
                 bandwidth=Bandwidth.from_config(loop or LoopConfig()))


def plan_and_check(spec: dict, platform_config: Any, limits: LimitsConfig, *,
                   default_taper_s: float, rate_hz: float, want_motion: bool,
                   loop: LoopConfig | None = None
                   ) -> tuple[PlannedMotion | dict, PreflightReport]:
    """Plan and pre-flight a spec in one call: what the dashboard's service runs in its worker
    process (picklable arguments and results). Returns the planned motion (or, without
    ``want_motion``, only its description) and the report; raises ConfigError."""
    try:
        planned = plan_motion(spec, default_taper_s=default_taper_s, limits=limits)
    except ss.MotionError as err:
        raise ConfigError(str(err)) from None
    report = preflight(planned, platform_config, limits, rate_hz, loop)
    return (planned if want_motion else planned.as_dict()), report


def _frequencies(motion: Any) -> list[float | None]:
    """Per-DOF frequency of a regular motion (None where not regular or still)."""
    base = getattr(motion, "prototype", motion)
    scale = math.sqrt(getattr(motion, "c_l", 1.0)) if base is not motion else 1.0
    if isinstance(base, ss.RegularMotion):
        return [float(1.0 / p * scale) if a != 0 and p > 0 else None
                for a, p in zip(base.amplitude, base.period_s)]
    return [None] * 6


def parse_jonswap(text: str) -> dict:
    """``HS_M,TP_S,GAMMA,SEED`` -> an irregular spec dict."""
    parts = text.split(",")
    if len(parts) != 4:
        raise ConfigError(f"wants HS_M,TP_S,GAMMA,SEED (got {text!r})", field="--jonswap")
    try:
        hs, tp, gamma = (float(p) for p in parts[:3])
        seed = int(parts[3])
    except ValueError:
        raise ConfigError(f"{text!r}: numbers expected", field="--jonswap") from None
    return {"hs_m": hs, "tp_s": tp, "gamma": gamma, "seed": seed}


_DECK_POINT = re.compile(rf"^(?P<table>{rao_tables.TABLE_NAME.strip('^$')})"
                         rf"(?:/(?P<body>{rao_tables.BODY_NAME}))?"
                         r"@(?P<point>[^+@]+)(?:\+(?P<offset>[^+@]+))?$")


def parse_deck_point(text: str, option: str = "--rao") -> dict:
    """``TABLE[/BODY]@X,Y,Z[+DX,DY]`` -> an RAO body spec dict (``table``, ``body``,
    ``point_m``, ``offset_m``), checked by ``RaoBodySpec``."""
    m = _DECK_POINT.match(text.strip())
    if m is None:
        raise ConfigError(f"wants TABLE[/BODY]@X,Y,Z[+DX,DY], e.g. box_barge@40,10,3 or "
                          f"barge_pair/a@0,-10,3 (got {text!r})", field=option)
    try:
        point = [float(v) for v in m["point"].split(",")]
        offset = [float(v) for v in m["offset"].split(",")] if m["offset"] else [0.0, 0.0]
    except ValueError:
        raise ConfigError(f"{text!r}: numbers expected for the point and offset",
                          field=option) from None
    if len(point) != 3 or len(offset) != 2:
        raise ConfigError(f"{text!r}: the point is X,Y,Z (m) and the offset DX,DY (m)",
                          field=option)
    out: dict[str, Any] = {"table": m["table"], "point_m": point, "offset_m": offset}
    if m["body"]:
        out["body"] = m["body"]
    try:
        return RaoBodySpec.model_validate(out).model_dump(exclude_none=True)
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(map(str, first["loc"]))
        raise ConfigError(f"{text!r}: {where}: {first['msg']}", field=option) from None


__all__ = ["MotionSpec", "IrregularSpec", "RaoSpec", "RaoBodySpec", "RegularSpec",
           "PlannedMotion", "plan_motion",
           "parse_spec", "plan_and_check", "profile_path", "parse_jonswap", "parse_deck_point",
           "preflight",
           "steady_window_problem"]
