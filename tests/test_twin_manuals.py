"""The twins' own register images against the vendors' manuals, and the drivers against them.

Expected values are the manuals' numbers (docs/devices.md gives each one's source and mark):
addresses as the manuals print them (0308H for P3-04...), defaults, write ranges, code tables
and scales, written here as literals or with the manual's formula, never taken from
``sim.manuals`` or a driver. The twins are driven with raw Modbus requests, so what is tested
is what a master on the bus would see. The last section runs the drivers against these
twins: since the twins no longer import the drivers' maps, a driver that writes a parameter to
the wrong address, decodes the alarm number the wrong way or sends the wrong CALSW code
fails here.
"""
from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from seabench.drivers import rtu
from seabench.drivers.asd_b2 import AsdB2, AsdB2Options, device_settings
from seabench.drivers.errors import ConfigError
from seabench.drivers.laser import LaserOptions
from seabench.drivers.rtu import LineSettings, Request
from seabench.drivers.strain import StrainChannel, StrainOptions
from seabench.drivers.wt901 import Wt901, Wt901Options, settings_defaults
from seabench.sim.asd_b2 import AsdB2Setup, AsdB2Twin
from seabench.sim.bus import SimBus
from seabench.sim.laser import LaserSetup, LaserTwin
from seabench.sim.manuals import b2_param
from seabench.sim.strain import StrainChannelSetup, StrainSetup, StrainTwin
from seabench.sim.wt901 import Wt901Twin

QUIET = dict(noise_angle_deg=0.0, noise_acc_g=0.0, noise_gyro_dps=0.0)


# -- raw Modbus access, as a master on the bus -----------------------------------------------
def read(twin, address: int, count: int = 1, function: int = rtu.READ_HOLDING) -> list[int]:
    req = Request(twin.unit, function, address, count)
    return rtu.decode_response(req, twin.handle(req))


def write(twin, address: int, *words: int) -> bytes:
    """FC06 for one word, FC10 for more; returns the reply ADU."""
    fc = rtu.WRITE_SINGLE if len(words) == 1 else rtu.WRITE_MULTIPLE
    return twin.handle(Request(twin.unit, fc, address, len(words), tuple(words)))


def refused(reply: bytes, function: int, code: int) -> bool:
    return reply[1] == function | 0x80 and reply[2] == code


def signed(word: int) -> int:
    return word - 0x10000 if word & 0x8000 else word


# -- ASD-B2: addresses, defaults, write rules ------------------------------------------------
@pytest.mark.parametrize("name, address", [
    ("P0-01", 0x0002), ("P0-09", 0x0012), ("P0-13", 0x001A), ("P0-17", 0x0022),
    ("P0-21", 0x002A), ("P0-46", 0x005C), ("P1-01", 0x0102), ("P1-09", 0x0112),
    ("P1-10", 0x0114), ("P1-11", 0x0116), ("P2-10", 0x0214), ("P2-17", 0x0222),
    ("P2-30", 0x023C), ("P2-36", 0x0248), ("P3-00", 0x0300), ("P3-01", 0x0302),
    ("P3-02", 0x0304), ("P3-03", 0x0306), ("P3-04", 0x0308), ("P3-05", 0x030A),
    ("P3-06", 0x030C), ("P3-07", 0x030E), ("P4-07", 0x040E)])
def test_b2_parameters_sit_where_the_manual_prints_them(name, address):
    assert b2_param(name).address == address


def test_b2_factory_image():
    twin = AsdB2Twin(commissioned=False)
    assert (twin.unit, twin.line) == (0x7F, LineSettings(38400, "N", 2))
    # P3-00..P3-07: unit 0x7F, 38400 on both ports, 8N2 RTU, FLT 0, CWD 0, RS-232 on
    # ASDA-Soft, no software DIs, no response delay
    assert read(twin, 0x0300, 8) == [0x007F, 0, 0x0033, 0, 0x0066, 0, 0, 0]
    assert read(twin, 0x0306, 10) == [0, 0, 0, 0, 1, 0, 0, 0, 0, 0]
    assert read(twin, 0x023C) == [0]                        # P2-30: EEPROM writes on
    assert read(twin, 0x0158, 4) == [16, 0, 10, 0]          # E-gear 16/10, low word first
    # DI1..DI8 factory functions, a-contact: SON, CCLR, TCM0, TCM1, ARST, NL, PL, EMGS
    assert read(twin, 0x0214, 10)[::2] == [0x0101, 0x0104, 0x0116, 0x0117, 0x0102]
    assert read(twin, 0x021E, 6)[::2] == [0x0022, 0x0023, 0x0021]


