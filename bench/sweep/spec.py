"""The sweep file: a Monte-Carlo sweep of simulated runs, validated once at the edge.

A sweep file (TOML, see ``campaigns/sweeps/example.toml``) names what every case plays and
which factors vary between cases::

    name = "example"
    root_seed = 1527                 # optional: the root of every case's random streams
    [motion]                         # the base motion: what every case shares
    duration_s = 120.0               # optional, as a motion spec's (taper_s, prototype, c_l too)
    # preset = "rough" | irregular = { hs_m = 2.5, tp_s = 8.0 } | campaign = "table7"
    [factors]
    sea_states = ["slight", { hs_m = 2.5, tp_s = 8.0, gamma = 3.3, prototype = true }]
    seeds = 4                        # realisations per sea state: seed index 0..3
    controller = ["fuzzy", "pid"]    # optional: [loop] controller of the bench
    [factors.plant]                  # optional: [sim] parameters of the simulated plant
    dynamic.kvp_rad_s = [300.0, 500.0]
    [factors.arm]                    # optional: config/arm.toml parameters of the arm twin
    loads.payload_kg = [10.0, 15.534]
    [design]                         # optional: design-of-experiments points (scipy.stats.qmc)
    method = "sobol"                 # sobol | latin-hypercube | halton
    n = 8
    seed = 7                         # optional: default drawn from root_seed
    [design.ranges]
    "plant.dynamic.coulomb_torque_nm" = [0.05, 0.2]
    [measurements]
    keep = ["lifting_end_deformation_mm", "max_compressive_stress_mpa"]

The sea states come from exactly one place: ``[factors] sea_states`` (Table 7 preset names,
explicit irregular seas, and irregular seas seen at a deck point through a bundled RAO table:
an item with a ``table``, as a motion spec's ``rao``, e.g. ``{ table = "barge_pair", body =
"a", point_m = [40, 10, 3], relative_to = { table = "barge_pair", body = "b" }, heading_deg =
150, hs_m = 2.0, tp_s = 9.0, prototype = true }``), or ``[motion]``'s ``preset``,
``irregular`` or ``rao`` (one sea state), or ``[motion] campaign`` (each step of that campaign
is a sea state; ``[motion]``'s duration_s, taper_s, prototype and c_l override the steps' when
given). An irregular sea gives no seed: each case's wave seed comes from its ``waves`` stream
(``bench.sweep.seeds``); the deck points and headings of one RAO sea share their streams.
Profiles are not swept (a recorded profile has no randomness; play it with ``bench run``).

Errors are ``ConfigError`` naming the file, the line where it can be found, the field path
(``factors.plant.dynamic.kvp_rad_s[1]``), the value and what is allowed, as campaign and bench
files do. Unknown keys are refused everywhere: a typo is the usual cause.
"""
from __future__ import annotations

import functools
import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal, Union, get_args

import numpy as np
from pydantic import (AfterValidator, BaseModel, ConfigDict, Discriminator, Field, PrivateAttr,
                      Tag, ValidationError, field_validator, model_validator)

from seabench.bench.config import (CAMPAIGN_NAME, LimitsConfig, LoopConfig, SimConfig, _line_of,
                                   find_campaign, read_toml)
from seabench.bench.loop.motionspec import IrregularSpec, RaoBodySpec, parse_spec, plan_motion
from seabench.controllers import arm_config
from seabench.controllers import rao as rao_tables
from seabench.controllers import seastate as ss
from seabench.drivers.errors import ConfigError

from seabench.bench.sweep.seeds import DEFAULT_ROOT_SEED, ROOT_SEED_MAX, design_seed

