"""The bench configuration: one TOML file, validated once at the edge into typed models.

A bad file fails with a ``ConfigError`` naming the file, the line, the field, the value and
what is allowed.
"""
from __future__ import annotations

import hashlib
import os
import re
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal, Union
from urllib.parse import urlsplit

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from seabench.controllers.kinematics import KinematicsError, PlatformGeometry
from seabench.controllers.leg_control import DRIVE_LAG_S
from seabench.drivers.asd_b2 import AsdB2Options
from seabench.drivers.errors import ConfigError
from seabench.drivers.laser import LaserOptions
from seabench.drivers.link import parse_url
from seabench.drivers.strain import StrainOptions
from seabench.drivers.wt901 import Wt901Options

#: the packaged configurations: site-packages/seabench/config in a wheel, config/ in a checkout
CONFIG_DIR = Path(__file__).resolve().parent.parent / "config"
#: the configuration used outside a bench folder (and the one ``bench init`` starts from)
DEFAULT_CONFIG = CONFIG_DIR / "bench.sim.toml"
#: the campaigns shipped with seabench (the checkout's campaigns/, a wheel's seabench/campaigns)
PACKAGED_CAMPAIGNS = CONFIG_DIR.parent / "campaigns"
#: a folder holding this file is a bench folder (``bench init DIR`` writes one)
BENCH_FILE = "bench.toml"
CAMPAIGN_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,99}$")
BAUDRATES = (2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600)
DEVICE_KINDS = ("asd-b2", "wt901c485", "laser", "strain")
LEG_ROLES = tuple(f"leg{i}" for i in range(1, 7))
#: role -> (the device kind it needs, how many devices may have it at least, at most). Strain
#: is optional: the paper's DH5902N has no Modbus, its data arrive as DHDAS exports.
ROLES: dict[str, tuple[str, int, int]] = {
    **{leg: ("asd-b2", 1, 1) for leg in LEG_ROLES},
    "load": ("asd-b2", 1, 1), "attitude": ("wt901c485", 1, 1), "laser": ("laser", 1, 1),
    "strain": ("strain", 0, 1),
}
ROLE_NAMES = "leg1..leg6, load, attitude, laser, strain"


class _Model(BaseModel):
    # TOML has inf and nan literals: no limit, time or length of the bench may be either
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class BusConfig(_Model):
    """One RS-485 bus."""

    port: str = Field(description="serial:///dev/ttyUSB0 or sim://NAME")
    baudrate: int = 115200
    parity: Literal["N", "E", "O"] = "N"
    stopbits: Literal[1, 2] = 2
    timeout_ms: float = Field(30.0, gt=0, le=5000, description="per try, for a control loop")
    retries: int = Field(1, ge=0, le=5)

    @field_validator("baudrate")
    @classmethod
    def _baud(cls, v: int) -> int:
        if v not in BAUDRATES:
            raise ValueError(f"baudrate {v} not one of {', '.join(map(str, BAUDRATES))}")
        return v

    @field_validator("port")
    @classmethod
    def _port(cls, v: str) -> str:
        parse_url(v)
        return v


class _DeviceBase(_Model):
    name: str = Field(pattern=r"^[A-Za-z][A-Za-z0-9_-]*$")
    bus: str
    # Modbus RTU: 0 is broadcast (no device replies), 248..255 are reserved (docs/devices.md, Modbus RTU timing)
    unit: int = Field(ge=1, le=247)
    role: str = Field("", description="leg1..leg6, load, attitude, laser, strain; empty: none")
    silence_ms: float | None = Field(None, ge=0, le=100, description="idle needed before a request")
    timeout_ms: float | None = Field(None, gt=0, le=5000)
    retries: int | None = Field(None, ge=0, le=5)
    response_delay_ms: float = Field(0.0, ge=0, le=100, description="device processing time")


class AsdB2Device(_DeviceBase):
    kind: Literal["asd-b2"]
    # P3-00 ADR is 0x01..0x7F; its 0xFF wildcard answers every address, so such a drive is
    # configured at any of those and alone on its bus (docs/devices.md, ASD-B2 communication parameters)
    unit: int = Field(ge=1, le=0x7F)
    silence_ms: float | None = Field(10.0, ge=0, le=100, description="ASD-B2 manual: 10 ms")
    options: AsdB2Options = Field(default_factory=AsdB2Options)


class Wt901Device(_DeviceBase):
    kind: Literal["wt901c485"]
    # its Modbus id is IICADDR (0x1A), a 7-bit I2C address: Wt901.config_plan sets 0x01..0x7F
    unit: int = Field(ge=1, le=0x7F)
    options: Wt901Options = Field(default_factory=Wt901Options)


