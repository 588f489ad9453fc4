"""Delta ASD-B2 servo drive over RS-485 Modbus RTU, in speed mode driven purely over Modbus.

Facts and their confidence marks come from docs/devices.md, "Delta ASD-B2". Everything
marked [I] (inferred) or [U] (unknown) there is a field of ``AsdB2Options`` with the documented
value as default; verify those on the bench before trusting them.

Addressing: parameter Pg-ii lives at ``g*0x100 + ii*2`` and occupies two addresses; 32-bit
values are low word first. A read may cover at most 10 words, and the drive needs 10 ms of
bus silence before a request (``device_settings`` sets both on the link).
"""
from __future__ import annotations

import functools

import asyncio
import logging
import math
import re
from dataclasses import dataclass
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from . import rtu
from .errors import DeviceError
from .link import Channel, Commissioned, DeviceSettings
from .registers import RawBlock, Reg, RegisterMap

log = logging.getLogger(__name__)

_PARAM = re.compile(r"^P([0-7])-(\d{2})$")


def param_address(name: str) -> int:
    """``"P3-00"`` → 0x0300. Raises ValueError for a malformed name."""
    m = _PARAM.match(name.strip().upper())
    if not m:
        raise ValueError(f"ASD-B2 parameter {name!r}: expected P<group 0-7>-<index 00-99>, "
                         f"e.g. P3-00")
    return int(m[1]) * 0x100 + int(m[2]) * 2


def param_name(address: int) -> str:
    """0x0112 → ``"P1-09"`` (the odd address of a pair names the same parameter)."""
    return f"P{address >> 8}-{(address & 0xFF) // 2:02d}"


def _p(name: str, dtype: str = "u16", **kw) -> Reg:
    return Reg(param_address(name), dtype, word_order="little", doc=name, **kw)


class AsdB2Map(RegisterMap):
    """The parameters seabench uses. Attribute names say what; ``param()`` finds by Pg-ii."""

    alarm_code = _p("P0-01", writable=True)  # writable only for the [U] reset-by-write method
    monitor_1 = _p("P0-09", "i32")  # CM1..CM5, content chosen by P0-17..P0-21
    monitor_2 = _p("P0-10", "i32")
    monitor_3 = _p("P0-11", "i32")
    monitor_4 = _p("P0-12", "i32")
    monitor_5 = _p("P0-13", "i32")
    monitor_select_1 = _p("P0-17", writable=True)
    monitor_select_2 = _p("P0-18", writable=True)
    monitor_select_3 = _p("P0-19", writable=True)
    monitor_select_4 = _p("P0-20", writable=True)
    monitor_select_5 = _p("P0-21", writable=True)
    servo_status = _p("P0-46")  # SVSTS: bit0 SRDY, bit1 SON, bit6 ALRM [C]; others [I]
    control_mode = _p("P1-01", writable=True)
    speed_cmd_1 = _p("P1-09", "i32", scale=0.1, unit="rpm", writable=True,
                     minimum=-6000, maximum=6000)  # range ±60000 x 0.1 rpm [I]
    speed_cmd_2 = _p("P1-10", "i32", scale=0.1, unit="rpm", writable=True,
                     minimum=-6000, maximum=6000)
    speed_cmd_3 = _p("P1-11", "i32", scale=0.1, unit="rpm", writable=True,
                     minimum=-6000, maximum=6000)
    egear_num = _p("P1-44", "u32", writable=True)  # PUU = pulses * P1-45 / P1-44
    egear_den = _p("P1-45", "u32", writable=True)
    position_gain = _p("P2-00", writable=True)  # KPP; the manual's FC03/FC06 examples use it
    di1_function = _p("P2-10", writable=True)
    di2_function = _p("P2-11", writable=True)
    di3_function = _p("P2-12", writable=True)
    di4_function = _p("P2-13", writable=True)
    di5_function = _p("P2-14", writable=True)
    di6_function = _p("P2-15", writable=True)
    di7_function = _p("P2-16", writable=True)
    di8_function = _p("P2-17", writable=True)
    param_inhibit = _p("P2-30", writable=True)  # INH: 5 = writes stay in RAM
    di9_function = _p("P2-36", writable=True)
    comm_address = _p("P3-00", writable=True)
    comm_baud = _p("P3-01", writable=True)
    comm_protocol = _p("P3-02", writable=True)
    comm_fault_mode = _p("P3-03", writable=True)
    comm_watchdog = _p("P3-04", writable=True)
    comm_mechanism = _p("P3-05", writable=True)
    di_software_mask = _p("P3-06", writable=True)
    response_delay = _p("P3-07", writable=True)
    di_software_state = _p("P4-07", writable=True)

    @classmethod
    def param(cls, name: str) -> Reg:
        """The Reg of parameter ``name`` (e.g. ``"P1-09"``); KeyError when not in the map."""
        address = param_address(name)
        for reg in cls.registers().values():
            if reg.address == address:
                return reg
        raise KeyError(f"ASD-B2 parameter {name} (0x{address:04X}) is not in AsdB2Map")