#: what a case may keep (``[measurements] keep``): per-realisation figures of one run, named
#: as ``bench.store.run_record.MEASUREMENTS`` names them (so a case's row takes them from
#: ``measure_run``), each in the unit its name ends in. The maxima feed the extreme-value fits
#: (issue 15, part 3); the tracking figures say how faithfully the bench played the sea.
SWEEP_MEASUREMENTS: dict[str, str] = {
    "lifting_end_deformation_mm": "lifting-end deformation, half peak-to-peak over the steady "
                                  "window (laser minus the deck's rigid motion), model scale",
    "lifting_end_deformation_beat_mm": "the same over the fit's full beat period",
    "max_tensile_stress_mpa": "largest tension at any gauge (section A's top fibre, "
                              "config/arm.toml [gauges]), model scale",
    "max_compressive_stress_mpa": "largest compression at any gauge (section B's bottom "
                                  "fibre, config/arm.toml [gauges]), model scale",
    "prototype_max_tensile_stress_mpa": "max_tensile_stress_mpa x C_E (similitude)",
    "prototype_max_compressive_stress_mpa": "max_compressive_stress_mpa x C_E (similitude)",
    "stress_utilisation_pct": "largest stress over its allowable, %",
    **{f"{d}_rms_error_pct": f"{d}: tracking rms of measured - commanded over the command's "
                             "sigma, steady window, %" for d in ss.DOFS},
    **{f"{d}_hs_error_pct": f"{d}: measured vs commanded significant height (4 sigma), %"
       for d in ss.DOFS},
    **{f"{d}_amplitude_error_pct": f"{d}: measured vs commanded amplitude (regular), %"
       for d in ss.DOFS},
    "max_leg_rms_following_error_mm": "worst leg's rms following error, steady window",
    "loop_overruns_count": "control cycles that overran their period",
}
#: the controllers a case may use: the bench's ``[loop] controller`` choices
CONTROLLERS: tuple[str, ...] = get_args(LoopConfig.model_fields["controller"].annotation)
DESIGN_METHODS = ("sobol", "latin-hypercube", "halton")
#: most cases one sweep may expand into (the manifest holds them all)
MAX_CASES = 1_000_000
MAX_SEEDS = 100_000
MAX_LEVELS = 100          # most values one plant or arm factor may list
SLUG = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,39}$"
_FORBID = ConfigDict(extra="forbid", allow_inf_nan=False)
_SEA_OVERRIDES = ("duration_s", "taper_s", "prototype", "c_l")


class _At(ValueError):
    """A validator's complaint about a field below the model raising it: ``loc`` is that
    field's path from the model, so the error names it (and its line) exactly."""

    def __init__(self, loc: tuple[Any, ...], message: str):
        super().__init__(message)
        self.loc = loc


# -- parameters a factor may vary ------------------------------------------------------------
def _scalar_fields(model: type[BaseModel], prefix: str = "") -> dict[str, Any]:
    """Dotted path -> annotation of every float or choice field of ``model`` (nested models
    walked; bools, tuples and the seed, which the sweep's streams give, left out)."""
    out: dict[str, Any] = {}
    for name, info in model.model_fields.items():
        ann = info.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            out.update(_scalar_fields(ann, f"{prefix}{name}."))
        elif ann is float or getattr(ann, "__origin__", None) is Literal:
            out[f"{prefix}{name}"] = ann
    return out


#: ``[factors.plant]`` keys: paths in the bench configuration's ``[sim]`` table
PLANT_PARAMETERS: dict[str, Any] = _scalar_fields(SimConfig)
#: ``[factors.arm]`` keys: config/arm.toml fields (controllers.arm_config.FIELDS) but modes
ARM_PARAMETERS: dict[str, tuple[str, tuple]] = {
    k: v for k, v in arm_config.FIELDS.items() if v[0] in ("float", "int", "str")}


def _nest(path: str, value: Any) -> dict:
    out: Any = value
    for part in reversed(path.split(".")):
        out = {part: out}
    return out


def _plant_value(path: str, value: Any) -> Any:
    """The value as ``[sim]`` takes it (300 -> 300.0), or ValueError saying what is allowed."""
    if isinstance(value, bool):
        raise ValueError(f"{value!r} is not a number")
    try:
        cfg = SimConfig.model_validate(_nest(path, value))
    except ValidationError as err:
        first = err.errors()[0]
        raise ValueError(f"{first['msg']} (got {value!r}; [sim] {path})") from None
    out: Any = cfg
    for part in path.split("."):
        out = getattr(out, part)
    return out


def _arm_value(path: str, value: Any) -> Any:
    kind, allowed = ARM_PARAMETERS[path]
    if kind == "str":
        if value not in allowed:
            raise ValueError(f"{value!r} is not one of {', '.join(map(repr, allowed))}")
        return value
    lo, hi = allowed[0], allowed[1]
    unit = f" {allowed[2]}" if len(allowed) > 2 and allowed[2] else ""
    if kind == "int" and (isinstance(value, bool) or not isinstance(value, int)):
        raise ValueError(f"{value!r} is not a whole number (allowed: {lo}..{hi})")
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{value!r} is not a finite number (allowed: {lo:g}..{hi:g}{unit})")
    if not lo <= value <= hi:
        raise ValueError(f"{value!r} is outside the allowed {lo:g}..{hi:g}{unit}")
    return float(value) if kind == "float" else int(value)


