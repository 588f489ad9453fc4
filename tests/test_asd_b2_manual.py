"""ASD-B2 driver against the vendor's manual, not against its twin.

Every expected address, value and function code below is a fact of the Delta ASDA-B2 manual
as docs/devices.md ("Delta ASD-B2") transcribes it, written out here by hand: parameter Pg-ii
at ``g*0x100 + ii*2``; 32-bit values low word first, written with one FC10; P3-03 FLT at
0306H, P3-04 CWD at 0308H; P0-01 holding the alarm number (20 = AL020) [I]; DI function codes
SON 0x01, SPD0 0x14, SPD1 0x15 with 0x0100 for an a-contact, ARST 0x02 [I]; P3-06 bit n = DI
n+1 from software. The device on the bus is a plain register memory (``sim.twin.Twin``, no
ASD-B2 behaviour), so a wrong address or value in the driver cannot be hidden by a twin that
shares the mistake: the requests the driver sent are compared with the manual.
"""
from __future__ import annotations

import asyncio

import pytest

from seabench.drivers import clock, rtu
from seabench.drivers.asd_b2 import (AsdB2, AsdB2Map, AsdB2Options, CommissioningError, Screw, _p,
                            alarm_meaning, apply_plan, commissioning_plan, decode_feedback,
                            device_settings, di_function_param, di_functions)
from seabench.drivers.errors import DeviceRejected, DeviceTimeout
from seabench.drivers.link import open_link
from seabench.drivers.registers import Reg
from seabench.drivers.rtu import LineSettings
from fixtures import asd_b2_frames as frames
from seabench.sim.bus import SimBus
from seabench.sim.twin import ILLEGAL_ADDRESS, ILLEGAL_VALUE, Twin

M = AsdB2Map
UNIT = 1

#: Where the manual puts each parameter the driver uses (docs/devices.md, ASD-B2 tables).
MANUAL_ADDRESSES = {
    "alarm_code": 0x0002,                  # P0-01 ALE
    "monitor_1": 0x0012, "monitor_2": 0x0014, "monitor_3": 0x0016,   # P0-09..P0-13 CM1..CM5
    "monitor_4": 0x0018, "monitor_5": 0x001A,
    "monitor_select_1": 0x0022, "monitor_select_2": 0x0024,          # P0-17..P0-21
    "monitor_select_3": 0x0026, "monitor_select_4": 0x0028, "monitor_select_5": 0x002A,
    "servo_status": 0x005C,                # P0-46 SVSTS
    "control_mode": 0x0102,                # P1-01
    "speed_cmd_1": 0x0112, "speed_cmd_2": 0x0114, "speed_cmd_3": 0x0116,   # P1-09..P1-11
    "position_gain": 0x0200,               # P2-00, the register of the manual's examples
    "di1_function": 0x0214, "di2_function": 0x0216, "di3_function": 0x0218,  # P2-10..P2-17
    "di4_function": 0x021A, "di5_function": 0x021C, "di6_function": 0x021E,
    "di7_function": 0x0220, "di8_function": 0x0222,
    "param_inhibit": 0x023C,               # P2-30 INH
    "di9_function": 0x0248,                # P2-36
    "comm_address": 0x0300,                # P3-00 ADR
    "comm_baud": 0x0302,                   # P3-01 BRT
    "comm_protocol": 0x0304,               # P3-02 PTL
    "comm_fault_mode": 0x0306,             # P3-03 FLT: 0 warn, 1 fault and stop
    "comm_watchdog": 0x0308,               # P3-04 CWD: communication time-out watchdog
    "comm_mechanism": 0x030A,              # P3-05 CMM
    "di_software_mask": 0x030C,            # P3-06 SDI
    "response_delay": 0x030E,              # P3-07 CDT
    "di_software_state": 0x040E,           # P4-07
}