M = AsdB2Map
MONITOR_BLOCK = (M.monitor_1.address, 10)  # P0-09..P0-13 in one FC03, the 10-word maximum
#: what the loop sends each drive every cycle, (function, address, words): the feedback read
#: and the speed command (P1-09, int32, one FC16)
CYCLE_PDUS = ((rtu.READ_HOLDING, *MONITOR_BLOCK), (rtu.WRITE_MULTIPLE, M.speed_cmd_1.address, 2))
_MONITOR_RAWS = RawBlock(M.monitor_1, 5)   # CM1..CM5: five i32, low word first
MONITOR_SELECTS = [M.monitor_select_1, M.monitor_select_2, M.monitor_select_3,
                   M.monitor_select_4, M.monitor_select_5]
RAM_ONLY = 5  # P2-30 value

#: DI function codes (P2-10..P2-17, P2-36 low byte); high byte 0x01 = a-contact (normally open).
A_CONTACT = 0x0100
DI_SON, DI_ARST, DI_SPD0, DI_SPD1 = 0x01, 0x02, 0x14, 0x15  # SON/SPD0/SPD1 [C], ARST [I]


def di_function_param(di: int) -> str:
    """DI1..DI8 → P2-10..P2-17, DI9 → P2-36."""
    if not 1 <= di <= 9:
        raise ValueError(f"DI{di}: the ASD-B2 has DI1..DI9")
    return "P2-36" if di == 9 else f"P2-{9 + di:02d}"


#: Monitor codes for P0-17..P0-21 → (feedback field, scale to that field's unit).
#: Codes 0-13 [C] (B2M p.7-106); 54 torque feedback 0.1 % [C via ESP]; mapping choice [I].
MONITOR_CODES: dict[int, tuple[str, float]] = {
    0: ("position_puu", 1.0), 1: ("position_cmd_puu", 1.0), 2: ("following_error_puu", 1.0),
    3: ("position_pulses", 1.0), 7: ("speed_rpm", 0.1), 9: ("speed_cmd_rpm", 1.0),
    11: ("torque_pct", 1.0), 12: ("load_pct", 1.0), 13: ("peak_load_pct", 1.0),
    54: ("torque_pct", 0.1),
}