def _flatten(data: Any, prefix: str = "") -> Any:
    """TOML's dotted keys (``dynamic.kvp_rad_s = [...]``) nest tables; a factor names its
    parameter by the dotted path, so nested tables are flattened back into paths."""
    if not isinstance(data, dict):
        return data
    out: dict[str, Any] = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten(value, name + "."))
        else:
            out[name] = value
    return out


def _levels(table: dict[str, Any], known: dict, what: str, convert) -> dict[str, list]:
    """Validate and normalise a ``{parameter: [values]}`` factor table."""
    out: dict[str, list] = {}
    for key, values in table.items():
        if key not in known:
            raise _At((key,), f"unknown {what} parameter {key!r} (known: {', '.join(known)})")
        if not isinstance(values, list) or not 1 <= len(values) <= MAX_LEVELS:
            raise _At((key,), f"give a list of 1..{MAX_LEVELS} values (got {values!r})")
        norm = []
        for i, v in enumerate(values):
            try:
                norm.append(convert(key, v))
            except ValueError as err:
                raise _At((key, i), str(err)) from None
        dup = [v for i, v in enumerate(norm) if v in norm[:i]]
        if dup:
            raise _At((key,), f"value {dup[0]!r} is listed twice")
        out[key] = norm
    return out


# -- the file's models -----------------------------------------------------------------------
@functools.lru_cache(maxsize=1)
def preset_names() -> tuple[str, ...]:
    """The Table 7 presets (controllers/presets.toml)."""
    return tuple(ss.load_presets())


def _known_preset(name: str) -> str:
    if name not in preset_names():
        raise ValueError(f"unknown preset {name!r} (presets: {', '.join(preset_names())})")
    return name


PresetName = Annotated[str, Field(max_length=64), AfterValidator(_known_preset)]


class SeaSpec(IrregularSpec):
    """An explicit irregular sea: ``hs_m``, ``tp_s``, ``gamma``, ``spectrum`` as a motion spec's
    ``irregular`` (same bounds), without a seed (the case's ``waves`` stream gives it), with an
    optional ``name`` for case ids and an optional ``prototype`` (default: ``[motion]``'s)."""
    name: str | None = Field(None, pattern=SLUG)
    prototype: bool | None = None

    @model_validator(mode="before")
    @classmethod
    def _no_seed(cls, data: Any) -> Any:
        if isinstance(data, dict) and "seed" in data:
            raise _At(("seed",), "a sweep gives each case its wave seed ([factors] seeds and "
                                 "root_seed); remove this seed")
        return data

    @property
    def key(self) -> str:
        """What the sea is, as text: its spawn key (``bench.sweep.seeds``) comes from this,
        so a sea keeps its waves wherever it sits in the list and whatever its name."""
        return f"{self.spectrum}:hs_m={self.hs_m!r}:tp_s={self.tp_s!r}:gamma={self.gamma!r}"

    @property
    def slug(self) -> str:
        if self.name:
            return self.name
        gamma = f"-g{self.gamma:g}" if self.spectrum == "jonswap" else ""
        return f"{self.spectrum}-hs{self.hs_m:g}-tp{self.tp_s:g}{gamma}"