#: The writes connect() must make with the default options: (function, address, words). The
#: watchdog stays disarmed (P3-04 = 0) until ``arm_watchdog``, which writes the configured
#: value (7 below, distinct from P3-03's 1, so a swap of the two shows).
CONNECT_WRITES = {
    0x023C: (6, (5,)),            # P2-30 = 5: the writes below stay in RAM
    0x0112: (16, (0, 0)),         # P1-09 = 0 rpm, int32 low word first, one FC10
    0x0022: (6, (0,)),            # P0-17 = 0 feedback position (PUU)
    0x0024: (6, (7,)),            # P0-18 = 7 speed feedback (0.1 rpm)
    0x0026: (6, (11,)),           # P0-19 = 11 integrated torque command (%)
    0x0028: (6, (12,)),           # P0-20 = 12 average load (%)
    0x002A: (6, (2,)),            # P0-21 = 2 position deviation (PUU)
    0x0214: (6, (0x0101,)),       # P2-10: DI1 = SON, a-contact
    0x0218: (6, (0x0114,)),       # P2-12: DI3 = SPD0, a-contact
    0x021A: (6, (0x0115,)),       # P2-13: DI4 = SPD1, a-contact
    0x021C: (6, (0x0102,)),       # P2-14: DI5 = ARST, a-contact
    0x040E: (6, (0b0000_0100,)),  # P4-07: SPD0 (DI3) on selects P1-09; SON (DI1) off
    0x030C: (6, (0b0001_1101,)),  # P3-06: DI1, DI3, DI4, DI5 come from P4-07
    0x0102: (6, (0x0004,)),       # P1-01 = Sz, internal speed
    0x0306: (6, (1,)),            # P3-03 FLT = 1: fault and stop on a communication loss
    0x0308: (6, (0,)),            # P3-04 CWD = 0: disarmed while the bus is commissioned
}


def memory(**words: int) -> Twin:
    """A plain register memory at unit 1 for 0000H..04FFH (every parameter group the driver
    uses), writable, answering FC03/FC06/FC10 like any Modbus server; ``words`` preset some
    addresses, by the hex name ``a0002=20``."""
    dev = Twin(UNIT, name="memory", writable_any=True)
    dev.holding = {a: 0 for a in range(0x0000, 0x0500)}
    dev.holding.update({int(k[1:], 16): v for k, v in words.items()})
    return dev


def on_bus(device: Twin, work, *, options: AsdB2Options | None = None, **settings):
    """Run ``await work(drive)`` with an AsdB2 on ``device`` over the in-process link, on
    virtual time; returns what ``work`` returns."""
    bus = SimBus("b2-manual", LineSettings(115200, "N", 2))
    bus.add(device)

    async def main():
        async with open_link("sim://b2-manual?baudrate=115200&parity=N&stopbits=2") as link:
            drive = AsdB2(link.channel(device_settings("leg1", UNIT, **settings)), options)
            return await work(drive)

    with bus:
        return clock.run(main(), virtual=True)


def writes(device: Twin) -> list[tuple[int, int, tuple[int, ...]]]:
    """(function, address, words) of every write the device received, in order."""
    return [(r.function, r.address, r.values) for r in device.log
            if r.function in (rtu.WRITE_SINGLE, rtu.WRITE_MULTIPLE)]


def reads(device: Twin) -> list[tuple[int, int]]:
    """(address, count) of every FC03 the device received, in order."""
    return [(r.address, r.count) for r in device.log if r.function == rtu.READ_HOLDING]


# -- the register map ----------------------------------------------------------------------
@pytest.mark.parametrize("attribute, address", sorted(MANUAL_ADDRESSES.items()),
                         ids=lambda v: f"0x{v:04X}" if isinstance(v, int) else v)
def test_every_parameter_lives_where_the_manual_puts_it(attribute, address):
    assert M.registers()[attribute].address == address


def test_a_parameter_is_declared_at_pg_ii_with_32_bit_values_low_word_first():
    assert _p("P3-04") == Reg(0x0308, "u16", word_order="little", doc="P3-04")
    assert _p("P1-09", "i32", scale=0.1) == Reg(0x0112, "i32", word_order="little", scale=0.1,
                                                 doc="P1-09")


def test_p3_03_is_the_fault_treatment_and_p3_04_the_watchdog():
    assert (M.param("P3-03"), M.param("P3-04")) == (M.comm_fault_mode, M.comm_watchdog)
    assert (M.comm_fault_mode.address, M.comm_watchdog.address) == (0x0306, 0x0308)