#: P0-01 alarm numbers. Meanings from the Delta ASDA-B2 manual ch.10 as recalled, not
#: retrieved for this firmware: all [I] (docs/devices.md, "ASD-B2 units and alarms").
ALARMS: dict[int, str] = {
    0: "no alarm", 1: "overcurrent", 2: "overvoltage", 3: "undervoltage",
    4: "motor combination error", 5: "regeneration error", 6: "overload", 7: "overspeed",
    8: "abnormal pulse command", 9: "excessive position deviation", 11: "encoder error",
    12: "adjustment error", 13: "emergency stop activated", 14: "reverse inhibit limit",
    15: "forward inhibit limit", 16: "IGBT over-temperature", 17: "abnormal EEPROM",
    18: "abnormal encoder signal output", 19: "serial communication error",
    20: "serial communication time out", 22: "main circuit power lacks a phase",
    23: "early overload warning", 24: "encoder initial magnetic field error",
    30: "motor protection error", 31: "U,V,W wiring error",
}
AL_REVERSE_LIMIT, AL_FORWARD_LIMIT, AL_COMM_TIMEOUT = 14, 15, 20


def alarm_meaning(code: int) -> str:
    return ALARMS.get(code, "unknown alarm (see ASDA-B2 manual ch.10)")


class AsdB2Options(BaseModel):
    """Per-drive settings. Values marked [I]/[U] in docs/devices.md are configurable here."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)  # TOML has inf/nan literals

    screw_lead_mm: float = Field(10.0, gt=0, le=100, description="cylinder screw lead per screw rev")
    gear_ratio: float = Field(1.0, gt=0, le=100, description="motor revs per screw rev (belt/gearbox)")
    puu_per_rev: int = Field(100_000, gt=0, le=2**31 - 1, description=(
        "PUU per motor rev after E-gear P1-44/P1-45 [I]; monitor code 0 is a signed 32-bit count"))
    max_speed_rpm: float = Field(3000.0, gt=0, le=6000)
    invert: bool = Field(False, description="positive speed retracts the cylinder")
    control_mode: int = Field(0x0004, ge=0, le=0xFFFF, description="P1-01: 0x0004 Sz (internal speed) [I]")
    di_son: int = Field(1, ge=1, le=9, description="DI number carrying SON")
    di_spd0: int = Field(3, ge=1, le=9)
    di_spd1: int = Field(4, ge=1, le=9)
    monitor_codes: tuple[int, int, int, int, int] = Field(
        (0, 7, 11, 12, 2), description="P0-17..P0-21: pos PUU, speed 0.1 rpm, torque cmd %, avg load %, pos error PUU [I]")
    comm_fault_stop: int = Field(1, ge=0, le=1, description="P3-03: 1 = fault & stop on comm loss [I]")
    comm_watchdog: int = Field(1, ge=0, le=20, description="P3-04 raw value (ASDA-A: seconds; unit on B2 unconfirmed) [I]")
    # added with the driver
    di_arst: int | None = Field(5, ge=1, le=9, description="DI carrying ARST (code 0x02 [I]; factory DI5 [I]); None = none")
    alarm_reset: Literal["arst_di", "write_p0_01"] = Field(
        "arst_di", description="pulse the ARST DI via P4-07 [I], or write 0 to P0-01 [U]")
    arst_pulse_s: float = Field(0.02, gt=0, le=1.0, description="ARST pulse width [I]")
    alarm_code_hex: bool = Field(False, description="P0-01 holds the AL number as hex digits (0x20 = AL020) instead of decimal 20 [I]")

    @model_validator(mode="after")
    def _distinct_dis(self) -> "AsdB2Options":
        dis = [d for d in (self.di_son, self.di_spd0, self.di_spd1, self.di_arst) if d]
        if len(set(dis)) != len(dis):
            raise ValueError(f"di_son/di_spd0/di_spd1/di_arst must be distinct DIs (got {dis})")
        bad = [c for c in self.monitor_codes if c not in MONITOR_CODES]
        if bad:
            raise ValueError(f"monitor_codes {bad} not decodable (known: {sorted(MONITOR_CODES)})")
        return self


@dataclass(frozen=True)
class Screw:
    """Motor ↔ cylinder kinematics: ball screw of ``lead_mm`` behind a ``gear_ratio`` reduction,
    positions counted in PUU (``puu_per_rev`` per motor rev). ``invert`` flips the sign so that
    positive mm is always extension."""

    lead_mm: float
    gear_ratio: float
    puu_per_rev: float
    invert: bool = False

    @classmethod
    def of(cls, o: AsdB2Options) -> "Screw":
        return cls(o.screw_lead_mm, o.gear_ratio, o.puu_per_rev, o.invert)

    @functools.cached_property
    def mm_per_rev(self) -> float:
        """Signed cylinder travel per motor revolution."""
        return (-1.0 if self.invert else 1.0) * self.lead_mm / self.gear_ratio

    def puu_to_mm(self, puu: float) -> float:
        return puu / self.puu_per_rev * self.mm_per_rev

    def mm_to_puu(self, mm: float) -> float:
        return mm / self.mm_per_rev * self.puu_per_rev

    def rpm_to_mm_s(self, rpm: float) -> float:
        return rpm / 60.0 * self.mm_per_rev

    def mm_s_to_rpm(self, mm_s: float) -> float:
        return mm_s / self.mm_per_rev * 60.0


@dataclass(frozen=True)
class AsdB2Feedback:
    """One P0-09..P0-13 block read, decoded. A field is None when no monitor selects it.

    Positions count from the drive's PUU origin (power-up with an incremental encoder), not
    from the cylinder's end stop: homing is the runtime's job. Positive mm = extension.
    """

    position_puu: int | None = None
    position_mm: float | None = None
    speed_rpm: float | None = None
    speed_mm_s: float | None = None
    torque_pct: float | None = None
    load_pct: float | None = None
    following_error_puu: int | None = None
    following_error_mm: float | None = None
    raw: tuple[int, ...] = ()  # the five monitor values in device units
    t_s: float | None = None   # loop time the reply arrived


@dataclass(frozen=True)
class DriveReading:
    """``AsdB2.read()``: the drive's feedback and its alarm, in boundary units. A feedback
    field is None when no monitor selects it (``AsdB2Options.monitor_codes``); positions
    count from the drive's PUU origin, positive mm = extension."""

    position_mm: float | None
    speed_mm_s: float | None
    speed_rpm: float | None
    torque_pct: float | None
    load_pct: float | None
    following_error_mm: float | None
    alarm_code: int            # P0-01 as the alarm number; 0 when healthy
    alarm: str                 # its meaning ("no alarm" when healthy)
    t_s: float | None = None   # loop time the feedback reply arrived