def test_b2_commissioned_image_is_what_the_commissioning_stores():
    twin = AsdB2Twin(3)
    assert twin.unit == 3 and twin.line is None
    assert read(twin, 0x0300, 6)[::2] == [3, 0x0055, 0x0066]   # unit, 115200, 8N2 RTU
    assert read(twin, 0x030A) == [0]                            # RS-232 on Modbus
    assert read(twin, 0x0102) == [0x0004]                       # Sz: internal speed
    assert read(twin, 0x0214, 10)[::2] == [0x0101, 0x0104, 0x0114, 0x0115, 0x0102]
    other = AsdB2Twin(3, AsdB2Setup(di_son=2, di_spd0=6, di_spd1=7, di_arst=None,
                                    control_mode=0x0002))
    assert read(other, 0x0216) == [0x0101] and read(other, 0x021E, 4)[::2] == [0x0114, 0x0115]
    assert read(other, 0x0214) == [0x0101]      # DI1 keeps its factory SON
    assert read(other, 0x0102) == [0x0002]


@pytest.mark.parametrize("address, value, what", [
    (0x0306, 2, "P3-03 is 0..1"), (0x0308, 21, "P3-04 is 0..20 s"),
    (0x030A, 2, "P3-05 is 0..1"), (0x030C, 0x0200, "P3-06 covers DI1..DI9"),
    (0x0304, 0x0069, "P3-02 code 9 does not exist"), (0x0304, 0x0166, "P3-02 is 0..0x0088"),
    (0x0302, 0x0066, "P3-01 code 6 does not exist"), (0x0300, 0x0080, "P3-00 is 1..127, 255"),
    (0x0300, 0x0000, "P3-00 is 1..127, 255")])
def test_b2_refuses_values_outside_the_manuals_range(address, value, what):
    twin = AsdB2Twin(1)
    before = read(twin, address)
    assert refused(write(twin, address, value), rtu.WRITE_SINGLE, 3), what
    assert read(twin, address) == before


@pytest.mark.parametrize("address, value", [(0x0306, 1), (0x0308, 20), (0x030A, 0),
                                            (0x030C, 0x01FF), (0x0304, 0x0088),
                                            (0x0300, 0x00FF)])
def test_b2_accepts_the_ends_of_the_manuals_range(address, value):
    twin = AsdB2Twin(1)
    assert write(twin, address, value) == rtu.encode_write_single(1, address, value)
    assert read(twin, address) == [value]


def test_b2_speed_command_range_is_checked_on_the_whole_32_bit_value():
    twin = AsdB2Twin(1)
    # P1-09: +-60000 x 0.1 rpm, low word first (60000 = 0x0000EA60)
    assert refused(write(twin, 0x0112, 0xEA61, 0x0000), rtu.WRITE_MULTIPLE, 3)
    assert read(twin, 0x0112, 2) == [0, 0]
    assert write(twin, 0x0112, 0xEA60, 0x0000)[1] == rtu.WRITE_MULTIPLE
    assert write(twin, 0x0112, 0x15A0, 0xFFFF)[1] == rtu.WRITE_MULTIPLE      # -60000
    assert read(twin, 0x0112, 2) == [0x15A0, 0xFFFF]