def test_an_unmapped_parameter_is_named_in_the_error():
    with pytest.raises(KeyError, match=r"P5-07 \(0x050E\) is not in AsdB2Map"):
        M.param("P5-07")


@pytest.mark.parametrize("di, param", [(1, "P2-10"), (2, "P2-11"), (8, "P2-17"), (9, "P2-36")])
def test_di_function_parameters_are_p2_10_to_p2_17_then_p2_36(di, param):
    assert di_function_param(di) == param


@pytest.mark.parametrize("di", [0, 10])
def test_there_is_no_di0_nor_di10(di):
    with pytest.raises(ValueError, match=rf"DI{di}: the ASD-B2 has DI1..DI9"):
        di_function_param(di)


def test_no_arst_di_means_no_arst_function_mapped():
    options = AsdB2Options(di_arst=None)
    assert di_functions(options) == [(1, 0x01), (3, 0x14), (4, 0x15)]


def test_unknown_alarm_numbers_point_to_the_manual():
    assert alarm_meaning(20) == "serial communication time out"
    assert alarm_meaning(99) == "unknown alarm (see ASDA-B2 manual ch.10)"


def test_link_settings_follow_the_manual():
    s = device_settings("leg1", 3)
    assert (s.silence_s, s.max_read_words, s.max_write_words) == (0.010, 10, 10)
    assert (s.name, s.unit, s.kind) == ("leg1", 3, "ASD-B2")


def test_feedback_positions_stay_integer_counts():
    words = [w for raw in (123_456, 15, 40, 30, -7) for w in M.monitor_1.raw_to_words(raw)]
    fb = decode_feedback(words, (0, 7, 11, 12, 2), Screw(10.0, 1.0, 100_000))
    assert fb.position_puu == 123_456 and isinstance(fb.position_puu, int)
    assert fb.following_error_puu == -7 and isinstance(fb.following_error_puu, int)
    assert fb.speed_rpm == pytest.approx(1.5)  # code 7 counts 0.1 rpm


# -- connect: the writes on the wire ---------------------------------------------------------
def test_connect_writes_the_manuals_addresses_and_values():
    dev = memory()
    options = AsdB2Options(comm_watchdog=7)

    async def work(drive):
        await drive.connect()
        return drive

    drive = on_bus(dev, work, options=options)
    sent = writes(dev)
    assert drive.servo_enabled is False
    assert {address: (fc, words) for fc, address, words in sent} == CONNECT_WRITES
    assert len(sent) == len(CONNECT_WRITES)            # each parameter written once
    order = [address for _, address, _ in sent]
    assert order[0] == 0x023C                          # P2-30 first: nothing reaches EEPROM
    assert order.index(0x040E) < order.index(0x030C)   # SON=0 loaded before the mask moves
    assert drive.connected and drive.commissioned and not drive.servo_enabled


def test_connect_reads_alarm_status_and_p2_30_first_then_every_setting_back():
    dev = memory(a0002=20, a005C=0x0041, a023C=5)   # AL020, SRDY + ALRM, RAM-only set

    async def work(drive):
        await drive.connect()
        return drive

    drive = on_bus(dev, work)
    assert reads(dev)[:3] == [(0x0002, 1), (0x005C, 1), (0x023C, 1)]
    read_back = {address for address, _ in reads(dev)[3:]}
    # everything written but P1-09 (the running command) and P4-07 (reads CN1's levels too)
    assert read_back == set(CONNECT_WRITES) - {0x0112, 0x040E}
    assert (drive.alarm_at_connect, drive.status_at_connect, drive.settings_kept) == \
        (20, 0x0041, True)


def test_a_drive_that_lost_p2_30_is_not_taken_for_one_that_kept_its_settings():
    async def work(drive):
        await drive.connect()
        return drive.settings_kept

    assert on_bus(memory(), work) is False


def test_a_driver_knows_nothing_before_connect():
    drive = AsdB2(None)  # type: ignore[arg-type]  # no transaction is made
    assert (drive.alarm, drive.alarm_at_connect, drive.status_at_connect) == (None, 0, 0)
    assert (drive.settings_kept, drive.servo_enabled, drive.connected) == (False, False, False)