def decode_feedback(words: list[int], codes: tuple[int, ...], screw: Screw,
                    t_s: float | None = None) -> AsdB2Feedback:
    """Decode the 10 words of P0-09..P0-13 given the selected monitor codes."""
    raw = _MONITOR_RAWS.decode(words)
    f: dict[str, float | int] = {}
    for code, value in zip(codes, raw):
        field, scale = MONITOR_CODES[code]
        f[field] = value if scale == 1.0 else value * scale
    out = {k: v for k, v in f.items() if k in AsdB2Feedback.__dataclass_fields__}
    if "position_puu" in out:
        out["position_mm"] = screw.puu_to_mm(out["position_puu"])
    if "speed_rpm" in out:
        out["speed_mm_s"] = screw.rpm_to_mm_s(out["speed_rpm"])
    if "following_error_puu" in out:
        out["following_error_mm"] = screw.puu_to_mm(out["following_error_puu"])
    return AsdB2Feedback(raw=raw, t_s=t_s, **out)


def device_settings(name: str, unit: int, **kw) -> DeviceSettings:
    """Link settings the ASD-B2 needs: 10 ms silence [C], 10-word reads and writes [C]."""
    kw.setdefault("silence_s", 0.010)
    kw.setdefault("max_read_words", 10)
    kw.setdefault("max_write_words", 10)
    return DeviceSettings(name=name, unit=unit, kind="ASD-B2", **kw)