class RaoSeaSpec(SeaSpec, RaoBodySpec):
    """An irregular sea seen at a deck point through a bundled RAO table (a motion spec's
    ``rao``: ``table``, ``body``, ``point_m``, ``offset_m``, ``heading_deg``, ``relative_to``),
    without a seed (the case's ``waves`` stream gives it). Every field is part of its key, so
    two deck points or headings are two sea states; their random streams come from the sea
    alone (``waves_key``: spectrum, Hs, Tp, γ), so the deck points and headings of one sea
    see the same waves and bench noise, seed by seed, and differ only by what the points do
    (common random numbers). RAO tables are prototype scale: give ``prototype = true`` here
    or in ``[motion]``."""
    model_config = _FORBID
    table: str = Field(pattern=rao_tables.TABLE_NAME,
                       description="name of a table in controllers/raos (no path)")
    heading_deg: float = Field(180.0, ge=0, le=360)
    relative_to: RaoBodySpec | None = None

    @property
    def key(self) -> str:
        rel = self.relative_to
        other = "" if rel is None else (f":relative_to={rel.table}/{rel.body}@"
                                        f"{list(rel.point_m)}+{list(rel.offset_m)}")
        return (f"rao:{self.table}/{self.body}@{list(self.point_m)}+{list(self.offset_m)}:"
                f"heading_deg={self.heading_deg!r}{other}:" + super().key)

    @property
    def waves_key(self) -> str:
        """What the case's random streams come from: the sea, not the point it is seen at."""
        return "rao:" + super().key

    @property
    def slug(self) -> str:
        if self.name:
            return self.name
        rel = "" if self.relative_to is None else "-rel"
        return f"rao-{self.table}{rel}-h{self.heading_deg:g}-hs{self.hs_m:g}-tp{self.tp_s:g}"


def _sea_kind(value: Any) -> str:
    if isinstance(value, str):
        return "<preset>"
    return "<rao>" if isinstance(value, dict) and "table" in value else "<sea>"


SeaItem = Annotated[Union[Annotated[PresetName, Tag("<preset>")],
                          Annotated[SeaSpec, Tag("<sea>")],
                          Annotated[RaoSeaSpec, Tag("<rao>")]], Discriminator(_sea_kind)]
ControllerName = Literal[CONTROLLERS]  # type: ignore[valid-type]


#: the ``[motion]`` keys that give the one sea state of a sweep (or a campaign's steps)
_MOTION_SEAS = ("preset", "irregular", "rao", "campaign")


class MotionBase(BaseModel):
    """``[motion]``: what every case plays, but the sea state (or one sea state)."""
    model_config = _FORBID
    preset: PresetName | None = None
    irregular: SeaSpec | None = None
    rao: RaoSeaSpec | None = None
    campaign: str | None = Field(None, pattern=CAMPAIGN_NAME.pattern)
    duration_s: float | None = Field(None, gt=0, le=48 * 3600)
    taper_s: float | None = Field(None, ge=0, le=120)
    prototype: bool = False
    c_l: float = Field(50.0, ge=1, le=1000, description="length scale of the model, 1:C_L")

    @model_validator(mode="after")
    def _one(self) -> "MotionBase":
        given = [k for k in _MOTION_SEAS if getattr(self, k) is not None]
        if len(given) > 1:
            raise _At((given[1],), f"give one of preset, irregular, rao, campaign (got "
                                   f"{' and '.join(given)})")
        if (self.duration_s is not None and self.taper_s is not None
                and 2 * self.taper_s > self.duration_s):
            raise _At(("taper_s",), f"taper_s {self.taper_s:g} s is more than half of "
                                    f"duration_s {self.duration_s:g} s")
        return self


class Factors(BaseModel):
    """``[factors]``: what varies between cases; the cases are their cartesian product."""
    model_config = _FORBID
    sea_states: list[SeaItem] | None = Field(None, min_length=1, max_length=100)
    seeds: int = Field(1, ge=1, le=MAX_SEEDS, description="realisations per sea state")
    controller: list[ControllerName] | None = Field(None, min_length=1)
    plant: dict[str, Any] = Field(default_factory=dict)
    arm: dict[str, Any] = Field(default_factory=dict)

    @field_validator("plant", "arm", mode="before")
    @classmethod
    def _paths(cls, v: Any) -> Any:
        return _flatten(v)

    @model_validator(mode="after")
    def _values(self) -> "Factors":
        if self.controller and len(set(self.controller)) < len(self.controller):
            raise _At(("controller",), f"a controller is listed twice (got {self.controller})")
        try:
            self.plant = _levels(self.plant, PLANT_PARAMETERS, "plant", _plant_value)
        except _At as err:
            raise _At(("plant", *err.loc), str(err)) from None
        try:
            self.arm = _levels(self.arm, ARM_PARAMETERS, "arm", _arm_value)
        except _At as err:
            raise _At(("arm", *err.loc), str(err)) from None
        return self

    def named_levels(self) -> dict[str, list]:
        """``{"plant.<path>": [...], "arm.<path>": [...]}``: the parameter factors by name."""
        return {**{f"plant.{k}": v for k, v in self.plant.items()},
                **{f"arm.{k}": v for k, v in self.arm.items()}}