class StuckAtZero(Twin):
    """A device that acknowledges writes but keeps 0 (a parameter the drive refuses to take
    silently, or a wrong address)."""

    def on_write(self, address, values):
        for i in range(len(values)):
            self.holding[address + i] = 0


def test_a_setting_that_does_not_read_back_names_the_parameter():
    dev = StuckAtZero(UNIT, writable_any=True)
    dev.holding = {a: 0 for a in range(0x0000, 0x0500)}

    async def work(drive):
        await drive.connect()

    with pytest.raises(CommissioningError) as err:
        on_bus(dev, work)
    text = str(err.value)
    assert "register 0x023C P2-30" in text and "wrote 5 (0x0005), read back 0 (0x0000)" in text


class RefusesWrites(Twin):
    def on_write(self, address, values):
        return ILLEGAL_VALUE


def test_a_refused_write_names_the_parameter():
    dev = RefusesWrites(UNIT, writable_any=True)
    dev.holding = {a: 0 for a in range(0x0000, 0x0500)}

    async def work(drive):
        await drive.connect()

    with pytest.raises(DeviceRejected, match=r"register 0x023C P2-30"):
        on_bus(dev, work)


def test_a_silent_drive_times_out_naming_p0_01_and_the_feedback_block():
    dev = memory()
    dev.silent = True

    async def connect(drive):
        await drive.connect()

    async def feedback(drive):
        await drive.read_feedback()

    with pytest.raises(DeviceTimeout, match=r"unit 1 \(0x01\) \(leg1, ASD-B2\), register "
                                            r"0x0002 P0-01"):
        on_bus(dev, connect, timeout_s=0.02, retries=0)
    with pytest.raises(DeviceTimeout, match=r"register 0x0012 P0-09..P0-13"):
        on_bus(dev, feedback, timeout_s=0.02, retries=0)


def test_arming_the_watchdog_writes_p3_04_and_reads_it_back():
    dev = memory()

    async def work(drive):
        await drive.arm_watchdog()

    on_bus(dev, work, options=AsdB2Options(comm_watchdog=7))
    assert writes(dev) == [(6, 0x0308, (7,))]
    assert dev.holding[0x0308] == 7


def test_disarming_the_watchdog_writes_p3_04_zero():
    dev = memory(a0308=7)

    async def work(drive):
        await drive.disarm_watchdog()

    on_bus(dev, work)
    assert writes(dev) == [(6, 0x0308, (0,))]


# -- servo, speed and alarms -----------------------------------------------------------------
def test_servo_on_off_and_stop_are_p4_07_and_p1_09():
    dev = memory()

    async def work(drive):
        await drive.servo_on()
        on = drive.servo_enabled
        await drive.servo_off()
        off = drive.servo_enabled
        await drive.servo_on()
        await drive.stop()
        return on, off, drive.servo_enabled

    assert on_bus(dev, work) == (True, False, False)
    assert writes(dev) == [
        (6, 0x040E, (0b0000_0101,)),   # SON (DI1) + SPD0 (DI3)
        (6, 0x040E, (0b0000_0100,)),   # SPD0 only
        (6, 0x040E, (0b0000_0101,)),
        (16, 0x0112, (0, 0)),          # stop: zero speed first ...
        (6, 0x040E, (0b0000_0100,)),   # ... then servo off
    ]


def test_the_di_bits_follow_the_configured_di_numbers():
    """P4-07 and P3-06 bit n is DI n+1: SON on DI2, SPD0 on DI6, ARST on DI9 (P2-36)."""
    dev = memory()
    options = AsdB2Options(di_son=2, di_spd0=6, di_spd1=7, di_arst=9)

    async def work(drive):
        await drive.connect()
        await drive.servo_on()

    on_bus(dev, work, options=options)
    by_address = {address: words for _, address, words in writes(dev)}
    assert (by_address[0x0216], by_address[0x021E], by_address[0x0220], by_address[0x0248]) == \
        ((0x0101,), (0x0114,), (0x0115,), (0x0102,))
    assert by_address[0x030C] == (0b1_0110_0010,)          # DI2, DI6, DI7, DI9
    assert writes(dev)[-1] == (6, 0x040E, (0b0010_0010,))  # servo on: SON (DI2) + SPD0 (DI6)