def test_b2_p2_30_keeps_writes_out_of_the_eeprom_until_power_off():
    twin = AsdB2Twin(1)
    write(twin, 0x0308, 7)          # P3-04 = 7 while P2-30 = 0: saved
    write(twin, 0x023C, 5)          # P2-30 = 5
    write(twin, 0x0308, 3)          # RAM only
    write(twin, 0x030C, 0x000D)     # P3-06 never survives power-off
    assert read(twin, 0x0308) == [3] and twin.eeprom_writes == 1
    twin.power_cycle()
    assert read(twin, 0x0308) == [7]
    assert read(twin, 0x023C) == [0] and read(twin, 0x030C) == [0]
    write(twin, 0x0308, 9)          # P2-30 is 0 again after power-up: saved
    twin.power_cycle()
    assert read(twin, 0x0308) == [9] and twin.eeprom_writes == 2


def test_b2_alarm_number_encoding_in_p0_01():
    twin = AsdB2Twin(1)
    twin.inject_alarm(20)
    assert read(twin, 0x0002) == [20]           # AL020 as the decimal number 20 [I]
    hex_twin = AsdB2Twin(1, AsdB2Setup(alarm_code_hex=True))
    hex_twin.inject_alarm(20)
    assert read(hex_twin, 0x0002) == [0x0020]   # the alternative: the digits read as hex


def test_b2_monitor_selection_picks_what_p0_09_shows():
    twin = AsdB2Twin(1)
    twin.position_mm = 10.0                     # one motor rev on the 10 mm lead
    write(twin, 0x0022, 3)                      # CM1: feedback position, encoder pulses
    write(twin, 0x0024, 0)                      # CM2: feedback position, PUU
    # 160000 pulses/rev (0x00027100); PUU = pulses * P1-45 / P1-44 = 100000 (0x000186A0);
    # low word first
    assert read(twin, 0x0012, 4) == [0x7100, 0x0002, 0x86A0, 0x0001]
    write(twin, 0x0022, 0)
    assert read(twin, 0x0012, 2) == [0x86A0, 0x0001]


def test_b2_servo_status_bits():
    twin = AsdB2Twin(1)
    write(twin, 0x023C, 5)
    write(twin, 0x040E, 0x0004)                 # P4-07 SPD0 (DI3), SON off
    write(twin, 0x030C, 0x001D)                 # P3-06: DI1, DI3, DI4, DI5 from software
    assert read(twin, 0x005C)[0] & 0x0043 == 0x0001       # SRDY only
    write(twin, 0x040E, 0x0005)                 # SON (DI1)
    assert read(twin, 0x005C)[0] & 0x0043 == 0x0003       # SRDY, SON
    twin.inject_alarm(6)
    assert read(twin, 0x005C)[0] & 0x0043 == 0x0040       # ALRM


def test_b2_watchdog_counts_seconds_and_p3_03_decides():
    twin = AsdB2Twin(1)
    write(twin, 0x0306, 1)                      # P3-03 = 1: fault and stop
    write(twin, 0x0308, 3)                      # P3-04 = 3 s
    for _ in range(29):
        twin.step(0.1)
    assert twin.alarm == 0
    for _ in range(3):
        twin.step(0.1)
    assert twin.alarm == 20 and read(twin, 0x0002) == [20]
    quiet = AsdB2Twin(1)
    write(quiet, 0x0308, 3)                     # P3-03 = 0: warn and keep running
    for _ in range(50):
        quiet.step(0.1)
    assert quiet.alarm == 0


# -- the twins take the configured options in their own terms -----------------------------
@pytest.mark.parametrize("setup, options", [
    (AsdB2Setup, AsdB2Options), (LaserSetup, LaserOptions), (StrainSetup, StrainOptions),
    (StrainChannelSetup, StrainChannel)])
def test_every_setup_field_is_a_configuration_field(setup, options):
    """A setup field missing from the configuration would silently keep its default."""
    names = {f.name for f in dataclasses.fields(setup)}
    assert names <= set(options.model_fields)