def _continuous(name: str) -> bool:
    """Whether a design range may vary ``name``: ``plant.<a float of [sim]>`` or
    ``arm.<a float of config/arm.toml>`` (each end is then checked as a factor value is)."""
    group, _, path = name.partition(".")
    if group == "arm":
        return ARM_PARAMETERS.get(path, ("",))[0] == "float"
    return group == "plant" and PLANT_PARAMETERS.get(path) is float


class Design(BaseModel):
    """``[design]``: ``n`` design-of-experiments points over named continuous ranges, from
    ``scipy.stats.qmc`` (Sobol, Latin hypercube or Halton), reproducible from ``seed``."""
    model_config = _FORBID
    method: Literal[DESIGN_METHODS]  # type: ignore[valid-type]
    n: int = Field(ge=1, le=100_000)
    seed: int | None = Field(None, ge=0, lt=2 ** 32, description="default: from root_seed")
    scramble: bool = True
    ranges: dict[str, Any] = Field(min_length=1)

    @field_validator("ranges", mode="before")
    @classmethod
    def _paths(cls, v: Any) -> Any:
        return _flatten(v)

    @model_validator(mode="after")
    def _check(self) -> "Design":
        if self.method == "sobol" and self.n & (self.n - 1):
            lower = 1 << (self.n.bit_length() - 1)
            raise _At(("n",), f"sobol needs a power of 2 (its balance properties; got "
                              f"{self.n}, use {lower} or {2 * lower}, or latin-hypercube)")
        ranges: dict[str, tuple[float, float]] = {}
        for name, pair in self.ranges.items():
            if not _continuous(name):
                raise _At(("ranges", name), f"{name!r} is not a continuous parameter (give "
                          "plant.<a float of [sim]> or arm.<a float of config/arm.toml>, e.g. "
                          "plant.dynamic.coulomb_torque_nm, arm.damping.zeta)")
            if (not isinstance(pair, list) or len(pair) != 2
                    or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                               and math.isfinite(x) for x in pair)):
                raise _At(("ranges", name), f"give [low, high], two finite numbers (got {pair!r})")
            lo, hi = float(pair[0]), float(pair[1])
            if not lo < hi:
                raise _At(("ranges", name), f"low {lo:g} must be below high {hi:g}")
            group, _, path = name.partition(".")
            for i, x in enumerate((lo, hi)):
                try:
                    (_plant_value if group == "plant" else _arm_value)(path, x)
                except ValueError as err:
                    raise _At(("ranges", name, i), str(err)) from None
            ranges[name] = (lo, hi)
        self.ranges = dict(sorted(ranges.items()))   # the points' columns: by name, not order
        return self

    def points(self, root_seed: int) -> list[dict[str, float]]:
        """The ``n`` design points, ``[{name: value}]``, the same for the same file: the
        unit-cube sample of the method (seeded by ``seed``, else by ``design_seed(root_seed)``)
        scaled to the ranges by ``qmc.scale``. A Sobol sample of 2n points begins with the n
        points of the same seed, so doubling ``n`` keeps the first points (and their cases)."""
        from scipy.stats import qmc
        names = list(self.ranges)
        seed = self.seed if self.seed is not None else design_seed(root_seed)
        engines = {"sobol": qmc.Sobol, "latin-hypercube": qmc.LatinHypercube,
                   "halton": qmc.Halton}
        engine = engines[self.method](d=len(names), scramble=self.scramble, rng=seed)
        if self.method == "sobol":
            unit = engine.random_base2(m=self.n.bit_length() - 1)
        else:
            unit = engine.random(self.n)
        lo = np.array([self.ranges[k][0] for k in names])
        hi = np.array([self.ranges[k][1] for k in names])
        scaled = qmc.scale(unit, lo, hi)
        return [{k: float(v) for k, v in zip(names, row)} for row in scaled]


def _known_measurement(name: str) -> str:
    if name not in SWEEP_MEASUREMENTS:
        raise ValueError(f"unknown measurement {name!r} (known: {', '.join(SWEEP_MEASUREMENTS)})")
    return name