class LaserDevice(_DeviceBase):
    kind: Literal["laser"]
    options: LaserOptions = Field(default_factory=LaserOptions)

    @model_validator(mode="after")
    def _rf602_unit(self) -> "LaserDevice":
        # RF602 register 13 holds the address, 1..128 (docs/devices.md, Laser displacement sensors)
        if self.options.profile == "rf602" and self.unit > 128:
            raise ValueError(f"unit {self.unit}: an RF602 takes addresses 1..128")
        return self


class StrainDevice(_DeviceBase):
    kind: Literal["strain"]
    options: StrainOptions = Field(default_factory=StrainOptions)


DeviceConfig = Annotated[Union[AsdB2Device, Wt901Device, LaserDevice, StrainDevice],
                         Field(discriminator="kind")]


class PlatformConfig(_Model):
    """Stewart-platform geometry (joint circles, neutral height, legs) and the envelope.

    Lengths are finite and positive; the geometry must put every neutral leg inside its
    stroke (checked with the kinematics the loop uses), and a leg's stroke fits in its body."""

    base_radius_mm: float = Field(500.0, gt=0)
    top_radius_mm: float = Field(350.0, gt=0)
    # the three joint pairs sit 120° apart: a half angle of 60° would merge neighbouring pairs
    base_half_angle_deg: float = Field(8.0, ge=0, lt=60, description="half the angle between a base joint pair")
    top_half_angle_deg: float = Field(8.0, ge=0, lt=60)
    neutral_height_mm: float = Field(350.0, gt=0, description="base joint plane to top joint plane at neutral")
    leg_min_mm: float = Field(398.2, gt=0, description="joint-to-joint length, fully retracted")
    leg_stroke_mm: float = Field(190.0, gt=0, description="< leg_min_mm: the retracted cylinder holds its stroke")
    leg_speed_max_mm_s: float = Field(500.0, gt=0, description="within every leg drive's max_speed_rpm")
    # Table 6 envelope
    translation_mm: float = Field(100.0, gt=0)
    translation_speed_mm_s: float = Field(400.0, gt=0)
    translation_accel_g: float = Field(0.8, gt=0)
    # roll/pitch/yaw are Euler angles: at 90° the sequence is singular (the top stands on edge)
    rotation_deg: float = Field(10.0, gt=0, lt=90)
    rotation_speed_deg_s: float = Field(20.0, gt=0)
    rotation_accel_deg_s2: float = Field(120.0, gt=0)

    @model_validator(mode="after")
    def _geometry(self) -> "PlatformConfig":
        if self.leg_stroke_mm >= self.leg_min_mm:
            raise ValueError(f"leg_stroke_mm {self.leg_stroke_mm:g} must be less than leg_min_mm "
                             f"{self.leg_min_mm:g} (a retracted cylinder contains its stroke)")
        try:
            PlatformGeometry.from_config(self)
        except KinematicsError as err:
            raise ValueError(str(err)) from None
        return self


class LoopConfig(_Model):
    rate_hz: float = Field(10.0, gt=0, le=1000, description="a cycle costs >= 1 ms of Modbus wire time")
    following_error_limit_mm: float = Field(5.0, gt=0, description=(
        "at most platform.leg_stroke_mm: a larger limit could never trip before an end stop"))
    silent_cycles: int = Field(3, ge=1, le=100, description="cycles a device may miss before a fault")
    stale_sensor_s: float = Field(0.5, gt=0, le=10, description=(
        "older is not feedback: 10 s spans several model-scale wave periods (Tp/sqrt(50) ~ 1-2 s)"))
    pose_attitude_tolerance_deg: float = Field(1.0, gt=0, le=30, description=(
        "Enable is refused while the legs' pose and the attitude sensor differ by more in roll "
        "or pitch (a leg whose drive lost its PUU origin); above the sensor's mounting error"))
    controller: Literal["fuzzy", "pid"] = "fuzzy"
    taper_s: float = Field(5.0, ge=0, le=120, description="as a motion's own taper_s (bench/motionspec.py)")
    realtime_priority: int = Field(0, ge=0, le=99, description=(
        "SCHED_FIFO priority of the loop's thread (Linux, needs root or CAP_SYS_NICE); 0: off. "
        "On a bench PC use it with a PREEMPT_RT kernel"))
    drive_lag_s: float = Field(DRIVE_LAG_S, ge=0, le=0.5, description=(
        "the drives' speed-loop lag the feedforward assumes (controllers.leg_control), an "
        "assumption about the plant, not the simulated plant's lag ([sim] drive_speed_tau_s): "
        "ASD-B2 speed loop as a first-order lag of ~8 ms (docs/devices.md, ASD-B2 speed loop [I]; measure it)"))
    follow_band_fraction: float = Field(0.1, gt=0, le=0.5, description=(
        "the band the loop can follow, as a fraction of rate_hz (pre-flight's bandwidth check; "
        "0.5 is the Nyquist frequency)"))
    max_share_above_band_pct: float = Field(50.0, ge=0, le=100, description=(
        "pre-flight refuses a motion with more of a DOF's commanded variance above that band "
        "(it warns above 1 %; the prototype JONSWAP Hs 2.5 m Tp 8 s at 1:50 has 43 % of its "
        "heave above 1 Hz)"))
    history_window_s: float = Field(600.0, ge=10, le=48 * 3600, description=(
        "seconds of a motion the runtime keeps in memory for its metrics; a longer motion's "
        "metrics are computed from its recording"))


