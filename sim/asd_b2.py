"""Simulated Delta ASD-B2 drive with its motor, ball screw and cylinder end stops.

Serves the parameter image of ``sim.manuals`` (B2_PARAMS: addresses, defaults, write ranges,
transcribed from the ASDA-B2 manual, not from ``drivers.asd_b2``) with the drive's quirks
(docs/devices.md, "Delta ASD-B2"): 10-word reads and writes, 10 ms silence, the 0xFF wildcard
address, P3-00..P3-02 latched only at power-up, P2-30=5 keeping writes out of the EEPROM
(``eeprom_writes`` counts the ones that were not), P3-06/P4-07 lost at power-off, writes
outside a parameter's range refused with exception 03, and SON/SPD0/SPD1/ARST read from
whichever DIs P2-10..P2-17/P2-36 assign them.

Physics (``step(dt)``, dt in seconds): the drive's speed loop is a first-order lag of time
constant ``speed_tau_s`` with the acceleration capped at ``accel_max_rpm_s``; the motor turns
a screw, so the cylinder position is the integral of speed. Between two register writes the
command is constant, so the twin integrates that ODE exactly (``lag_with_rate_limit``) and
lazily: ``step`` only counts time, and the state is brought up to date when something looks
at it (a request, the plant reading the leg, a test reading ``speed_rpm``). The result does not
depend on how the time was cut into steps. With ``external_motion`` (``[sim] plant =
"dynamic"``) the motor's speed, angle and torque come from ``sim.plant`` instead, through
``drive_input``/``drive_output`` (the plant is lazy too: the twin calls ``motion_sync`` before
its state is looked at), and ``travel_mm`` adds the rod's backlash and deflection to the
motor's count. On a bus the twin follows the world's clock (``follow``) instead of being
stepped. The position-deviation monitor (code 2) is the integral of the commanded speed minus
the actual position, re-zeroed at servo off: in Sz mode the real drive has no position
command, so this is the twin's convention. Torque is J*alpha plus ``load_force_n`` through an
ideal screw; "average load" is |torque| through a first-order filter. P3-05 is stored but not
modelled: on the B2 it only concerns the RS-232 port.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

from seabench.drivers import rtu
from seabench.drivers.registers import RawBlock
from seabench.drivers.rtu import LineSettings, Request

from .manuals import (B2_AL_COMM_TIMEOUT, B2_AL_FORWARD_INHIBIT, B2_AL_REVERSE_INHIBIT,
                      B2_ALARM_ENCODING, B2_BAUD_CODES, B2_DI_A_CONTACT, B2_DI_ARST,
                      B2_DI_PARAMS, B2_DI_SON, B2_DI_SPD0, B2_DI_SPD1, B2_ENCODER_PPR,
                      B2_FACTORY_LINE, B2_GROUP_SIZES, B2_INH_RAM_ONLY, B2_MAX_WORDS,
                      B2_MODE_REVERSE_BIT, B2_MODE_S, B2_MODE_SZ, B2_MON_DEVIATION_PUU,
                      B2_MON_LOAD_AVG_PCT, B2_MON_LOAD_PEAK_PCT, B2_MON_POSITION_CMD_PUU,
                      B2_MON_POSITION_PUU, B2_MON_POSITION_PULSES, B2_MON_SPEED_0_1_RPM,
                      B2_MON_SPEED_CMD_RPM, B2_MON_TORQUE_0_1_PCT, B2_MON_TORQUE_CMD_PCT,
                      B2_PARAMS, B2_PROTOCOL_CODE_MAX, B2_RTU_FRAMING, B2_SILENCE_S,
                      B2_SPEED_SELECT, B2_SPEED_UNIT_RPM, B2_STATUS_BITS, B2_WATCHDOG_UNIT_S,
                      B2_WILDCARD_UNIT, B2Param, b2_param)
from .twin import ILLEGAL_VALUE, LOG_REQUESTS, Twin, setup_of

_REG = {name: p.reg for name, p in B2_PARAMS.items()}
_ADDR = {name: p.address for name, p in B2_PARAMS.items()}
_PARAM_AT = {p.address: p for p in B2_PARAMS.values()}
_VOLATILE = {p.address for p in B2_PARAMS.values() if p.volatile}
_DI_ADDRS = [_ADDR[B2_DI_PARAMS[di]] for di in sorted(B2_DI_PARAMS)]   # DI1..DI9
_MONITORS = [_ADDR[f"P0-{17 + k}"] for k in range(5)]                 # P0-17..P0-21
_SPEED_CMDS = {sel: _REG[name] for sel, name in B2_SPEED_SELECT.items()}
_CM_REGS = [_REG[f"P0-{9 + k:02d}"] for k in range(5)]                # CM1..CM5 (P0-09..)
# CM1..CM5 are one block of five raw i32 (low word first) at consecutive addresses: the
# monitors go into the image with one struct call (``_refresh``)
assert all(r.dtype == _CM_REGS[0].dtype and r.word_order == _CM_REGS[0].word_order
           and r.scale == 1.0 and r.offset == 0.0 and r.address == _CM_REGS[0].address + 2 * k
           for k, r in enumerate(_CM_REGS)), "CM1..CM5 are not one block"
_CM_BLOCK = RawBlock(_CM_REGS[0], len(_CM_REGS))
_I32_MIN, _I32_MAX = _CM_REGS[0].raw_range()
#: the addresses every request or physics step looks at (looked up once)
_P0_01, _P0_46, _P3_03, _P3_04 = (_ADDR[n] for n in ("P0-01", "P0-46", "P3-03", "P3-04"))
_P3_06, _P4_07 = _ADDR["P3-06"], _ADDR["P4-07"]
_P1_44, _P1_45, _P1_01, _P2_30 = _ADDR["P1-44"], _ADDR["P1-45"], _ADDR["P1-01"], _ADDR["P2-30"]
_P3_00, _P3_01, _P3_02 = _ADDR["P3-00"], _ADDR["P3-01"], _ADDR["P3-02"]
#: the line ``bench devices commission`` sets (docs/devices.md, "ASD-B2 commissioning")
_COMMISSIONED_LINE = LineSettings(115200, "N", 2)


def _both_ports(code: int) -> int:
    """A P3-01/P3-02 value with ``code`` on the RS-485 (Y) and RS-232 (X) nibbles."""
    return code << 4 | code


@dataclass(frozen=True)
class AsdB2Setup:
    """How the bench configures a drive, in the twin's own terms: the cylinder's mechanics,
    the control mode and DI functions ``bench devices commission`` stored in the EEPROM, and
    the P0-01 alarm encoding ([I]). Field names are those of an asd-b2's ``[devices.options]``
    so ``of()`` takes them from the configuration (``sim.twin.setup_of``)."""

    screw_lead_mm: float = 10.0
    gear_ratio: float = 1.0
    invert: bool = False              # positive motor speed retracts the cylinder
    control_mode: int = B2_MODE_SZ    # P1-01 the commissioning stores: Sz, internal speed
    di_son: int = 1                   # factory DI1 = SON [I]
    di_spd0: int = 3
    di_spd1: int = 4
    di_arst: int | None = 5           # factory DI5 = ARST [I]; None: no ARST DI
    alarm_code_hex: bool = B2_ALARM_ENCODING == "hex"

    @classmethod
    def of(cls, options: Any) -> "AsdB2Setup":
        return setup_of(cls, options)

    @property
    def mm_per_rev(self) -> float:
        """Signed cylinder travel per motor revolution."""
        return (-1.0 if self.invert else 1.0) * self.screw_lead_mm / self.gear_ratio

    def di_functions(self) -> list[tuple[int, int]]:
        """(DI number, function code) of the DIs the bench commissions."""
        pairs = [(self.di_son, B2_DI_SON), (self.di_spd0, B2_DI_SPD0),
                 (self.di_spd1, B2_DI_SPD1)]
        return pairs + ([(self.di_arst, B2_DI_ARST)] if self.di_arst else [])

    def commissioned_values(self, unit: int) -> dict[str, int]:
        """What ``bench devices commission`` leaves in the EEPROM (docs/devices.md, "ASD-B2
        commissioning"): the unit, 115200 baud and 8N2 RTU on both ports, the RS-232 port on
        Modbus, the control mode and the DI functions. The monitor selections stay at the
        factory's."""
        baud = next(c for c, b in B2_BAUD_CODES.items() if b == _COMMISSIONED_LINE.baudrate)
        rtu_code = next(c for c, f in B2_RTU_FRAMING.items()
                        if f == (_COMMISSIONED_LINE.parity, _COMMISSIONED_LINE.stopbits))
        values = {"P3-00": unit, "P3-01": _both_ports(baud), "P3-02": _both_ports(rtu_code),
                  "P3-05": 0, "P1-01": self.control_mode}
        for di, function in self.di_functions():
            values[B2_DI_PARAMS[di]] = B2_DI_A_CONTACT | function
        return values


class AsdB2Twin(Twin):
    """An ASD-B2 with an ECMA motor (``encoder_ppr`` pulses/rev [I]) and a screw cylinder.

    ``options``: an ``AsdB2Setup``, or the configured options it is taken from (``of``)."""

    kind = "asd-b2"

    def __init__(self, unit: int = 1, options: Any = None, *,
                 commissioned: bool = True, name: str = "", stroke_min_mm: float = 0.0,
                 stroke_max_mm: float = 250.0, speed_tau_s: float = 0.008,
                 accel_max_rpm_s: float = 30000.0, wildcard_reply_unit: str = "request"):
        factory = not commissioned  # factory: unit 0x7F, 38400 8N2, P3-05=1
        unit = b2_param("P3-00").default if factory else unit
        super().__init__(unit, name=name, line=B2_FACTORY_LINE if factory else None,
                         max_read_words=B2_MAX_WORDS, max_write_words=B2_MAX_WORDS,
                         silence_s=B2_SILENCE_S)
        self.setup = AsdB2Setup.of(options)
        self.mm_per_rev = self.setup.mm_per_rev
        self.stroke_min_mm, self.stroke_max_mm = stroke_min_mm, stroke_max_mm
        #: the motor turns this much faster than commanded (0.01 = 1 %): a screw lead or gear
        #: that differs from its configured value, as on a real, imperfectly calibrated bench
        self.speed_gain_error = 0.0
        self.speed_tau_s, self.accel_max_rpm_s = speed_tau_s, accel_max_rpm_s
        self.max_motor_rpm = 5000.0          # ECMA-C2 maximum speed [I]
        self.encoder_ppr = B2_ENCODER_PPR    # 17-bit encoder after the drive's x4 [I]
        self.inertia_kg_m2 = 5e-5            # rotor + screw + rod, reflected to the motor
        self.rated_torque_nm = 0.64          # 200 W at 3000 rpm
        self.load_force_n = 0.0              # external force opposing extension
        self.load_avg_tau_s = 0.5            # averaging of the "average load" monitor [I]
        self.watchdog_unit_s = B2_WATCHDOG_UNIT_S   # P3-04 unit (ASDA-A: seconds) [I]
        self.wildcard_reply_unit = wildcard_reply_unit  # [U]: "request" echoes 0xFF, "own"
        self._hardware_di = 0                # CN1 levels for DIs not taken over by P3-06
        self._drive_cache: tuple[bool, float, float] | None = None
        self._egear_key: tuple | None = None   # (encoder_ppr, P1-44 and P1-45 words) of _puu
        self._puu = 0.0
        self.eeprom_writes = 0
        #: the last accepted writes, (address, words); bounded like the request log
        self.write_log: deque[tuple[int, tuple[int, ...]]] = deque(maxlen=LOG_REQUESTS)
        self._build_image(unit, factory)
        self.eeprom = dict(self.holding)
        self._motor_rev = self._zero_rev = self._cmd_rev = 0.0
        self._speed_rpm = self._torque_pct = self._load_avg_pct = 0.0
        self._alarm = 0
        self._t_s = self._last_comm_s = 0.0
        self._lag_s = 0.0                    # time stepped but not yet integrated
        self._world: Any = None              # the clock followed lazily (``follow``)
        self._world_seen_s: float | None = None
        #: the motion comes from a plant (``sim.plant``) through ``drive_input``/``drive_output``
        #: instead of the first-order lag; the registers, monitors and end stops stay here
        self.external_motion = False
        #: with ``external_motion``: brings the plant up to now (the plant advances lazily),
        #: called before the state is looked at
        self.motion_sync: Any = None
        self.rod_offset_mm = 0.0             # rod minus nut: backlash and deflection (plant)
        self._deaf = False
        self._arst = False
        self._ram_only = False

    def _build_image(self, unit: int, factory: bool) -> None:
        for group, n in B2_GROUP_SIZES.items():
            for a in range(group * 0x100, group * 0x100 + 2 * n):
                self.holding[a] = 0
        for p in B2_PARAMS.values():
            self.set(p.reg, p.default)
            if p.writable:
                self.writable.update((p.address, p.address + 1))
        if not factory:
            for name, value in self.setup.commissioned_values(unit).items():
                self.set(_REG[name], value)
        self._latched = (self.holding[_ADDR["P3-01"]], self.holding[_ADDR["P3-02"]])

    def param(self, name: str) -> int:
        """The raw value of parameter ``name`` (e.g. ``"P2-30"``) in the image now."""
        return int(self.get(b2_param(name).reg))

    # -- state seen from outside ----------------------------------------------------------
    @property
    def puu_per_rev(self) -> float:
        return self._drive_state()[2]

    @property
    def position_mm(self) -> float:
        """The position the drive counts (PUU since its last power-up, in mm)."""
        self._settle()
        return (self._motor_rev - self._zero_rev) * self.mm_per_rev

    @position_mm.setter
    def position_mm(self, mm: float) -> None:
        self._settle()
        self._motor_rev = self._cmd_rev = self._zero_rev + mm / self.mm_per_rev

    @property
    def travel_mm(self) -> float:
        """Where the rod physically is, from the retracted end stop. Equal to ``position_mm``
        (plus the dynamic plant's backlash and deflection, ``rod_offset_mm``) until a power
        cycle re-zeroes the drive's count (incremental encoder); the plant, the end stops and
        the cylinder's links follow this, never the count."""
        return self.rod_motion_mm()[0]

    @travel_mm.setter
    def travel_mm(self, mm: float) -> None:
        self._settle()
        self._motor_rev = self._cmd_rev = (mm - self.rod_offset_mm) / self.mm_per_rev

    def rod_motion_mm(self) -> tuple[float, float]:
        """(``travel_mm``, ``speed_mm_s``) at once: what the plant reads of every leg at
        each pose update."""
        self._settle()
        return (self._motor_rev * self.mm_per_rev + self.rod_offset_mm,
                self._speed_rpm / 60.0 * self.mm_per_rev)

    @property
    def speed_rpm(self) -> float:
        self._settle()
        return self._speed_rpm

    @property
    def speed_mm_s(self) -> float:
        return self.rod_motion_mm()[1]

    @property
    def alarm(self) -> int:
        """The active alarm (AL number, 0: none), end stops reached by now included."""
        self._settle()
        return self._alarm

    @alarm.setter
    def alarm(self, code: int) -> None:
        self._settle()
        self._alarm = code

    @property
    def torque_pct(self) -> float:
        self._settle()
        return self._torque_pct

    @property
    def load_avg_pct(self) -> float:
        self._settle()
        return self._load_avg_pct

    @property
    def hardware_di(self) -> int:
        return self._hardware_di

    @hardware_di.setter
    def hardware_di(self, levels: int) -> None:
        self._settle()  # the time before the change ran with the old inputs
        self._hardware_di = levels
        self._drive_cache = None

    def _drive_state(self) -> tuple[bool, float, float]:
        """(SON asserted, commanded rpm, PUU per motor rev), decoded from the registers once
        per change: the physics step runs every millisecond, the registers change only on
        writes."""
        if self._drive_cache is None:
            # PUU = pulses * M / N1 (E-gear P1-45 over P1-44), decoded again only when its
            # words change (every speed command clears this cache)
            h = self.holding
            egear = (self.encoder_ppr, h[_P1_44], h[_P1_44 + 1], h[_P1_45], h[_P1_45 + 1])
            if egear != self._egear_key:
                self._egear_key = egear
                self._puu = self.encoder_ppr * self.param("P1-45") / max(1, self.param("P1-44"))
            active = self._active_functions()
            self._drive_cache = (B2_DI_SON in active, self._commanded_rpm(active), self._puu)
        return self._drive_cache

    @property
    def servo_on(self) -> bool:
        return self.alarm == 0 and self._drive_state()[0]

    def inject_alarm(self, code: int) -> None:
        """Raise alarm ``code`` (AL number, e.g. 13); the servo goes off."""
        self._settle()
        self._alarm = code
        self._speed_rpm = 0.0

    def power_cycle(self) -> None:
        """Power off and on: RAM reverts to EEPROM, volatile settings clear, P3-00..P3-02
        take effect, the PUU counter re-zeroes (incremental encoder) and alarms clear."""
        self._settle()
        self.holding.update(self.eeprom)
        for a in _VOLATILE:
            self.holding[a] = self.holding[a + 1] = 0
        self.unit = self.holding[_ADDR["P3-00"]]
        comm = (self.holding[_ADDR["P3-01"]], self.holding[_ADDR["P3-02"]])
        if comm != self._latched:
            # the RS-485 port's codes are nibble Y
            baud = B2_BAUD_CODES.get((comm[0] >> 4) & 0xF)
            framing = B2_RTU_FRAMING.get((comm[1] >> 4) & 0xF)
            self._deaf = baud is None or framing is None  # ASCII or garbage: no RTU replies
            if not self._deaf:
                self.line = LineSettings(baud, *framing)
            self._latched = comm
        self._zero_rev = self._cmd_rev = self._motor_rev
        self._speed_rpm = self._torque_pct = self._load_avg_pct = 0.0
        self._alarm = 0
        self._arst = self._ram_only = False
        self._last_comm_s = self._t_s
        self._drive_cache = None

    # -- DIs ------------------------------------------------------------------------------
    def _active_functions(self) -> set[int]:
        """The DI functions asserted now (P2-10..P2-17 and P2-36 codes, each DI's level from
        P4-07 or CN1 as P3-06 says, a contact by its code's a/b bit), in one pass."""
        holding = self.holding
        mask = holding[_P3_06]
        levels = (holding[_P4_07] & mask) | (self._hardware_di & ~mask)
        active = set()
        for di, address in enumerate(_DI_ADDRS):
            code = holding[address]
            if bool(levels >> di & 1) == bool(code & B2_DI_A_CONTACT):
                active.add(code & 0xFF)
        return active

    def _commanded_rpm(self, active: set[int]) -> float:
        mode = self.holding[_P1_01]
        if mode & 0xFF not in (B2_MODE_S, B2_MODE_SZ):  # other modes are not simulated
            return 0.0
        sel = (B2_DI_SPD0 in active) | (B2_DI_SPD1 in active) << 1
        if sel == 0:  # Sz: zero speed; S: analog V-REF, which the twin has at 0 V
            return 0.0
        rpm = self.get(_SPEED_CMDS[sel]) * B2_SPEED_UNIT_RPM
        rpm = -rpm if mode & B2_MODE_REVERSE_BIT else rpm  # high nibble Z=1 reverses [I]
        return max(-self.max_motor_rpm, min(self.max_motor_rpm, rpm))

    # -- bus side -------------------------------------------------------------------------
    def accepts(self, unit: int) -> bool:
        # 0xFF: "the servo drive will automatically reply ... regardless of the address".
        # P3-00=0xFF makes the drive answer any address.
        if self._deaf:
            return False
        return unit in (self.unit, B2_WILDCARD_UNIT) or self.unit == B2_WILDCARD_UNIT

    def handle(self, req: Request) -> bytes | None:
        self._settle()  # a write changes the command: the time before it ran on the old one
        self._last_comm_s = self._t_s
        reply = super().handle(req)
        if reply and req.unit != self.unit and self.wildcard_reply_unit == "request":
            reply = rtu.add_crc(bytes([req.unit]) + reply[1:-2])
        return reply

    def on_read(self, function: int, address: int, count: int) -> int | None:
        self._refresh()
        return None

    def on_write(self, address: int, values: tuple[int, ...]) -> int | None:
        addrs = range(address, address + len(values))
        if not all(self._valid(a) for a in addrs):
            return ILLEGAL_VALUE
        self.write_log.append((address, values))
        # P2-30 decides for the writes after it; P2-30 itself and the volatile DI settings
        # never reach the EEPROM.
        if not self._ram_only and not set(addrs) <= _VOLATILE:
            self.eeprom_writes += 1
            self.eeprom.update({a: self.holding[a] for a in addrs if a not in _VOLATILE})
        self._ram_only = self.holding[_P2_30] == B2_INH_RAM_ONLY
        if _P0_01 in addrs and self.holding[_P0_01] == 0:
            self._try_reset()  # reset by writing 0 to P0-01 [U]
        arst = B2_DI_ARST in self._active_functions()
        if arst and not self._arst:
            self._try_reset()
        self._arst = arst
        self._drive_cache = None
        if not self.servo_on:
            self._cmd_rev = self._motor_rev
        return None

    def _valid(self, a: int) -> bool:
        """Whether the word just stored at ``a`` is allowed: the parameter's range, and the
        code tables of P3-00..P3-02. A 32-bit value is checked at its high word, the write
        that completes it."""
        v = self.holding[a]
        if a == _P3_00:
            return 1 <= v <= 0x7F or v == B2_WILDCARD_UNIT
        if a == _P3_01:
            return v <= 0x0FFF and all((v >> s & 0xF) in B2_BAUD_CODES for s in (0, 4))
        if a == _P3_02 and not all((v >> s & 0xF) <= B2_PROTOCOL_CODE_MAX
                                           for s in (0, 4)):
            return False
        p = _PARAM_AT.get(a)
        if p is not None and p.reg.words == 1:
            return _in_range(p, v)
        p = _PARAM_AT.get(a - 1)
        if p is not None and p.reg.words == 2:
            return _in_range(p, int(self.get(p.reg)))
        return True

    def _try_reset(self) -> None:
        # Limit alarms clear while the cylinder rests on the stop: moving away is allowed.
        self._alarm = 0

    def _refresh(self) -> None:
        # P0-01: the AL number, as decimal (AL020 -> 20) or as hex digits (-> 0x0020) [I]
        holding = self.holding
        alarm = int(str(self._alarm), 16) if self.setup.alarm_code_hex else self._alarm
        holding[_P0_01] = alarm & 0xFFFF
        values = self._monitor_values()
        # CM1..CM5 (P0-09..P0-13): i32, low word at the lower address
        words = _CM_BLOCK.encode([max(_I32_MIN, min(_I32_MAX, int(round(values.get(
            holding[select], 0))))) for select in _MONITORS])
        for a, w in enumerate(words, start=_CM_BLOCK.first):
            holding[a] = w
        bits = B2_STATUS_BITS
        status = ((self._alarm == 0) << bits["SRDY"] | self.servo_on << bits["SON"]
                  | (abs(self._speed_rpm) < 10) << bits["ZSPD"]
                  | (self._alarm != 0) << bits["ALRM"])
        holding[_P0_46] = status
        # P4-07 reads back the combined DI state: software bits where P3-06 says so, CN1 else.
        mask = holding[_P3_06]
        holding[_P4_07] = (holding[_P4_07] & mask) | (self._hardware_di & ~mask & 0x1FF)

    def _monitor_values(self) -> dict[int, float]:
        """Every simulated monitor code's value now, in device units (PUU, 0.1 rpm, %...)."""
        self._settle()
        rev = self._motor_rev - self._zero_rev
        cmd = self._cmd_rev - self._zero_rev
        puu = self.puu_per_rev
        return {B2_MON_POSITION_PUU: rev * puu, B2_MON_POSITION_CMD_PUU: cmd * puu,
                B2_MON_DEVIATION_PUU: (cmd - rev) * puu,
                B2_MON_POSITION_PULSES: rev * self.encoder_ppr,
                B2_MON_SPEED_0_1_RPM: self._speed_rpm * 10,
                B2_MON_SPEED_CMD_RPM: self._drive_state()[1] if self.servo_on else 0,
                B2_MON_TORQUE_CMD_PCT: self._torque_pct, B2_MON_LOAD_AVG_PCT: self._load_avg_pct,
                B2_MON_LOAD_PEAK_PCT: self._load_avg_pct,
                B2_MON_TORQUE_0_1_PCT: self._torque_pct * 10}

    def monitor_raw(self, code: int) -> int:
        """The value monitor ``code`` shows now, in device units (PUU, 0.1 rpm, %...)."""
        return int(round(self._monitor_values().get(code, 0)))

    # -- physics --------------------------------------------------------------------------
    def follow(self, world: Any) -> None:
        """Take the time from ``world`` (``sim.world.World.now_s``) when the state is looked
        at, instead of being stepped every sub-step: ``step`` only counts time."""
        self._world = world
        self._world_seen_s = world.now_s

    def _catch_up(self) -> None:
        now, seen = self._world.now_s, self._world_seen_s
        if seen is None:                    # the world's clock had not started at follow()
            self._world_seen_s = now
        elif now > seen:
            self._world_seen_s = now        # first: the watchdog in step settles again
            self.step(now - seen)

    def step(self, dt: float) -> None:
        # it only counts the time, which ``_settle`` integrates when the state is next looked
        # at; the comm watchdog (P3-04, 0 disables it) fires at its deadline, however the
        # time was cut into steps
        code = self.holding[_P3_04]
        if code and self._alarm == 0:
            due = self._last_comm_s + code * self.watchdog_unit_s - self._t_s
            if due < dt and not self._unheard(due - dt):
                head = max(due, 0.0)
                self._t_s += head
                self._lag_s += head
                dt -= head
                self._watchdog(due=True)
        self._t_s += dt
        self._lag_s += dt

    def _unheard(self, due_from_end_s: float) -> bool:
        """Whether the bus has not yet heard the wire up to the watchdog's deadline
        (``due_from_end_s`` after the end of the step being counted, on the world's clock):
        a frame sent before it may still wait unread (a stalled pty server), so the
        deadline is looked at again in a later step."""
        heard = self.heard_until()
        return heard is not None and self._world is not None and \
            heard < self._world_seen_s + due_from_end_s

    def _settle(self) -> None:
        """Integrate the time stepped since the last look, exactly: the command is constant
        over it (a write settles first). Looked at again before the world's clock moved,
        there is nothing to do: the plant's legs are due steps only when it moves."""
        if self._world is not None:
            if self._world.now_s == self._world_seen_s and self._lag_s <= 0.0:
                return
            self._catch_up()
        if self.motion_sync is not None:
            self.motion_sync()   # first: the plant settles this twin too (drive_input)
        dt = self._lag_s
        if dt <= 0.0:
            return
        self._lag_s = 0.0
        son, rpm_cmd, _ = self._drive_state()
        if self.external_motion:
            # the plant moved the motor already (drive_output); only the count of the
            # commanded position, the load monitor and the end stops run here
            if son and self._alarm == 0:
                self._cmd_rev += rpm_cmd * (1.0 + self.speed_gain_error) / 60.0 * dt
            else:
                self._cmd_rev = self._motor_rev
        elif son and self._alarm == 0:
            target = rpm_cmd * (1.0 + self.speed_gain_error)
            v1, revs, accel = lag_with_rate_limit(self._speed_rpm, target, dt,
                                                  self.speed_tau_s, self.accel_max_rpm_s)
            self._motor_rev += revs
            self._cmd_rev += target / 60.0 * dt
            self._speed_rpm = v1
            self._torque(accel)
        else:
            self._speed_rpm = 0.0  # servo off: dynamic brake, modelled as an instant stop
            self._cmd_rev = self._motor_rev
            self._torque(None)
        a = 1.0 - math.exp(-dt / self.load_avg_tau_s)
        self._load_avg_pct += (abs(self._torque_pct) - self._load_avg_pct) * a
        self._end_stops()

    def drive_input(self) -> tuple[bool, float, float]:
        """For an external motion model: (servo on, the speed the drive is commanded to in rpm
        with the calibration error, motor revolutions now)."""
        self._settle()
        son, rpm_cmd, _ = self._drive_state()
        on = son and self._alarm == 0
        return on, rpm_cmd * (1.0 + self.speed_gain_error) if on else 0.0, self._motor_rev

    def drive_output(self, motor_rev: float, speed_rpm: float, torque_nm: float,
                     rod_offset_mm: float) -> None:
        """An external motion model's new state of the motor and the rod."""
        self._motor_rev, self._speed_rpm = motor_rev, speed_rpm
        self._torque_pct = torque_nm / self.rated_torque_nm * 100
        self.rod_offset_mm = rod_offset_mm
        self._end_stops()

    def _torque(self, accel_rpm_s: float | None) -> None:
        if accel_rpm_s is None:
            self._torque_pct = 0.0
            return
        # J*alpha plus the load force through the screw: T = F * lead / (2*pi) per motor rev.
        inertial = self.inertia_kg_m2 * accel_rpm_s * 2 * math.pi / 60
        load = self.load_force_n * self.mm_per_rev / 1000 / (2 * math.pi)
        self._torque_pct = (inertial + load) / self.rated_torque_nm * 100

    def _end_stops(self) -> None:
        # the stops are where the rod is (``travel_mm``, settled here), whatever the drive counts
        mm = self._motor_rev * self.mm_per_rev + self.rod_offset_mm
        if self.stroke_min_mm - 1e-6 <= mm <= self.stroke_max_mm + 1e-6:
            return
        edge = self.stroke_max_mm if mm > self.stroke_max_mm else self.stroke_min_mm
        toward = 1 if mm > self.stroke_max_mm else -1  # +1: the extension stop
        self.travel_mm = edge
        motor_dir = toward * (1 if self.mm_per_rev > 0 else -1)
        self.inject_alarm(B2_AL_FORWARD_INHIBIT if motor_dir > 0 else B2_AL_REVERSE_INHIBIT)
        self._cmd_rev = self._motor_rev

    def _watchdog(self, due: bool = False) -> None:
        """The comm timeout, checked now (``due``: its deadline is now)."""
        timeout = self.holding[_P3_04] * self.watchdog_unit_s
        if timeout and self._alarm == 0 and (due or self._t_s - self._last_comm_s > timeout):
            if self.holding[_P3_03]:  # P3-03=1: fault and stop [I]
                # (up to this step the drive ran on: ``inject_alarm`` settles first)
                self.inject_alarm(B2_AL_COMM_TIMEOUT)
            self._last_comm_s = self._t_s


def _in_range(p: B2Param, raw: int) -> bool:
    return (p.low is None or raw >= p.low) and (p.high is None or raw <= p.high)


def lag_with_rate_limit(v0: float, target: float, dt: float, tau_s: float,
                        accel_max: float) -> tuple[float, float, float]:
    """Exact solution of ``v' = clamp((target - v) / tau_s, -accel_max, accel_max)`` over
    ``dt`` from ``v0`` (rpm, rpm/s): (v at the end, revolutions turned, acceleration at the
    end). A large error first slews at the cap until the lag's own rate falls below it, then
    decays exponentially."""
    revs = 0.0
    err = target - v0
    slew_s = (abs(err) - accel_max * tau_s) / accel_max
    if slew_s > 0.0:
        ts = min(dt, slew_s)
        a = accel_max if err > 0 else -accel_max
        revs += (v0 * ts + 0.5 * a * ts * ts) / 60.0
        v0 += a * ts
        dt -= ts
        if dt <= 0.0:
            return v0, revs, a
        err = target - v0
    k = math.exp(-dt / tau_s)
    revs += (target * dt - err * tau_s * (1.0 - k)) / 60.0
    return target - err * k, revs, err * k / tau_s