class Measurements(BaseModel):
    """``[measurements]``: what each case's result row keeps (SWEEP_MEASUREMENTS names)."""
    model_config = _FORBID
    keep: list[Annotated[str, AfterValidator(_known_measurement)]] = Field(min_length=1)

    @field_validator("keep")
    @classmethod
    def _once(cls, v: list[str]) -> list[str]:
        dup = [m for i, m in enumerate(v) if m in v[:i]]
        if dup:
            raise ValueError(f"measurement {dup[0]!r} is listed twice")
        return v


@dataclass(frozen=True)
class SeaState:
    """One sea state of the sweep, resolved: ``key`` gives its randomness (``seeds``), ``slug``
    its part of the case ids, ``motion`` the motion spec every case of it plays (without the
    wave seed), ``loc`` the field of the file that gives it and ``what`` how messages name it
    (``factors.sea_states[1]``, ``campaign table7 step rough``); ``waves_key``, when not
    empty, gives the randomness instead of ``key`` (the RAO seas' common waves)."""
    index: int
    key: str
    slug: str
    motion: dict = field(compare=False)
    loc: tuple = ()
    what: str = ""
    waves_key: str = ""

    @property
    def streams_key(self) -> str:
        """The sea-state words of the case's random streams (``seeds.case_streams``)."""
        return self.waves_key or self.key

    @property
    def irregular(self) -> bool:
        """Whether the sea is random (an irregular sea, or one seen through an RAO table)."""
        return "irregular" in self.motion or "rao" in self.motion

    def motion_for(self, waves_seed: int) -> dict:
        """The motion spec this sea's case plays with ``waves_seed``, validated by
        ``motionspec.parse_spec`` and dumped whole (no None), as the manifest keeps it."""
        data = json.loads(json.dumps(self.motion))   # a deep copy
        for kind in ("irregular", "rao"):
            if kind in data:
                data[kind]["seed"] = int(waves_seed)
        return parse_spec(data).model_dump(exclude_none=True)


class SweepSpec(BaseModel):
    """A whole sweep file. ``sea_states`` (resolved by ``parse_sweep``), ``source`` and
    ``sha256`` are filled in after validation."""
    model_config = _FORBID
    name: str = Field(pattern=CAMPAIGN_NAME.pattern)
    description: str = Field("", max_length=2000)
    root_seed: int = Field(DEFAULT_ROOT_SEED, ge=0, lt=ROOT_SEED_MAX)
    motion: MotionBase = Field(default_factory=MotionBase)
    factors: Factors = Field(default_factory=Factors)
    design: Design | None = None
    measurements: Measurements
    _sea_states: list[SeaState] = PrivateAttr(default_factory=list)
    _source: str = PrivateAttr("")
    _sha256: str = PrivateAttr("")

    @model_validator(mode="after")
    def _cross(self) -> "SweepSpec":
        m = self.motion
        sources = [f"motion.{k}" for k in _MOTION_SEAS
                   if getattr(m, k) is not None]
        if self.factors.sea_states is not None:
            sources.append("factors.sea_states")
        if not sources:
            raise _At(("factors", "sea_states"), "no sea state: give [factors] sea_states, or "
                      "[motion] preset, irregular, rao or campaign")
        if len(sources) > 1:
            loc = tuple(sources[1].split("."))
            raise _At(loc, f"give the sea states in one place (got {' and '.join(sources)})")
        if self.design is not None:
            named = self.factors.named_levels()
            for name in self.design.ranges:
                if name in named:
                    raise _At(("design", "ranges", name), f"{name} is also listed in "
                              f"[factors.{name.split('.')[0]}]: vary it in one place")
        return self

    @property
    def source(self) -> str:
        return self._source

    @property
    def sha256(self) -> str:
        return self._sha256

    @property
    def sea_states(self) -> list[SeaState]:
        return list(self._sea_states)

    def design_points(self) -> list[dict[str, float]]:
        """The design's points, or one empty point without a ``[design]``."""
        return self.design.points(self.root_seed) if self.design else [{}]

    def case_count(self) -> int:
        """How many cases ``expand`` makes: sea states x seeds x controllers x each plant and
        arm factor's values x design points."""
        n = len(self._sea_states) * self.factors.seeds * len(self.factors.controller or [None])
        for values in self.factors.named_levels().values():
            n *= len(values)
        return n * (self.design.n if self.design else 1)