def di_functions(o: AsdB2Options) -> list[tuple[int, int]]:
    """(DI number, function code) pairs the driver maps and drives from software."""
    pairs = [(o.di_son, DI_SON), (o.di_spd0, DI_SPD0), (o.di_spd1, DI_SPD1)]
    return pairs + ([(o.di_arst, DI_ARST)] if o.di_arst else [])


# ---------------------------------------------------------------------------------------
# The driver


class CommissioningError(DeviceError):
    """A parameter written at connect reads back another value."""


class AsdB2(Commissioned):
    """One ASD-B2 on a ``Channel``. Speeds at the boundary in rpm or mm/s, positions in mm.

    Transport failures raise ``DeviceTimeout`` / ``BadFrame`` / ``DeviceRejected`` (from the
    link, naming bus, unit, device and parameter); out-of-range commands raise ValueError.
    ``commissioned`` is true from a ``connect()`` whose settings read back until the link
    reopens or ``forget_commissioning()``: no cyclic write may go to the drive otherwise.
    """

    kind = "ASD-B2"

    def __init__(self, channel: Channel, options: AsdB2Options | None = None):
        self.channel = channel
        self.options = options or AsdB2Options()
        self.screw = Screw.of(self.options)
        self.alarm: int | None = None      # last alarm number read
        #: P0-01 and P0-46 as the last ``connect()`` found them, before it wrote anything
        self.alarm_at_connect = 0
        self.status_at_connect = 0
        #: P2-30 was already 5 at connect: the drive kept this session's RAM settings (False
        #: after a power cycle, when its PUU origin also moved to where it stood at power-up)
        self.settings_kept = False
        self.servo_enabled = False         # what we last commanded on SON
        self.connected = False
        #: P3-04 holds ``options.comm_watchdog`` (``arm_watchdog``), not 0 (``connect``,
        #: ``disarm_watchdog``): what ``verify`` expects to read back
        self.watchdog_armed = False

    # -- register access ------------------------------------------------------------------
    async def _write(self, reg: Reg, raw: int) -> None:
        # 32-bit parameters go as one FC10 so the drive never sees a half-written value.
        words = reg.raw_to_words(raw)
        await self.channel.write(reg.address, words, name=param_name(reg.address),
                                 single=len(words) == 1)

    async def _read(self, reg: Reg) -> int:
        words = await self.channel.read(reg.address, reg.words, name=param_name(reg.address))
        return int(reg.words_to_raw(words))

    def _where(self, reg: Reg) -> str:
        return str(self.channel.where(reg.address, param_name(reg.address)))

    # -- DI state in P4-07 ----------------------------------------------------------------
    @property
    def di_mask(self) -> int:
        """P3-06: the DIs that come from software (P4-07) instead of CN1."""
        return sum(1 << (di - 1) for di, _ in di_functions(self.options))

    def _di_state(self, *, son: bool, arst: bool = False) -> int:
        # SPD1:SPD0 = 0:1 selects the internal speed command P1-09.
        o = self.options
        state = 1 << (o.di_spd0 - 1)
        if son:
            state |= 1 << (o.di_son - 1)
        if arst and o.di_arst:
            state |= 1 << (o.di_arst - 1)
        return state

    # -- lifecycle ------------------------------------------------------------------------
    async def connect(self) -> None:
        """Check the drive answers, record its alarm and status, configure it for speed mode
        over Modbus and read every setting back; then ``commissioned`` is true.

        P2-30=5 goes first, so none of the writes below (nor any cyclic write later) reaches
        the EEPROM. P4-07 is pre-loaded with SON=0 before P3-06 hands the DIs to software, so
        switching the mask cannot enable the servo. The comm watchdog is left disarmed
        (P3-04 = 0, P3-03 set): the drives of one bus are commissioned in turn, which on a slow
        bus outlasts the watchdog, so the one who starts feeding the drive arms it
        (``arm_watchdog``; the runtime does before its first cycle). Raises the link's
        DeviceError subclasses, and ``CommissioningError`` naming the parameter when a
        read-back differs.
        """
        self.forget_commissioning()
        self.watchdog_armed = False
        code, meaning = await self.read_alarm()
        self.alarm_at_connect = code
        self.status_at_connect = await self._read(M.servo_status)
        self.settings_kept = await self._read(M.param_inhibit) == RAM_ONLY
        if code:
            log.info("%s: drive reports AL%03d (%s)", self._where(M.alarm_code), code, meaning)
        for reg, value in self._session_settings():
            await self._write(reg, value)
        self.servo_enabled = False
        await self.verify()
        self.connected = True
        self.mark_commissioned()

    async def verify(self) -> None:
        """Read back every setting ``connect()`` wrote (not P1-09, the running command, nor
        P4-07, which reads back CN1's levels too). Raises ``CommissioningError`` naming the
        first parameter that differs (P2-30 first: a power cycle resets it)."""
        for reg, value in self._session_settings():
            if reg not in (M.speed_cmd_1, M.di_software_state):
                await self._check(reg, value)

    def _session_settings(self) -> list[tuple[Reg, int]]:
        """(parameter, value) the bench needs in RAM for a session, in the order written."""
        o = self.options
        out = [(M.param_inhibit, RAM_ONLY), (M.speed_cmd_1, 0)]
        out += list(zip(MONITOR_SELECTS, o.monitor_codes))
        out += [(M.param(di_function_param(di)), A_CONTACT | function)
                for di, function in di_functions(o)]
        return out + [(M.di_software_state, self._di_state(son=False)),
                      (M.di_software_mask, self.di_mask), (M.control_mode, o.control_mode),
                      (M.comm_fault_mode, o.comm_fault_stop),
                      (M.comm_watchdog, o.comm_watchdog if self.watchdog_armed else 0)]

    async def _check(self, reg: Reg, value: int) -> None:
        got = await self._read(reg)
        if got != value:
            raise CommissioningError(self.channel.where(reg.address, param_name(reg.address)),
                                     f"wrote {value} (0x{value:04X}), read back {got} "
                                     f"(0x{got:04X})")

    async def arm_watchdog(self) -> None:
        """P3-04 = ``options.comm_watchdog`` (RAM only), read back: from now on the drive
        faults (AL020, with P3-03 = 1) when nothing reaches it for that long, so call this
        only when something polls it at least that often. Raises ``CommissioningError``
        when the read-back differs."""
        await self._write(M.comm_watchdog, self.options.comm_watchdog)
        self.watchdog_armed = True
        await self._check(M.comm_watchdog, self.options.comm_watchdog)

    async def disarm_watchdog(self) -> None:
        """P3-04 = 0: the session ends cleanly, so the drive must not latch AL020 (comm time
        out) once the bench stops polling it. RAM only (P2-30 = 5 stays in force)."""
        await self._write(M.comm_watchdog, 0)
        self.watchdog_armed = False

    async def servo_on(self) -> None:
        """SON=1 through P4-07 (SPD0=1 keeps P1-09 selected)."""
        await self._write(M.di_software_state, self._di_state(son=True))
        self.servo_enabled = True

    async def servo_off(self) -> None:
        await self._write(M.di_software_state, self._di_state(son=False))
        self.servo_enabled = False

    async def stop(self) -> None:
        """Zero speed, then servo off."""
        await self.set_speed_rpm(0.0)
        await self.servo_off()

    # -- commands -------------------------------------------------------------------------
    async def set_speed_rpm(self, rpm: float, *, clamp: bool = False) -> float:
        """Write P1-09 (int32, 0.1 rpm, both words in one FC10). Returns the rpm written.

        Raises ValueError naming P1-09 and the allowed ±max_speed_rpm when ``rpm`` is beyond
        it, unless ``clamp`` (then it saturates), and always for a non-finite value.
        """
        limit = self.options.max_speed_rpm
        if not math.isfinite(rpm):
            raise ValueError(f"{self._where(M.speed_cmd_1)}: speed {rpm} rpm is not finite")
        if abs(rpm) > limit * (1 + 1e-9):  # tolerance: mm/s -> rpm conversions round
            if not clamp:
                raise ValueError(f"{self._where(M.speed_cmd_1)}: speed {rpm:g} rpm outside "
                                 f"±{limit:g} rpm (options.max_speed_rpm)")
        if abs(rpm) > limit:
            rpm = math.copysign(limit, rpm)
        raw = int(round(rpm * 10))
        await self._write(M.speed_cmd_1, raw)
        return raw / 10

    async def set_speed_mm_s(self, speed_mm_s: float, *, clamp: bool = False) -> float:
        """Cylinder speed (positive = extension). Returns the mm/s actually commanded; raises
        like ``set_speed_rpm``."""
        rpm = await self.set_speed_rpm(self.screw.mm_s_to_rpm(speed_mm_s), clamp=clamp)
        return self.screw.rpm_to_mm_s(rpm)

    # -- feedback -------------------------------------------------------------------------
    async def read_feedback(self) -> AsdB2Feedback:
        """One FC03 of P0-09..P0-13 (10 words), decoded per ``options.monitor_codes``."""
        start, count = MONITOR_BLOCK
        words = await self.channel.read(start, count, name="P0-09..P0-13")
        return decode_feedback(words, self.options.monitor_codes, self.screw,
                               asyncio.get_running_loop().time())

    async def read(self) -> DriveReading:
        """One reading: ``read_feedback()`` (FC03 P0-09..P0-13) then ``read_alarm()`` (FC03
        P0-01), two transactions. The runtime reads the two apart (feedback every cycle, the
        alarm between); this is for scripts, ``bench live`` and scans. Raises DeviceTimeout,
        BadFrame or DeviceRejected."""
        fb = await self.read_feedback()
        code, meaning = await self.read_alarm()
        return DriveReading(position_mm=fb.position_mm, speed_mm_s=fb.speed_mm_s,
                            speed_rpm=fb.speed_rpm, torque_pct=fb.torque_pct,
                            load_pct=fb.load_pct, following_error_mm=fb.following_error_mm,
                            alarm_code=code, alarm=meaning, t_s=fb.t_s)

    async def read_alarm(self) -> tuple[int, str]:
        """(alarm number, meaning) from P0-01; (0, "no alarm") when healthy."""
        raw = await self._read(M.alarm_code)
        code = raw
        if self.options.alarm_code_hex:
            digits = f"{raw:X}"
            code = int(digits) if digits.isdigit() else raw  # e.g. 0x1A: no decimal reading
        self.alarm = code
        return code, alarm_meaning(code)

    async def reset_alarm(self) -> tuple[int, str]:
        """Clear the alarm by ``options.alarm_reset`` and return the alarm read afterwards.

        SON is dropped with the reset, so a drive whose alarm clears does not re-enable the
        servo on its own; call ``servo_on()`` again. Raises ValueError when the ARST
        method is configured without ``di_arst``.
        """
        o = self.options
        if o.alarm_reset == "write_p0_01":
            await self.servo_off()  # SON=0 first, so a cleared alarm cannot restart the motor
            await self._write(M.alarm_code, 0)
        else:
            if not o.di_arst:
                raise ValueError(f"{self._where(M.di_software_state)}: alarm_reset='arst_di' "
                                 f"needs options.di_arst")
            await self._write(M.di_software_state, self._di_state(son=False, arst=True))
            await asyncio.sleep(o.arst_pulse_s)
            await self._write(M.di_software_state, self._di_state(son=False))
        self.servo_enabled = False
        return await self.read_alarm()

    async def describe(self) -> dict[str, object]:
        """A short summary for a bus scan."""
        code, meaning = await self.read_alarm()
        status = await self._read(M.servo_status)
        return {
            "kind": self.kind, "alarm": f"AL{code:03d} {meaning}",
            "control_mode": f"0x{await self._read(M.control_mode):04X}",
            "address": await self._read(M.comm_address),
            "servo_on": bool(status & 0x2),
            "speed_cmd_rpm": await self._read(M.speed_cmd_1) / 10,
        }