class DynamicPlantConfig(_Model):
    """The dynamic plant's parameters (``sim/plant.py``), with the source and confidence mark
    of each default (the lab's plant-facts notes, not part of this repository: [C] read in a primary source, [I] inferred
    or typical, [U] assumed, to be measured on the rig). The screw lead is the drive's
    ``screw_lead_mm`` option."""

    motor_inertia_kg_m2: float = Field(0.277e-4, gt=0, le=1e-2, description=(
        "rotor inertia: ECMA-C20604 400 W without brake [I] (plant-facts 1.4)"))
    screw_inertia_kg_m2: float = Field(1.5e-5, ge=0, le=1e-2, description=(
        "ball screw and coupling at the motor: steel Ø16 x 300 mm [I] (plant-facts 3)"))
    screw_efficiency: float = Field(0.9, gt=0.3, le=1.0, description=(
        "ball-screw efficiency, forward and back-driven alike: the design value [I] (plant-facts 2)"))
    rated_torque_nm: float = Field(1.27, gt=0, le=100, description=(
        "motor rated torque, the torque monitors' 100 %: ECMA-C20604 [I] (plant-facts 1.4)"))
    torque_limit_pct: float = Field(300.0, gt=0, le=300, description=(
        "torque limit in % of rated: the motor's peak, P1-12..P1-14 range -300..300 % [C] (plant-facts 1.2)"))
    kvp_rad_s: float = Field(500.0, gt=0, le=8191, description=(
        "P2-04 KVP, speed-loop proportional gain ~ bandwidth: default 500 rad/s [I], range 0-8191 (plant-facts 1.2)"))
    kvi_rad_s: float = Field(100.0, ge=0, le=1023, description=(
        "P2-06 KVI, speed-loop integral gain: default 100 rad/s [I], range 0-1023 (plant-facts 1.2)"))
    current_loop_tau_ms: float = Field(0.5, gt=0, le=20, description=(
        "current (torque) loop as a first-order lag: assumed from P2-25's 0.5 ms default filter [U]"))
    coulomb_torque_nm: float = Field(0.1, ge=0, le=10, description=(
        "Coulomb friction at the motor (no-load drive torque): 0.05-0.2 N·m [U] (plant-facts 2)"))
    stribeck_ratio: float = Field(1.3, ge=1.0, le=3.0, description=(
        "static over Coulomb friction F_s/F_c: 1.1-1.5 [I] (plant-facts 2)"))
    stribeck_speed_mm_s: float = Field(5.0, gt=0, le=100, description=(
        "Stribeck speed at the rod: 1-10 mm/s [I] (plant-facts 2)"))
    stribeck_exponent: float = Field(2.0, ge=0.5, le=3.0, description=(
        "Stribeck shape exponent: 1-2 [I] (plant-facts 2)"))
    viscous_nm_s_rad: float = Field(5e-5, ge=0, le=1e-2, description=(
        "viscous friction at the motor: 1e-5-1e-4 N·m·s/rad [U] (plant-facts 2)"))
    backlash_mm: float = Field(0.02, ge=0, le=1.0, description=(
        "rod play against the nut, a play operator: 0 preloaded, 0.01-0.05 mm single nut [U] (plant-facts 2)"))
    axial_stiffness_n_per_um: float = Field(50.0, gt=0, le=10000, description=(
        "lumped axial stiffness of nut, screw, bearings and rod ends, as a static deflection: "
        "20-100 N/µm [I] (plant-facts 2)"))
    top_mass_kg: float = Field(12.0, gt=0, le=1000, description=(
        "moving top plate with the arm's clamp, the rods folded in [U]; the arm, its payload and "
        "the load cylinder act through the arm twin's clamp reaction"))
    top_inertia_kg_m2: tuple[float, float, float] = Field((0.25, 0.25, 0.45), description=(
        "the top's principal inertias about x, y, z at its joint-circle centre [U] (a 12 kg "
        "plate of radius 0.2 m: m r^2 / 4 about x and y, m r^2 / 2 about z, with its hardware)"))
    step_ms: float = Field(2.0, ge=0.1, le=4.0, description=(
        "integration step of the legs (exact for the linear part; friction and load held over "
        "a step): the reversal following errors of a moderate play agree with 1 ms steps "
        "within 1 %, with 4 ms within 5 %"))

    @field_validator("top_inertia_kg_m2")
    @classmethod
    def _inertia_positive(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if not all(0 < x <= 1000 for x in v):
            raise ValueError(f"each inertia must be in (0, 1000] kg·m² (got {list(v)})")
        return v


class SimConfig(_Model):
    plant: Literal["ideal", "dynamic"] = Field("dynamic", description=(
        "the legs' motion: 'ideal' each drive a first-order speed lag (drive_speed_tau_s, "
        "drive_accel_max_rpm_s); 'dynamic' (the default) sim/plant.py with [sim.dynamic]: "
        "PI speed loop, friction, backlash, the top's mass"))
    dynamic: DynamicPlantConfig = DynamicPlantConfig()
    wire_timing: bool = True
    commissioned: bool = True
    seed: int = Field(0, ge=0, description="numpy seeds are non-negative")
    noise_seed: int | None = Field(None, ge=0, description=(
        "the twins' sensor noise on a stream of its own (bench sweep sets it per case); "
        "unset: drawn from seed, with the calibration errors"))
    leg_speed_error_pct: float = Field(1.0, ge=0, le=20, description=(
        "each simulated drive turns up to this much faster or slower than commanded (seeded): "
        "the calibration error a real bench has, which the feedback must correct"))
    # the simulated drives' speed loop (sim/asd_b2.py); the controller is not told these
    drive_speed_tau_s: float = Field(0.008, gt=0, le=1.0, description=(
        "time constant of each simulated ASD-B2's speed loop, a first-order lag (the legs "
        "with plant = 'ideal'; the load cylinder's drive always)"))
    drive_accel_max_rpm_s: float = Field(30000.0, gt=0, le=3e6, description=(
        "acceleration cap of each simulated ASD-B2 (both plants: the drive's P1-34/P1-35 "
        "command ramp); at most 3000 r/min in P1-34's 1 ms minimum"))


class ApcConfig(_Model):
    """Online amplitude/phase control of periodic motions (``controllers/apc.py``): each
    DOF's command is corrected in gain and phase from the fitted response, cycle by cycle."""

    enabled: bool = Field(False, description=(
        "off by default: the command played is then exactly the one asked for, and on the "
        "simulated dynamic plant the uncorrected Table 7 errors are already 0.03-0.13 % and "
        "0.01-0.03 deg (bench perf tracking); turn it on for a bench that misses them"))
    gain: float = Field(0.8, gt=0, le=1, description="step towards the fitted inverse, 0 < g <= 1")
    max_amplitude_pct: float = Field(20.0, ge=0, le=100, description="bound on the gain correction")
    max_phase_deg: float = Field(30.0, ge=0, le=90, description="bound on the phase correction")
    blend_cycles: float = Field(0.5, ge=0.05, le=5, description=(
        "a correction blends in over this many of the DOF's periods (quintic: no step in "
        "position, velocity or acceleration)"))


class CompensationConfig(_Model):
    """Feedforward of what a leg loses at each velocity reversal (``controllers.leg_control.
    ReversalCompensation``): the drive's friction lost motion and the rod's backlash."""

    enabled: bool = False
    reversal_mm: float = Field(0.1, ge=0, le=2, description=(
        "travel fed forward at each reversal, about the drive's lost motion 2 r T_c / (J KVP "
        "KVI) (0.13 mm for the simulated ASD-B2: 0.1 N m Coulomb, KVP 500, KVI 100, 10 mm "
        "lead); 0.1 mm gave the least RMS on the simulated moderate sea (0.13 the least peak, "
        "at more amplitude loss) [U]: measure yours (the following error after a reversal)"))
    backlash_mm: float = Field(0.0, ge=0, le=1, description=(
        "rod play; the reference leads by half of it (0: the encoder is the motor's, so the "
        "bench's own figures cannot see it)"))
    switch_speed_mm_s: float = Field(1.0, gt=0, le=50, description=(
        "the direction of travel switches linearly over this speed"))


class RecordingConfig(_Model):
    directory: str = Field("runs", min_length=1, description=(
        "where runs are recorded; relative: to this file's folder (resolve_paths)"))
    flush_s: float = Field(0.5, gt=0, le=1.0, description="at most this much is lost on a crash")
    min_free_mb: float = Field(200.0, ge=0, le=1_000_000, allow_inf_nan=False,
                               description="free space (MB, 10^6 bytes) the runs directory must "
                                           "have for a motion to start (0: no floor)")


class LimitsConfig(_Model):
    """Caps on the work one motion may ask for, checked before anything is sampled (a client
    must not be able to make the server plan, pre-flight or record without bound)."""

    max_motion_s: float = Field(4 * 3600.0, gt=0, le=48 * 3600, allow_inf_nan=False,
                                description="longest motion (duration, cycles or a profile's own length)")
    max_profile_bytes: int = Field(8 * 1024 * 1024, gt=0, le=256 * 1024 * 1024,
                                   description="largest CSV profile accepted (text in a request or a file)")
    max_profile_rows: int = Field(2_000_000, gt=1, le=50_000_000,
                                  description="most rows of a CSV profile")
    preflight_memory_mb: float = Field(150.0, gt=0, le=4096, allow_inf_nan=False,
                                       description="hard ceiling on the memory one pre-flight may use")
    profiles_dir: str = Field("profiles", min_length=1, description=(
        "where named profiles (NAME.csv) are looked up; relative: to this file's folder"))
    campaigns_dir: str = Field("campaigns", min_length=1, description=(
        "where named campaigns (NAME.toml) are looked up; relative: to this file's folder"))
    min_steady_s: float = Field(30.0, gt=0, le=3600, allow_inf_nan=False,
                                description="shortest steady window (between the tapers) `bench play` "
                                            "accepts for a motion without a regular period: irregular seas, profiles")


class IterationConfig(_Model):
    """Identification and drive iteration (``bench identify``, ``bench play --iterate N``,
    ``controllers/drive_iteration.py``)."""

    gain: float = Field(0.8, gt=0, le=1, description="g of the drive update, 0 < g <= 1")
    regularisation: float = Field(0.01, gt=0, le=1, description=(
        "epsilon of the inverse H* / (|H|^2 + epsilon max|H|^2): caps the inverse at "
        "1 / (2 sqrt(epsilon) max|H|)"))
    band_share: float = Field(0.001, gt=0, lt=1, description=(
        "a drive is corrected where the target's PSD is at least this share of its peak"))
    min_coherence: float = Field(0.5, ge=0, lt=1, description=(
        "frequencies where the measured FRF's coherence is below this are not corrected"))
    identify_amplitude_pct: float = Field(5.0, gt=0, le=25, description=(
        "peak of each DOF's broadband identification motion, % of the Table 6 displacement "
        "envelope"))
    identify_duration_s: float = Field(120.0, ge=30, le=3600, description=(
        "identification motion's length, tapers included"))
    identify_f_min_hz: float = Field(0.05, gt=0, description="identification band, lower edge")
    identify_f_max_hz: float | None = Field(None, gt=0, description=(
        "identification band, upper edge (default: the band the loop follows, "
        "[loop] follow_band_fraction x rate_hz)"))
    identify_seed: int = Field(0, ge=0, lt=2 ** 32)


class OperatorConfig(_Model):
    """One named operator of the dashboard: a role and the sha256 of their token."""

    name: str = Field(pattern=r"^[A-Za-z][A-Za-z0-9_.@-]{0,63}$")
    role: Literal["viewer", "operator"] = "operator"
    token_sha256: str = Field(pattern=r"^[0-9a-f]{64}$",
                              description="hex sha256 of the token (`bench serve --hash-token`)")


def parse_origin(text: str) -> tuple[str, str, int]:
    """A web origin as a browser sends it, ``http(s)://HOST[:PORT]``, as (scheme, host,
    port), the port defaulting to the scheme's; ValueError naming what is wrong."""
    want = "wants http://HOST[:PORT] or https://HOST[:PORT], no path"
    try:
        parts = urlsplit(text.strip())
        port = parts.port
    except ValueError as err:
        raise ValueError(f"{text!r}: {err}; {want}") from None
    if parts.scheme not in ("http", "https") or not parts.hostname:
        raise ValueError(f"{text!r}: {want}")
    if parts.path not in ("", "/") or parts.query or parts.fragment or parts.username:
        raise ValueError(f"{text!r}: an origin has no path, query or user; {want}")
    return parts.scheme, parts.hostname, port or (443 if parts.scheme == "https" else 80)


class SecurityConfig(_Model):
    """Who may use the dashboard. Tokens are never stored, only their sha256."""

    operators: list[OperatorConfig] = Field(default_factory=list)
    token_file: str | None = Field(None, description="a file (mode 0600) of `NAME ROLE SHA256` lines")
    lease_timeout_s: float = Field(60.0, gt=0, le=3600, allow_inf_nan=False,
                                   description="the control lease lapses after this long without operator activity")
    public_origins: list[str] = Field(default_factory=list, description=(
        "the dashboard's addresses as browsers see them behind a reverse proxy, e.g. "
        "\"https://bench.lab\" (`bench serve --public-origin`): a page from exactly one of them "
        "may send commands, and its host is accepted in the Host header"))

    @field_validator("public_origins")
    @classmethod
    def _origins(cls, v: list[str]) -> list[str]:
        for text in v:
            parse_origin(text)
        return v


class BenchConfig(_Model):
    name: str = "seabench"
    simulated: bool = False
    buses: dict[str, BusConfig]
    devices: list[DeviceConfig]
    platform: PlatformConfig = Field(default_factory=PlatformConfig)
    loop: LoopConfig = Field(default_factory=LoopConfig)
    apc: ApcConfig = Field(default_factory=ApcConfig)
    compensation: CompensationConfig = Field(default_factory=CompensationConfig)
    sim: SimConfig = Field(default_factory=SimConfig)
    recording: RecordingConfig = Field(default_factory=RecordingConfig)
    limits: LimitsConfig = Field(default_factory=LimitsConfig)
    iteration: IterationConfig = Field(default_factory=IterationConfig)
    security: SecurityConfig = Field(default_factory=SecurityConfig)
    operator: str = "operator"

    # filled by load_config
    source: str = Field("", exclude=True)
    sha256: str = Field("", exclude=True)

    @model_validator(mode="after")
    def _cross_checks(self) -> "BenchConfig":
        self._check_ports()
        self._check_devices()
        self._check_roles()
        self._check_limits()
        self._check_rate()
        return self

    def _check_rate(self) -> None:
        """Each bus carries its drives' cycle (feedback read and speed write each) within a
        loop period: a faster rate only overruns every cycle (and a play lasts longer than
        asked), so it is refused with the rate the buses allow."""
        from seabench.drivers.asd_b2 import CYCLE_PDUS
        from seabench.drivers.rtu import LineSettings, transaction_s
        period_s = 1.0 / self.loop.rate_hz
        for name, bus in self.buses.items():
            drives = [d for d in self.devices if d.bus == name and d.kind == "asd-b2"
                      and (d.role in LEG_ROLES or d.role == "load")]
            if not drives:
                continue
            line = LineSettings(bus.baudrate, bus.parity, bus.stopbits)
            need_s = sum(transaction_s(line, fc, n, silence_s=(d.silence_ms or 0.0) / 1e3,
                                       response_delay_s=d.response_delay_ms / 1e3)
                         for d in drives for fc, _, n in CYCLE_PDUS)
            if need_s > period_s:
                raise _AtField(("loop", "rate_hz"), (
                    f"loop.rate_hz {self.loop.rate_hz:g} leaves {period_s * 1e3:.1f} ms per "
                    f"cycle, but bus {name} needs {need_s * 1e3:.1f} ms of wire time in each "
                    f"({', '.join(d.name for d in drives)}: a feedback read and a speed write "
                    f"each at {bus.baudrate} baud, with the drives' silence): at most "
                    f"{1.0 / need_s:.1f} Hz"))

    def _check_ports(self) -> None:
        """Two bus names on one port would hide a duplicate unit from the check below."""
        seen: dict[str, str] = {}
        for name, bus in self.buses.items():
            port = bus.port.split("?")[0]
            if port in seen:
                raise _AtField(("buses", name, "port"), f"buses.{name}: port {port} is already "
                               f"bus {seen[port]} (one bus per port)")
            seen[port] = name

    def _check_devices(self) -> None:
        names: set[str] = set()
        units: dict[tuple[str, int], str] = {}
        for i, d in enumerate(self.devices):
            if d.bus not in self.buses:
                raise _AtField(("devices", i, "bus"), f"devices[{i}] ({d.name}): bus {d.bus!r} "
                               f"is not defined (buses: {', '.join(self.buses)})")
            if d.name in names:
                raise _AtField(("devices", i, "name"), f"devices[{i}]: device name {d.name!r} used twice")
            names.add(d.name)
            key = (d.bus, d.unit)
            if key in units:
                raise _AtField(("devices", i, "unit"), f"devices[{i}] ({d.name}): unit {d.unit} "
                               f"on bus {d.bus} already used by {units[key]}")
            units[key] = d.name

    def _check_roles(self) -> None:
        """Each role of ROLES on a device of its kind, as often as ROLES says; no other role."""
        holders: dict[str, list[int]] = {role: [] for role in ROLES}
        for i, d in enumerate(self.devices):
            if not d.role:
                continue  # a device without a role is read (bench live) but not used by the loop
            at, who = ("devices", i, "role"), f"devices[{i}] ({d.name})"
            if d.role not in ROLES:
                raise _AtField(at, f"{who}: role {d.role!r} is not one of {ROLE_NAMES}")
            kind, _, most = ROLES[d.role]
            if d.kind != kind:
                raise _AtField(at, f"{who}: role {d.role!r} needs a {kind} device, not {d.kind}")
            if len(holders[d.role]) == most:
                first = holders[d.role][0]
                raise _AtField(at, f"{who}: role {d.role!r} is already devices[{first}] "
                               f"({self.devices[first].name}); one device per role")
            holders[d.role].append(i)
        missing = [role for role, (_, least, _) in ROLES.items() if len(holders[role]) < least]
        if missing:
            raise _AtField((), f"devices: no device has role {', '.join(missing)} "
                           f"(a bench needs leg1..leg6, load, attitude and laser once each)")

    def _check_limits(self) -> None:
        """Limits that only make sense against the platform and the drives."""
        stroke = self.platform.leg_stroke_mm
        if self.loop.following_error_limit_mm > stroke:
            raise _AtField(("loop", "following_error_limit_mm"), (
                f"loop.following_error_limit_mm {self.loop.following_error_limit_mm:g} must be at "
                f"most platform.leg_stroke_mm {stroke:g} (a larger one never trips)"))
        for i, d in enumerate(self.devices):
            if d.role in LEG_ROLES:
                o = d.options
                top_mm_s = o.max_speed_rpm / 60 * o.screw_lead_mm / o.gear_ratio
                if self.platform.leg_speed_max_mm_s > top_mm_s * (1 + 1e-9):
                    raise _AtField(("platform", "leg_speed_max_mm_s"), (
                        f"platform.leg_speed_max_mm_s {self.platform.leg_speed_max_mm_s:g} is more "
                        f"than devices[{i}] ({d.name}) can drive: {top_mm_s:g} mm/s at "
                        f"options.max_speed_rpm {o.max_speed_rpm:g}, screw_lead_mm "
                        f"{o.screw_lead_mm:g}, gear_ratio {o.gear_ratio:g}"))

    # -- lookups ------------------------------------------------------------------------
    def by_role(self, role: str) -> list[Any]:
        return [d for d in self.devices if d.role == role]

    def legs(self) -> list[AsdB2Device]:
        legs = sorted((d for d in self.devices if d.role.startswith("leg")), key=lambda d: d.role)
        return legs  # type: ignore[return-value]


class _AtField(ValueError):
    """A cross-check failure whose message names the field; ``loc`` finds its line."""

    def __init__(self, loc: tuple[Any, ...], message: str):
        super().__init__(message)
        self.loc = loc


def _line_of(text: str, loc: tuple[Any, ...]) -> int | None:
    """Best-effort line number of a pydantic error location in TOML text."""
    lines = text.splitlines()
    pos = 0
    prefix: list[str] = []
    found: int | None = None
    for part in loc:
        if isinstance(part, int):
            header = re.compile(r"^\s*\[\[\s*" + re.escape(".".join(prefix)) + r"\s*\]\]")
            hits = [i for i, ln in enumerate(lines) if header.match(ln)]
            if part < len(hits):
                pos = found = hits[part]
            continue
        key = re.escape(str(part))
        pat = re.compile(rf"^\s*(\[+\s*([\w.-]+\.)?\"?{key}\"?\s*\]+|\"?{key}\"?\s*=|.*\b{key}\s*=)")
        for i in range(pos, len(lines)):
            if pat.match(lines[i]):
                pos = found = i
                break
        prefix.append(str(part))
    return None if found is None else found + 1


def _describe(err: dict[str, Any]) -> str:
    if err["type"] == "value_error":  # a validator's own message, without pydantic's prefix
        return str(err["ctx"]["error"])
    msg = err["msg"]
    if "input" in err and not isinstance(err["input"], (dict, list)):
        msg += f" (got {err['input']!r})"
    return msg


def _first_problem(err: ValidationError) -> tuple[tuple[Any, ...], str, str]:
    """(location, dotted field, message) of the first error, with how many more there are.
    The field is empty when the message names it itself (a cross-check)."""
    first = err.errors()[0]
    more = f" (and {err.error_count() - 1} more problem(s))" if err.error_count() > 1 else ""
    cause = first.get("ctx", {}).get("error")
    if isinstance(cause, _AtField):
        return cause.loc, "", str(cause) + more
    loc = tuple(p for p in first["loc"] if not (isinstance(p, str) and p in DEVICE_KINDS))
    field = ".".join(str(p) if not isinstance(p, int) else f"[{p}]" for p in loc)
    return loc, field.replace(".[", "["), _describe(first) + more


def describe_validation_error(err: ValidationError) -> str:
    """One line for a pydantic error: ``field: message (got value)``, as config errors read."""
    _, field, message = _first_problem(err)
    return f"{field}: {message}" if field else message


def read_toml(text: str, source: str = "<string>") -> dict[str, Any]:
    """TOML text as a dict; ConfigError naming the file and the line when it does not parse
    (the configuration, campaign and sweep files all read this way)."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        m = re.search(r"line (\d+)", str(err))
        raise ConfigError(f"not valid TOML: {err}", file=source,
                          line=int(m.group(1)) if m else None) from None


def parse_config(text: str, source: str = "<string>") -> BenchConfig:
    """Validate TOML text; raises ConfigError naming file, line, field, value and limits."""
    data = read_toml(text, source)
    try:
        cfg = BenchConfig.model_validate(data)
    except ValidationError as err:
        loc, field, message = _first_problem(err)
        raise ConfigError(message, file=source, field=field, line=_line_of(text, loc)) from None
    cfg.source = source
    cfg.sha256 = hashlib.sha256(text.encode()).hexdigest()
    return cfg


def load_config(path: str | Path | None = None) -> BenchConfig:
    """Read and validate a bench TOML (default: ``default_config_path()``); its relative
    folders and files are taken from the file's own folder (``resolve_paths``). Raises
    ConfigError naming the file, line and field."""
    path = Path(path) if path else default_config_path()
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(f"cannot read: {err.strerror}", file=str(path)) from None
    except UnicodeDecodeError as err:
        raise ConfigError(f"not UTF-8 text: byte 0x{err.object[err.start]:02X} at offset "
                          f"{err.start}", file=str(path)) from None
    return resolve_paths(parse_config(text, str(path)), path)


# -- the bench folder ------------------------------------------------------------------------
# A bench folder holds bench.toml, campaigns/ and runs/ (``bench init DIR``). Every command run
# in it (or with ``bench --bench-dir DIR``, which starts the command in DIR) takes its
# bench.toml as the default configuration; relative folders in a bench TOML are that file's
# folder's, as mkdocs takes docs_dir from mkdocs.yml's folder, so a command started anywhere
# records into the same runs/. The packaged configurations are templates with no folder of
# their own: theirs are the working directory's, which keeps a checkout a bench folder
# (config/bench.sim.toml, campaigns/, runs/) and keeps runs out of site-packages.

def bench_folder(where: str | Path | None = None) -> Path | None:
    """``where`` (default: the working directory) if it holds a bench.toml, else None."""
    folder = Path.cwd() if where is None else Path(where)
    return folder if (folder / BENCH_FILE).is_file() else None


def default_config_path() -> Path:
    """The bench folder's bench.toml when the working directory is one, else the packaged
    simulated bench (``DEFAULT_CONFIG``)."""
    folder = bench_folder()
    return folder / BENCH_FILE if folder is not None else DEFAULT_CONFIG


def resolve_paths(cfg: BenchConfig, path: str | Path) -> BenchConfig:
    """Make the relative folders and files of ``cfg`` (``[recording] directory``, ``[limits]
    profiles_dir`` and ``campaigns_dir``, ``[security] token_file``), read from ``path``,
    absolute against that file's folder. A packaged configuration (in ``CONFIG_DIR``) keeps
    them relative: to the working directory, as before bench folders."""
    if Path(path).resolve().parent == CONFIG_DIR:
        return cfg
    base = Path(os.path.abspath(path)).parent

    def anchored(value: str) -> str:
        p = Path(value).expanduser()  # ~ is the user's home, as in a shell
        return str(p if p.is_absolute() else base / p)
    cfg.recording.directory = anchored(cfg.recording.directory)
    cfg.limits.profiles_dir = anchored(cfg.limits.profiles_dir)
    cfg.limits.campaigns_dir = anchored(cfg.limits.campaigns_dir)
    if cfg.security.token_file:
        cfg.security.token_file = anchored(cfg.security.token_file)
    return cfg


def campaign_folders(campaigns_dir: str | os.PathLike) -> list[Path]:
    """Where a campaign's NAME is looked up, in order: the bench's ``[limits] campaigns_dir``,
    then the campaigns shipped with seabench (``PACKAGED_CAMPAIGNS``), so a bench started
    outside a bench folder still offers table7 and lifting_stages."""
    folders = [Path(campaigns_dir)]
    if PACKAGED_CAMPAIGNS.is_dir() and (not folders[0].is_dir() or
                                        folders[0].resolve() != PACKAGED_CAMPAIGNS.resolve()):
        folders.append(PACKAGED_CAMPAIGNS)
    return folders


def campaign_names(campaigns_dir: str | os.PathLike) -> list[str]:
    """Every campaign name ``find_campaign`` knows, sorted."""
    return sorted({p.stem for folder in campaign_folders(campaigns_dir) if folder.is_dir()
                   for p in folder.glob("*.toml") if CAMPAIGN_NAME.fullmatch(p.stem)})


def find_campaign(name: str, campaigns_dir: str | os.PathLike) -> Path:
    """The file of the campaign NAME (a name only: no path reaches a file outside the
    campaign folders); raises ConfigError naming the folder and the campaigns there are."""
    if not CAMPAIGN_NAME.fullmatch(name or ""):
        raise ConfigError(f"{name!r} is not a campaign name (letters, digits, _ and -; no "
                          "path)", field="campaign")
    for folder in campaign_folders(campaigns_dir):
        if (path := folder / f"{name}.toml").is_file():
            return path
    raise ConfigError(f"no campaign {name!r} in {Path(campaigns_dir)} nor among those shipped "
                      f"with seabench (have: {', '.join(campaign_names(campaigns_dir)) or 'none'})",
                      field="campaign")


def campaign_file(arg: str, limits: LimitsConfig) -> Path:
    """The campaign a command line names: a file (``campaigns/table7.toml``), or the NAME of
    one (``table7``) looked up by ``find_campaign``."""
    path = Path(arg)
    if path.suffix == ".toml" or path.exists() or not CAMPAIGN_NAME.fullmatch(arg):
        return path
    return find_campaign(arg, limits.campaigns_dir)