# -- resolving the sea states ----------------------------------------------------------------
def _common(motion: MotionBase, prototype: bool | None = None) -> dict:
    out = {k: getattr(motion, k) for k in ("duration_s", "taper_s", "c_l")
           if getattr(motion, k) is not None}
    out["prototype"] = motion.prototype if prototype is None else prototype
    return out


def _sea_from_item(i: int, item: str | SeaSpec, motion: MotionBase, loc: tuple) -> SeaState:
    what = _dotted(loc)
    if isinstance(item, str):
        return SeaState(i, item, item, {"preset": item, **_common(motion)}, loc, what)
    if isinstance(item, RaoSeaSpec):
        rao = item.model_dump(exclude={"name", "prototype"}, exclude_none=True)
        return SeaState(i, item.key, item.slug, {"rao": rao, **_common(motion, item.prototype)},
                        loc, what, waves_key=item.waves_key)
    irr = item.model_dump(include={"hs_m", "tp_s", "gamma", "spectrum"})
    return SeaState(i, item.key, item.slug, {"irregular": irr, **_common(motion, item.prototype)},
                    loc, what)


def _seas_of_campaign(spec: SweepSpec, campaigns_dir: str | Path) -> list[SeaState]:
    """Each step of ``[motion] campaign`` as a sea state (its name the key)."""
    from seabench.bench.campaigns.campaign import load_campaign
    path = find_campaign(spec.motion.campaign or "", campaigns_dir)
    camp = load_campaign(path)
    overrides = {k: getattr(spec.motion, k) for k in _SEA_OVERRIDES
                 if k in spec.motion.model_fields_set}
    seas = []
    for i, step in enumerate(camp.steps):
        what = f"campaign {camp.name} ({path}) step {step.name}"
        if step.profile is not None or step.profile_csv is not None:
            raise _At(("motion", "campaign"), f"campaign {camp.name} step {step.name} plays a "
                      "profile: a profile has no randomness to sweep")
        data = step.motion_spec(path.parent).model_dump(exclude_none=True)
        if "irregular" in data:
            data["irregular"].pop("seed", None)   # the case's waves stream gives it
        data.update(overrides)
        seas.append(SeaState(i, step.name, step.name, data, ("motion", "campaign"), what))
    return seas


def _resolve(spec: SweepSpec, campaigns_dir: str | Path) -> list[SeaState]:
    m = spec.motion
    if m.campaign is not None:
        return _seas_of_campaign(spec, campaigns_dir)
    if m.preset is not None:
        return [_sea_from_item(0, m.preset, m, ("motion", "preset"))]
    if m.irregular is not None:
        return [_sea_from_item(0, m.irregular, m, ("motion", "irregular"))]
    if m.rao is not None:
        return [_sea_from_item(0, m.rao, m, ("motion", "rao"))]
    return [_sea_from_item(i, item, m, ("factors", "sea_states", i))
            for i, item in enumerate(spec.factors.sea_states or [])]


def _check_seas(seas: list[SeaState]) -> None:
    """Every sea state plannable (within the default ``[limits]``) and each one once."""
    seen: dict[str, SeaState] = {}
    for sea in seas:
        if sea.key in seen:
            raise _At(sea.loc, f"the same sea state as {seen[sea.key].what} ({sea.key})")
        if any(s.slug == sea.slug for s in seen.values()):
            raise _At(sea.loc, f"name {sea.slug!r} is already another sea state's")
        seen[sea.key] = sea
        try:
            plan_motion(sea.motion_for(0), limits=LimitsConfig())
        except (ConfigError, ss.MotionError) as err:
            text = str(err).replace("Value error, ", "")
            raise _At(sea.loc, text if sea.loc[-1] != "campaign" else f"{sea.what}: {text}"
                      ) from None


# -- reading a file --------------------------------------------------------------------------
def _problem(err: ValidationError) -> tuple[tuple[Any, ...], str]:
    """(location, message) of the first problem, the location including a validator's own
    (``_At``) and without the sea-state union's tags."""
    first = err.errors()[0]
    loc = tuple(p for p in first["loc"] if not (isinstance(p, str) and p.startswith("<")))
    cause = first.get("ctx", {}).get("error")
    if isinstance(cause, _At):
        loc, msg = loc + cause.loc, str(cause)
    elif first["type"] == "value_error" and cause is not None:
        msg = str(cause)
    elif first["type"] == "extra_forbidden":
        msg = f"unknown key {loc[-1]!r}"
        allowed = _keys_at(loc[:-1])
        if allowed:
            msg += f" (allowed: {', '.join(allowed)})"
    else:
        msg = first["msg"]
        if "input" in first and not isinstance(first["input"], (dict, list)):
            msg += f" (got {first['input']!r})"
    if err.error_count() > 1:
        msg += f" (and {err.error_count() - 1} more problem(s))"
    return loc, msg