def test_an_inverted_cylinder_runs_the_motor_backwards():
    dev = memory()

    async def work(drive):
        return await drive.set_speed_mm_s(50.0)   # 10 mm lead: 300 rpm, here -300 rpm

    assert on_bus(dev, work, options=AsdB2Options(invert=True)) == pytest.approx(50.0)
    assert writes(dev) == [(16, 0x0112, ((-3000) & 0xFFFF, 0xFFFF))]
    assert Screw.of(AsdB2Options(invert=True)).invert is True


def test_a_speed_command_is_the_manuals_fc10_frame_byte_for_byte():
    dev = memory()

    async def work(drive):
        return await drive.set_speed_rpm(300.0)  # P1-09 <- 3000 x 0.1 rpm

    assert on_bus(dev, work) == 300.0
    assert rtu.encode_request(dev.log[-1]) == frames.FC10_REQUEST


def test_speed_limits_at_the_boundary():
    dev = memory()

    async def work(drive):
        at_limit = await drive.set_speed_rpm(-3000.0)
        with pytest.raises(ValueError, match=r"register 0x0112 P1-09.*3000.5 rpm outside "
                                             r"±3000 rpm"):
            await drive.set_speed_rpm(3000.5)
        with pytest.raises(ValueError, match=r"register 0x0112 P1-09.*speed nan rpm is not "
                                             r"finite"):
            await drive.set_speed_rpm(float("nan"))
        # 10 mm lead, gear 1: 3000 rpm is 500 mm/s; beyond it refused unless clamped
        with pytest.raises(ValueError, match="outside"):
            await drive.set_speed_mm_s(600.0)
        clamped = await drive.set_speed_mm_s(600.0, clamp=True)
        return at_limit, clamped

    assert on_bus(dev, work) == (-3000.0, pytest.approx(500.0))
    assert [w for _, _, w in writes(dev)] == [(0x8AD0, 0xFFFF), (0x7530, 0x0000)]  # ∓30000


def test_alarm_numbers_are_decimal_by_default():
    """P0-01 holds the alarm number: 20 (0014H) is AL020, the communication time-out."""
    async def work(drive):
        return await drive.read_alarm(), drive.alarm

    assert AsdB2Options().alarm_code_hex is False
    assert on_bus(memory(a0002=20), work) == ((20, "serial communication time out"), 20)
    assert on_bus(memory(a0002=0), work) == ((0, "no alarm"), 0)


@pytest.mark.parametrize("raw, code", [(0x20, 20), (0x13, 13), (0x1A, 0x1A)])
def test_hex_alarm_numbers_when_configured(raw, code):
    """With ``alarm_code_hex`` the digits are the AL number (0x20 = AL020); a word with a hex
    letter has no decimal reading and is reported as it is."""
    async def work(drive):
        return (await drive.read_alarm())[0]

    assert on_bus(memory(a0002=raw), work, options=AsdB2Options(alarm_code_hex=True)) == code


def test_alarm_reset_by_arst_pulses_the_arst_di_with_son_off():
    dev = memory()

    async def work(drive):
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        result = await drive.reset_alarm()
        return result, loop.time() - t0, drive.servo_enabled

    result, took_s, servo = on_bus(dev, work)
    assert result == (0, "no alarm") and servo is False
    assert writes(dev) == [(6, 0x040E, (0b0001_0100,)),   # ARST (DI5) + SPD0, SON off
                           (6, 0x040E, (0b0000_0100,))]   # ARST released
    assert took_s >= AsdB2Options().arst_pulse_s          # the pulse lasts its width


def test_alarm_reset_by_writing_p0_01_drops_son_first():
    dev = memory(a0002=6)

    async def work(drive):
        return await drive.reset_alarm(), drive.servo_enabled

    assert on_bus(dev, work, options=AsdB2Options(alarm_reset="write_p0_01")) == \
        ((0, "no alarm"), False)
    assert writes(dev) == [(6, 0x040E, (0b0000_0100,)), (6, 0x0002, (0,))]


def test_arst_reset_without_an_arst_di_is_refused_naming_p4_07():
    async def work(drive):
        await drive.reset_alarm()

    with pytest.raises(ValueError, match=r"register 0x040E P4-07.*needs options.di_arst"):
        on_bus(memory(), work, options=AsdB2Options(di_arst=None))