def test_setups_are_taken_from_any_configured_object():
    b2 = AsdB2Setup.of(SimpleNamespace(invert=True, di_arst=None, rate_hz=10.0))
    assert (b2.invert, b2.di_arst, b2.di_son, b2.screw_lead_mm) == (True, None, 1, 10.0)
    assert AsdB2Setup.of(None) == AsdB2Setup() and AsdB2Setup.of(b2) is b2
    strain = StrainSetup.of({"function": 4, "channels": [{"name": "S", "address": 7}]})
    assert strain.function == 4 and strain.channels == (StrainChannelSetup("S", 7),)


# -- WT901C485 -------------------------------------------------------------------------------
def unlock(twin: Wt901Twin) -> None:
    write(twin, 0x69, 0xB588)                   # KEY


def test_wt901_factory_image():
    twin = Wt901Twin(**QUIET)
    assert (twin.unit, twin.line) == (0x50, LineSettings(9600, "N", 1))
    assert read(twin, 0x04) == [2]              # BAUD code 2 = 9600
    assert read(twin, 0x1A) == [0x50]           # IICADDR
    assert read(twin, 0x69) == [0]              # KEY: locked
    assert len(read(twin, 0x60, 0x30)) == 0x30  # the register file is 0x00..0x8F
    reply = twin.handle(Request(0x50, rtu.READ_HOLDING, 0x8F, 2))
    assert refused(reply, rtu.READ_HOLDING, 2)


def test_wt901_data_registers_and_scales():
    twin = Wt901Twin(**QUIET)
    twin.temperature_c = 25.0
    twin.set_pose(30.0, -45.0, 90.0)
    words = [signed(w) for w in read(twin, 0x34, 13)]      # AX..TEMP in one read
    assert words[9:12] == [round(30 * 32768 / 180), round(-45 * 32768 / 180),
                           round(90 * 32768 / 180)]         # Roll, Pitch, Yaw: /32768*180 deg
    assert words[12] == 2500                                 # TEMP /100 degC
    twin.set_pose(0.0, 0.0, 90.0, gyro_dps=(0.0, 0.0, 100.0))
    words = [signed(w) for w in read(twin, 0x34, 6)]
    assert words[:3] == [0, 0, 2048]                         # AZ: 1 g = 32768 / 16
    assert words[5] == round(100 * 32768 / 2000)             # GZ: /32768*2000 deg/s
    q = [signed(w) for w in read(twin, 0x51, 4)]             # q0..q3 /32768, yaw 90 deg
    assert q == [round(32768 * np.cos(np.pi / 4)), 0, 0, round(32768 * np.sin(np.pi / 4))]


def test_wt901_calsw_codes():
    twin = Wt901Twin(**QUIET)
    twin.acc_bias_g = np.array([0.05, 0.0, 0.0])
    twin.set_pose(0.0, 0.0, 75.0)
    unlock(twin)
    write(twin, 0x01, 2)                        # magnetometer calibration
    assert twin.calsw_mode == "magnetometer calibration"
    assert signed(read(twin, 0x34)[0]) == round(0.05 * 32768 / 16)
    write(twin, 0x01, 1)                        # accelerometer calibration
    assert read(twin, 0x34) == [0]
    assert signed(read(twin, 0x3F)[0]) == round(75 * 32768 / 180)
    write(twin, 0x01, 4)                        # heading reset: yaw 0
    assert read(twin, 0x3F) == [0]


def test_wt901_baud_and_address_codes_apply_after_reboot():
    twin = Wt901Twin(**QUIET)
    unlock(twin)
    write(twin, 0x04, 3)                        # BAUD code 3 = 19200
    write(twin, 0x1A, 0x51)                     # IICADDR
    write(twin, 0x00, 0x0000)                   # SAVE to flash
    assert (twin.unit, twin.line.baudrate) == (0x50, 9600)
    write(twin, 0x00, 0x00FF)                   # SAVE_SWRST: reboot
    assert (twin.unit, twin.line) == (0x51, LineSettings(19200, "N", 1))
    assert twin.reboots == 1 and read(twin, 0x69) == [0]   # locked again


# -- laser sensors and the strain gateway ---------------------------------------------------
@pytest.mark.parametrize("profile, unit, function, address", [
    ("generic", 1, rtu.READ_HOLDING, 0x0000), ("wt53r", 0x50, rtu.READ_HOLDING, 0x34),
    ("rf602", 1, rtu.READ_INPUT, 6)])