def _keys_at(loc: tuple[Any, ...]) -> list[str]:
    """The keys the table at ``loc`` takes (for an unknown key's message)."""
    tables: dict[tuple, type[BaseModel]] = {
        (): SweepSpec, ("motion",): MotionBase, ("motion", "irregular"): SeaSpec,
        ("factors",): Factors, ("design",): Design, ("measurements",): Measurements}
    key = ("factors", "sea_states") if loc[:2] == ("factors", "sea_states") and len(loc) == 3 \
        else loc
    model = SeaSpec if key == ("factors", "sea_states") else tables.get(tuple(key))
    if model is None:
        return []
    return [k for k in model.model_fields if not (model is SeaSpec and k == "seed")]


def _dotted(loc: tuple[Any, ...]) -> str:
    return ".".join(f"[{p}]" if isinstance(p, int) else str(p) for p in loc).replace(".[", "[")


def parse_sweep(text: str, source: str = "<string>",
                campaigns_dir: str | Path | None = None) -> SweepSpec:
    """Validate sweep TOML text and resolve its sea states; raises ConfigError naming the file,
    the line, the field path, the value and what is allowed. A ``[motion] campaign`` is looked
    up by name in ``campaigns_dir`` (default: ``[limits] campaigns_dir``'s default,
    ``campaigns``), then among the campaigns shipped with seabench."""
    data = read_toml(text, source)
    try:
        spec = SweepSpec.model_validate(data)
    except ValidationError as err:
        loc, msg = _problem(err)
        raise ConfigError(msg, file=source, field=_dotted(loc), line=_line_of(text, loc)) from None
    try:
        seas = _resolve(spec, campaigns_dir or LimitsConfig().campaigns_dir)
        _check_seas(seas)
    except _At as err:
        raise ConfigError(str(err), file=source, field=_dotted(err.loc),
                          line=_line_of(text, err.loc)) from None
    except ConfigError as err:    # the campaign: not found or not valid (it names its file)
        msg = str(err)
        if not err.file and err.field:
            msg = msg.removeprefix(f"{err.field}: ")
        raise ConfigError(msg, file=source, field="motion.campaign",
                          line=_line_of(text, ("motion", "campaign"))) from None
    spec._sea_states = seas
    if spec.case_count() > MAX_CASES:
        raise ConfigError(f"expands into {spec.case_count()} cases, more than {MAX_CASES} "
                          "(sea states x seeds x controllers x plant and arm values x design "
                          "points)", file=source, field="factors")
    spec._source, spec._sha256 = source, hashlib.sha256(text.encode()).hexdigest()
    return spec


def default_campaigns_dir(path: str | Path) -> Path | str:
    """Where a sweep file's ``[motion] campaign`` is looked up: the folder above a
    ``sweeps/`` folder (``campaigns/sweeps/x.toml`` -> ``campaigns/``), else the default
    ``[limits] campaigns_dir`` (``campaigns``, from the working directory)."""
    folder = Path(path).resolve().parent
    return folder.parent if folder.name == "sweeps" else LimitsConfig().campaigns_dir


def load_sweep(path: str | Path, campaigns_dir: str | Path | None = None) -> SweepSpec:
    """Read and validate a sweep file (``parse_sweep``); raises ConfigError naming the file."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(f"cannot read: {err.strerror}", file=str(path)) from None
    except UnicodeDecodeError as err:
        raise ConfigError(f"not UTF-8 text at offset {err.start}", file=str(path)) from None
    return parse_sweep(text, str(path), campaigns_dir or default_campaigns_dir(path))


__all__ = ["ARM_PARAMETERS", "CONTROLLERS", "DESIGN_METHODS", "MAX_CASES", "PLANT_PARAMETERS",
           "SWEEP_MEASUREMENTS", "Design", "Factors", "Measurements", "MotionBase", "SeaSpec",
           "SeaState", "SweepSpec", "default_campaigns_dir", "load_sweep", "parse_sweep",
           "preset_names"]