@pytest.mark.parametrize("status, servo_on", [(0x0003, True), (0x0001, False), (0x0042, True)])
def test_describe_reads_the_manuals_registers(status, servo_on):
    """P0-46 bit 1 is SON; P3-00 the station address; P1-09 in 0.1 rpm, low word first."""
    dev = memory(a0002=20, a005C=status, a0102=0x0004, a0300=3, a0112=0x0BB8, a0113=0)

    async def work(drive):
        return await drive.describe()

    assert on_bus(dev, work) == {
        "kind": "ASD-B2", "alarm": "AL020 serial communication time out",
        "control_mode": "0x0004", "address": 3, "servo_on": servo_on, "speed_cmd_rpm": 300.0}


# -- commissioning plan ----------------------------------------------------------------------
@pytest.mark.parametrize("current, new", [(1, 1), (0x7F, 0x7F), (0xFF, 5)])
def test_a_plan_may_address_any_station_or_the_wildcard(current, new):
    plan = commissioning_plan(current, new, 115200)
    assert {w.unit for w in plan} == {current}
    assert plan[-1].value == new
    assert {w.parameter: w.value for w in plan}["P3-02"] == 0x0066   # 8N2 RTU by default


@pytest.mark.parametrize("current, new", [(0, 5), (0x80, 5), (0xFE, 5), (1, 0), (1, 0x80)])
def test_a_plan_outside_1_to_127_is_refused_naming_p3_00(current, new):
    with pytest.raises(ValueError, match=r"^P3-00: (current|new) unit \d+ (not|outside) "
                                         r"1\.\.127"):
        commissioning_plan(current, new, 115200)


def test_a_plan_names_each_parameter_and_what_it_sets():
    by = {w.parameter: w for w in commissioning_plan(0x7F, 0x7F, 38400, "8e1")}
    assert set(by) == {"P2-30", "P3-05", "P1-01", "P2-10", "P2-12", "P2-13", "P2-14", "P3-02",
                       "P3-01", "P3-00"}
    assert (by["P3-02"].value, by["P3-01"].value, by["P3-00"].value) == (0x0077, 0x0033, 0x7F)
    assert (by["P1-01"].address, by["P1-01"].value) == (0x0102, 0x0004)
    assert by["P2-30"].description.startswith("save the writes below to EEPROM")
    assert "Modbus" in by["P3-05"].description
    # P1-01's code list is inferred: the dry run must say so
    assert "control mode" in by["P1-01"].description and "[I]" in by["P1-01"].description
    assert "8E1" in by["P3-02"].description and "38400" in by["P3-01"].description


def test_applying_a_plan_reads_each_write_back_and_checks_the_unit():
    plan = commissioning_plan(UNIT, 2, 115200)

    async def work(drive):
        await apply_plan(drive.channel, plan)

    stuck = StuckAtZero(UNIT, writable_any=True)
    stuck.holding = {a: 0 for a in range(0x0000, 0x0500)}
    # P2-30 = 0 and P3-05 = 0 read back as written; P1-01 = 4 is the first that cannot
    with pytest.raises(ValueError, match=r"register 0x0102 P1-01: wrote 0x0004, read back "
                                         r"0x0000"):
        on_bus(stuck, work)
    other = commissioning_plan(0x7F, 2, 115200)

    async def wrong_unit(drive):
        await apply_plan(drive.channel, other)

    with pytest.raises(ValueError, match=r"register 0x023C P2-30: plan is for unit 127"):
        on_bus(memory(), wrong_unit)


class RefusesReads(Twin):
    def on_read(self, function, address, count):
        return ILLEGAL_ADDRESS


@pytest.mark.parametrize("device", [RefusesWrites, RefusesReads])
def test_a_failed_plan_step_names_its_parameter(device):
    dev = device(UNIT, writable_any=True)
    dev.holding = {a: 0 for a in range(0x0000, 0x0500)}

    async def work(drive):
        await apply_plan(drive.channel, commissioning_plan(UNIT, 2, 115200))

    with pytest.raises(DeviceRejected, match=r"register 0x023C P2-30"):
        on_bus(dev, work)