# ---------------------------------------------------------------------------------------
# Commissioning: a plan of writes that can be printed (dry run) before it is applied

BAUD_CODES = {4800: 0, 9600: 1, 19200: 2, 38400: 3, 57600: 4, 115200: 5}
PROTOCOL_CODES = {"8N2": 6, "8E1": 7, "8O1": 8}  # the RTU codes of P3-02 [C]


@dataclass(frozen=True)
class PlannedWrite:
    parameter: str
    address: int
    value: int
    description: str
    unit: int = 0  # the unit the write is addressed to


def commissioning_plan(current_unit: int, new_unit: int, baud: int, protocol: str = "8N2",
                       options: AsdB2Options | None = None) -> list[PlannedWrite]:
    """The writes that commission a drive (factory: unit 0x7F at 38400 8N2) for the bench.

    The values are saved to EEPROM (P2-30=0 first) because P3-00..P3-02 only take effect
    after a power cycle. P3-01 and P3-02 carry the RS-485 setting in nibble Y and the RS-232
    setting in nibble X (``0x00YX``); both are set the same. Raises ValueError naming the
    parameter when a value is not allowed.
    """
    o = options or AsdB2Options()
    if not (1 <= current_unit <= 0x7F or current_unit == 0xFF):
        raise ValueError(f"P3-00: current unit {current_unit} not 1..127 or 0xFF")
    if not 1 <= new_unit <= 0x7F:
        raise ValueError(f"P3-00: new unit {new_unit} outside 1..127")
    if baud not in BAUD_CODES:
        raise ValueError(f"P3-01: baud {baud} not one of {sorted(BAUD_CODES)}")
    if protocol.upper() not in PROTOCOL_CODES:
        raise ValueError(f"P3-02: protocol {protocol!r} not one of {sorted(PROTOCOL_CODES)}")
    b, p = BAUD_CODES[baud], PROTOCOL_CODES[protocol.upper()]
    plan = [("P2-30", 0, "save the writes below to EEPROM (undo a RAM-only P2-30=5)"),
            ("P3-05", 0, "RS-232 port via Modbus, not ASDA-Soft (factory 1)"),
            ("P1-01", o.control_mode, "control mode (may need a power cycle) [I]")]
    for di, function in di_functions(o):
        plan.append((di_function_param(di), A_CONTACT | function,
                     f"DI{di} = function 0x{function:02X}, a-contact"))
    plan += [("P3-02", (p << 4) | p, f"Modbus RTU {protocol.upper()} on RS-485 and RS-232"),
             ("P3-01", (b << 4) | b, f"{baud} baud on RS-485 and RS-232 (after power cycle)"),
             ("P3-00", new_unit, f"unit {new_unit} (after power cycle)")]
    return [PlannedWrite(n, param_address(n), v, d, current_unit) for n, v, d in plan]


async def apply_plan(channel: Channel, plan: list[PlannedWrite], *,
                     verify: bool = True) -> None:
    """Apply ``plan`` with FC06 writes, reading each back when ``verify``.

    Raises ValueError when the plan is for another unit or a read-back differs, and the
    link's DeviceError subclasses for transport failures.
    """
    for w in plan:
        if w.unit != channel.unit:
            raise ValueError(f"{channel.where(w.address, w.parameter)}: plan is for unit "
                             f"{w.unit}")
        await channel.write(w.address, [w.value], name=w.parameter)
        if verify:
            got = (await channel.read(w.address, 1, name=w.parameter))[0]
            if got != w.value:
                raise ValueError(f"{channel.where(w.address, w.parameter)}: wrote "
                                 f"0x{w.value:04X}, read back 0x{got:04X}")