def test_laser_models_serve_their_manuals_register(profile, unit, function, address):
    twin = LaserTwin(None, {"profile": profile, "range_mm": 100.0}, distance_mm=50.0)
    assert twin.unit == unit
    words = read(twin, address, 2 if profile == "generic" else 1, function)
    # generic: int32 mm, high word first; WT53R: uint16 mm; RF602: D = X / S * 16384
    expected = {"generic": [0, 50], "wt53r": [50], "rf602": [8192]}[profile]
    assert words == expected


def test_rf602_range_sits_below_the_measured_value():
    twin = LaserTwin(None, {"profile": "rf602", "range_mm": 25.0, "address": 5},
                     distance_mm=12.5)
    assert read(twin, 4, 2, rtu.READ_INPUT) == [25, 8192]
    with pytest.raises(ConfigError, match="range_mm"):
        LaserTwin(None, {"profile": "rf602"})


def test_strain_channel_map_from_configuration():
    twin = StrainTwin(1)                        # A and B, one i16 holding register each
    twin.set_all({"A": 120.0, "B": -35.0})
    assert [signed(w) for w in read(twin, 0, 2)] == [120, -35]
    wide = StrainTwin(1, {"function": 4, "channels": [
        {"name": "S1", "address": 10, "dtype": "i32", "scale_ue": 0.5}]})
    wide.set_microstrain("S1", -1000.0)          # -2000 counts, high word first
    assert read(wide, 10, 2, rtu.READ_INPUT) == [0xFFFF, 0x10000 - 2000]


# -- the drivers against the manuals' twins ---------------------------------------------------
def b2_bus(name: str, twin: AsdB2Twin) -> SimBus:
    bus = SimBus(name, LineSettings(115200, "N", 2))
    bus.add(twin)
    return bus


async def test_driver_sets_and_disarms_the_watchdog_at_p3_03_and_p3_04(bus_link):
    twin = AsdB2Twin(1)
    options = AsdB2Options(comm_fault_stop=1, comm_watchdog=5)
    async with bus_link(b2_bus("manual-b2-wd", twin)) as link:
        drive = AsdB2(link.channel(device_settings("leg1", 1, timeout_s=0.2)), options)
        await drive.connect()
        assert (twin.holding[0x0306], twin.holding[0x0308]) == (1, 0)   # disarmed at connect
        await drive.arm_watchdog()
        assert (twin.holding[0x0306], twin.holding[0x0308]) == (1, 5)
        await drive.verify()          # a mid-session check expects the armed value back
        await drive.disarm_watchdog()
        await drive.verify()
    assert (twin.holding[0x0306], twin.holding[0x0308]) == (1, 0)


async def test_driver_reads_the_alarm_number_the_drive_shows(bus_link):
    twin = AsdB2Twin(1)
    async with bus_link(b2_bus("manual-b2-al", twin)) as link:
        drive = AsdB2(link.channel(device_settings("leg1", 1, timeout_s=0.2)))
        twin.inject_alarm(20)
        code, meaning = await drive.read_alarm()
    assert (code, meaning) == (20, "serial communication time out")


async def test_driver_calibrates_the_accelerometer_with_calsw_1(bus_link):
    bus = SimBus("manual-imu", LineSettings(115200, "N", 1))
    twin = bus.add(Wt901Twin(commissioned=True, **QUIET))
    twin.acc_bias_g = np.array([0.05, -0.03, 0.02])
    async with bus_link(bus) as link:
        imu = Wt901(link.channel(settings_defaults("imu")),
                    Wt901Options(unlock_pause_s=0.0, calibration_s=0.0))
        await imu.calibrate_accel()
    calsw = [r.values[0] for r in twin.log if r.function == rtu.WRITE_SINGLE and r.address == 1]
    assert calsw == [1, 0]                      # calibrate, then back to normal
    assert read(twin, 0x34, 3) == [0, 0, 2048]
