"""ASD-B2: register map and codecs, the manual's frames, twin physics, and the driver-vs-twin
contract over both links (``bus_link`` runs each contract test on sim:// and on a pty)."""
from __future__ import annotations

import asyncio
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from seabench.drivers import rtu
from seabench.drivers.asd_b2 import (AsdB2, AsdB2Feedback, AsdB2Map, AsdB2Options, Screw,
                            commissioning_plan, apply_plan, decode_feedback, device_settings,
                            param_address, param_name)
from seabench.drivers.errors import DeviceRejected, DeviceTimeout
from seabench.drivers.rtu import LineSettings, Request
from fixtures import asd_b2_frames as frames
from seabench.sim.asd_b2 import AsdB2Twin, lag_with_rate_limit
from seabench.sim.bus import SimBus

M = AsdB2Map


# -- helpers ---------------------------------------------------------------------------------
def write(twin: AsdB2Twin, param: str, value: int) -> bytes:
    """Write a parameter the way the bus would (FC06, or FC10 for 32-bit ones)."""
    reg = M.param(param)
    words = reg.raw_to_words(value)
    fc = rtu.WRITE_SINGLE if len(words) == 1 else rtu.WRITE_MULTIPLE
    return twin.handle(Request(twin.unit, fc, reg.address, len(words), tuple(words)))


def running_twin(speed_rpm: float, **kw) -> AsdB2Twin:
    """A twin set up as connect() + servo_on() would leave it (DI1 SON, DI3 SPD0, DI4 SPD1)."""
    twin = AsdB2Twin(1, **kw)
    for param, value in [("P2-30", 5), ("P2-12", 0x0114), ("P2-13", 0x0115), ("P4-07", 0x0004),
                         ("P3-06", 0x001D), ("P1-01", 0x0004), ("P4-07", 0x0005)]:
        write(twin, param, value)
    write(twin, "P1-09", int(round(speed_rpm * 10)))
    return twin


def run_for(twin: AsdB2Twin, seconds: float, dt: float = 1e-3) -> None:
    for _ in range(int(round(seconds / dt))):
        twin.step(dt)


def settings(name: str, unit: int, **kw):
    """ASD-B2 link settings with a timeout that survives a loaded CI machine on the pty."""
    kw.setdefault("timeout_s", 0.2)
    return device_settings(name, unit, **kw)


def bus_with(*twins: AsdB2Twin, line: LineSettings | None = None) -> SimBus:
    bus = SimBus("b2-test", line or LineSettings(115200, "N", 2))
    for t in twins:
        bus.add(t)
    return bus


# -- addressing and codecs -----------------------------------------------------------------------
@pytest.mark.parametrize("name, address", [
    ("P0-01", 0x0002), ("P0-09", 0x0012), ("P0-17", 0x0022), ("P0-46", 0x005C),
    ("P1-01", 0x0102), ("P1-09", 0x0112), ("P1-44", 0x0158), ("P2-10", 0x0214),
    ("P2-30", 0x023C), ("P2-36", 0x0248), ("P3-00", 0x0300), ("P3-06", 0x030C),
    ("P4-07", 0x040E)])
def test_parameter_addresses_follow_group_index_rule(name, address):
    assert param_address(name) == address
    assert M.param(name).address == address
    assert param_name(address) == name


@pytest.mark.parametrize("bad", ["P3-0", "P8-00", "3-00", "P3_00", "P3-100"])
def test_malformed_parameter_names_are_rejected(bad):
    with pytest.raises(ValueError, match="P<group"):
        param_address(bad)


def test_32_bit_parameters_are_low_word_first():
    for reg in (M.monitor_1, M.speed_cmd_1, M.egear_num):
        assert reg.words == 2 and reg.word_order == "little"
    assert M.speed_cmd_1.encode(300.0) == [0x0BB8, 0x0000]
    assert M.speed_cmd_1.encode(-0.1) == [0xFFFF, 0xFFFF]


@given(st.integers(-(2 ** 31), 2 ** 31 - 1))
def test_int32_codec_round_trips_low_word_first(raw):
    words = M.monitor_1.raw_to_words(raw)
    assert words == [raw & 0xFFFF, (raw >> 16) & 0xFFFF]
    assert M.monitor_1.words_to_raw(words) == raw


@given(st.floats(-6000, 6000, allow_nan=False))
def test_speed_command_codec_round_trips_to_a_tenth_rpm(rpm):
    assert abs(M.speed_cmd_1.decode(M.speed_cmd_1.encode(rpm)) - rpm) <= 0.05 + 1e-9


screws = st.builds(Screw, st.floats(1, 50), st.floats(0.2, 20), st.integers(1000, 10 ** 7),
                   st.booleans())


@given(screws, st.floats(-2000, 2000, allow_nan=False))
def test_puu_mm_round_trip(screw, mm):
    assert math.isclose(screw.puu_to_mm(screw.mm_to_puu(mm)), mm, rel_tol=1e-9, abs_tol=1e-9)
    # one motor rev of PUU is one lead/gear of travel, with the sign of invert
    one_rev = screw.puu_to_mm(screw.puu_per_rev)
    assert math.isclose(abs(one_rev), screw.lead_mm / screw.gear_ratio)
    assert (one_rev < 0) == screw.invert
    assert math.isclose(screw.rpm_to_mm_s(60.0), one_rev)


@given(st.lists(st.integers(-(2 ** 31), 2 ** 31 - 1), min_size=5, max_size=5))
def test_feedback_decodes_each_monitor_by_its_code(raws):
    words = [w for r in raws for w in M.monitor_1.raw_to_words(r)]
    screw = Screw(10.0, 1.0, 100_000)
    fb = decode_feedback(words, (0, 7, 11, 12, 2), screw)
    assert fb.raw == tuple(raws)
    assert fb.position_puu == raws[0] and fb.following_error_puu == raws[4]
    assert math.isclose(fb.speed_rpm, raws[1] * 0.1)
    assert math.isclose(fb.position_mm, raws[0] / 10_000)
    assert (fb.torque_pct, fb.load_pct) == (raws[2], raws[3])


# -- the manual's frames -------------------------------------------------------------------------
def test_manual_frames_match_our_encoder():
    assert rtu.encode_read(1, rtu.READ_HOLDING, 0x0200, 2) == frames.FC03_REQUEST
    assert rtu.encode_read_response(1, rtu.READ_HOLDING, list(frames.FC03_WORDS)) == \
        frames.FC03_RESPONSE
    assert rtu.encode_write_single(1, 0x0200, 0x0064) == frames.FC06_REQUEST
    words = M.speed_cmd_1.raw_to_words(frames.FC10_RAW)
    assert rtu.encode_write_multiple(1, M.speed_cmd_1.address, words) == frames.FC10_REQUEST
    assert rtu.encode_write_response(1, rtu.WRITE_MULTIPLE, 0x0112, 2) == frames.FC10_RESPONSE
    assert rtu.crc16(frames.CRC_EXAMPLE_REQUEST[:-2]) == frames.CRC_EXAMPLE_VALUE


def test_twin_answers_the_manual_frames_byte_for_byte():
    twin = AsdB2Twin(1)
    twin.holding[0x0200], twin.holding[0x0201] = frames.FC03_WORDS
    assert twin.handle(rtu.decode_request(frames.FC03_REQUEST)) == frames.FC03_RESPONSE
    assert twin.handle(rtu.decode_request(frames.FC06_REQUEST)) == frames.FC06_RESPONSE
    assert twin.get(M.position_gain) == 100
    assert twin.handle(rtu.decode_request(frames.FC10_REQUEST)) == frames.FC10_RESPONSE
    assert twin.get(M.speed_cmd_1) == pytest.approx(300.0)


def test_twin_rejects_more_than_ten_words_with_exception_03():
    twin = AsdB2Twin(1)
    reply = twin.handle(Request(1, rtu.READ_HOLDING, 0x0012, 11))
    assert reply == rtu.encode_exception(1, rtu.READ_HOLDING, 3)
    assert twin.handle(Request(1, rtu.READ_HOLDING, 0x0012, 10))[2] == 20
    reply = twin.handle(Request(1, rtu.WRITE_MULTIPLE, 0x0112, 11, (0,) * 11))
    assert reply == rtu.encode_exception(1, rtu.WRITE_MULTIPLE, 3)


# -- twin: physics (dt injected, no sleeping) ---------------------------------------------------------
def test_speed_loop_is_a_first_order_lag():
    twin = running_twin(1000.0, accel_max_rpm_s=1e9)
    run_for(twin, twin.speed_tau_s)
    assert twin.speed_rpm == pytest.approx(1000 * (1 - math.exp(-1)), rel=1e-6)
    run_for(twin, 10 * twin.speed_tau_s)
    assert twin.speed_rpm == pytest.approx(1000, abs=0.1)


def test_acceleration_is_capped():
    twin = running_twin(3000.0)
    run_for(twin, 0.010)
    assert twin.speed_rpm == pytest.approx(30000 * 0.010, rel=1e-6)


@given(v0=st.floats(-3000, 3000), target=st.floats(-3000, 3000), dt=st.floats(1e-4, 0.2))
def test_exact_speed_loop_matches_a_fine_numerical_integration(v0, target, dt):
    tau, cap = 0.008, 30000.0
    v, revs, accel = lag_with_rate_limit(v0, target, dt, tau, cap)
    n = 4000
    h = dt / n
    vn, rn = v0, 0.0
    for _ in range(n):  # midpoint rule on v' = clamp((target - v) / tau, -cap, cap)
        f = max(-cap, min(cap, (target - vn) / tau))
        vm = vn + 0.5 * h * f
        fm = max(-cap, min(cap, (target - vm) / tau))
        rn += vm * h / 60
        vn += h * fm
    assert v == pytest.approx(vn, abs=1e-3 * (1 + abs(target - v0)))
    assert revs == pytest.approx(rn, abs=1e-5 * (1 + abs(v0) + abs(target)) * max(dt, 1e-3))
    assert abs(accel) <= cap + 1e-6
    assert accel == pytest.approx(max(-cap, min(cap, (target - v) / tau)), abs=1e-6 * cap)


def test_motion_does_not_depend_on_how_time_is_cut_into_steps():
    """The twin integrates lazily and exactly: 1 ms steps, 50 ms steps and one long step give
    the same state, with a command change in the middle."""
    states = []
    for dt in (1e-3, 0.05, 0.3):
        twin = running_twin(1500.0)
        run_for(twin, 0.3, dt)
        write(twin, "P1-09", -8000)  # -800 rpm
        run_for(twin, 0.3, dt)
        states.append((twin.position_mm, twin.speed_rpm, twin.monitor_raw(2)))
    for other in states[1:]:
        assert other[0] == pytest.approx(states[0][0], abs=1e-9)
        assert other[1] == pytest.approx(states[0][1], abs=1e-9)
        assert other[2] == states[0][2]


def test_speed_integrates_to_position_consistently_with_the_driver_conversion():
    twin = running_twin(600.0)  # 10 rev/s on a 10 mm lead: 100 mm/s
    run_for(twin, 1.0)
    assert 98.0 < twin.position_mm < 100.0
    screw = Screw.of(AsdB2Options())
    assert screw.puu_to_mm(twin.monitor_raw(0)) == pytest.approx(twin.position_mm, abs=1e-4)
    assert twin.monitor_raw(7) == 6000 and twin.speed_mm_s == pytest.approx(100.0)
    # the deviation monitor holds the lag: commanded integral minus actual
    assert screw.puu_to_mm(twin.monitor_raw(2)) == pytest.approx(100.0 - twin.position_mm,
                                                                 abs=1e-3)


def test_no_motion_with_the_servo_off():
    twin = running_twin(1000.0)
    write(twin, "P4-07", 0x0004)  # SON=0
    run_for(twin, 0.2)
    assert twin.position_mm == 0.0 and not twin.servo_on


@pytest.mark.parametrize("invert, start_mm, rpm, alarm", [
    (False, 249.0, 600.0, 15), (False, 1.0, -600.0, 14),
    (True, 249.0, -600.0, 14), (True, 1.0, 600.0, 15)])
def test_end_stop_stops_the_motor_and_raises_a_limit_alarm(invert, start_mm, rpm, alarm):
    twin = running_twin(rpm, options=AsdB2Options(invert=invert))
    twin.position_mm = start_mm
    run_for(twin, 0.1)
    assert twin.alarm == alarm and not twin.servo_on and twin.speed_rpm == 0.0
    assert twin.position_mm == pytest.approx(250.0 if start_mm > 100 else 0.0)
    write(twin, "P4-07", 0x0015)  # ARST (DI5, factory a-contact) rising edge
    assert twin.alarm == 0


def test_stroke_limits_are_settable():
    twin = running_twin(600.0)
    twin.stroke_max_mm = 5.0
    run_for(twin, 0.2)
    assert twin.alarm == 15 and twin.position_mm == pytest.approx(5.0)


def test_torque_from_external_load_and_acceleration():
    """Torque in % of rated, from first principles: over one motor turn a screw of lead L
    moves an axial force F by L, so (losses neglected) the motor torque is F * L / (2 pi);
    accelerating adds J * alpha. The twin's drive: 0.64 N m rated (the 200 W motor), 5e-5
    kg m^2 reflected inertia, 10 mm lead, acceleration capped at 30000 rpm/s."""
    rated_nm, inertia_kg_m2, lead_m, force_n = 0.64, 5e-5, 0.010, 200.0
    twin = running_twin(0.0)
    twin.load_force_n = force_n
    run_for(twin, 0.01)
    load_pct = force_n * lead_m / (2 * math.pi) / rated_nm * 100    # 0.318 N m of 0.64
    assert twin.torque_pct == pytest.approx(load_pct)
    assert twin.monitor_raw(54) == round(twin.torque_pct * 10)
    write(twin, "P1-09", 30000)
    run_for(twin, 0.005)  # still accelerating at the cap
    alpha_rad_s2 = 30000 / 60 * 2 * math.pi
    inertial_pct = inertia_kg_m2 * alpha_rad_s2 / rated_nm * 100
    assert twin.torque_pct == pytest.approx(load_pct + inertial_pct, rel=1e-3)


def test_comm_watchdog_raises_al020():
    twin = running_twin(100.0)
    write(twin, "P3-03", 1)
    write(twin, "P3-04", 1)
    run_for(twin, 0.9)
    assert twin.alarm == 0
    run_for(twin, 0.2)
    assert twin.alarm == 20 and not twin.servo_on


def test_eeprom_is_written_unless_p2_30_is_5_and_ram_values_are_lost_at_power_off():
    twin = AsdB2Twin(1)
    write(twin, "P1-09", 1234)  # a careless cyclic write before P2-30=5
    assert twin.eeprom_writes == 1
    write(twin, "P2-30", 5)
    write(twin, "P1-09", 999)
    write(twin, "P3-06", 0x000D)
    assert twin.eeprom_writes == 1
    twin.power_cycle()
    assert twin.get(M.speed_cmd_1) == pytest.approx(123.4)  # the EEPROM value
    assert twin.get(M.di_software_mask) == 0 and twin.get(M.param_inhibit) == 0


def test_comm_parameters_take_effect_only_after_power_cycle():
    twin = AsdB2Twin(commissioned=False)
    assert (twin.unit, twin.line) == (0x7F, LineSettings(38400, "N", 2))
    assert twin.get(M.comm_mechanism) == 1
    write(twin, "P3-00", 4)
    write(twin, "P3-01", 0x0055)
    write(twin, "P3-02", 0x0077)
    assert (twin.unit, twin.line.baudrate) == (0x7F, 38400)
    twin.power_cycle()
    assert (twin.unit, twin.line) == (4, LineSettings(115200, "E", 1))
    assert write(twin, "P3-01", 0x0066)[1] == 0x86  # baud code 6 does not exist: exception


def test_wildcard_address_ff_is_answered_with_the_request_address():
    twin = AsdB2Twin(commissioned=False)
    assert twin.accepts(0xFF) and not twin.accepts(1)
    reply = twin.handle(Request(0xFF, rtu.READ_HOLDING, 0x0300, 1))
    assert rtu.decode_response(Request(0xFF, rtu.READ_HOLDING, 0x0300, 1), reply) == [0x7F]


# -- driver vs twin over both links ---------------------------------------------------------------
async def connected(link, twin: AsdB2Twin, options: AsdB2Options | None = None) -> AsdB2:
    drive = AsdB2(link.channel(settings("leg1", twin.unit)), options)
    await drive.connect()
    return drive


async def test_connect_configures_speed_mode_without_wearing_the_eeprom(bus_link):
    twin = AsdB2Twin(1)
    async with bus_link(bus_with(twin)) as link:
        await connected(link, twin)
    assert twin.write_log[0] == (M.param_inhibit.address, (5,))
    assert twin.eeprom_writes == 0
    assert [twin.get(r) for r in (M.monitor_select_1, M.monitor_select_2, M.monitor_select_3,
                                  M.monitor_select_4, M.monitor_select_5)] == [0, 7, 11, 12, 2]
    assert [twin.get(M.param(p)) for p in ("P2-10", "P2-12", "P2-13", "P2-14")] == \
        [0x0101, 0x0114, 0x0115, 0x0102]
    order = [a for a, _ in twin.write_log]
    assert order.index(M.di_software_state.address) < order.index(M.di_software_mask.address)
    assert twin.get(M.di_software_mask) == 0x001D and not twin.servo_on
    assert (twin.get(M.control_mode), twin.get(M.comm_fault_mode), twin.get(M.comm_watchdog)) \
        == (0x0004, 1, 0)   # P3-03 set; P3-04 armed by whoever feeds the drive


async def test_speed_command_moves_the_cylinder_and_feedback_agrees(bus_link):
    twin = AsdB2Twin(1)
    async with bus_link(bus_with(twin)) as link:
        drive = await connected(link, twin)
        await drive.servo_on()
        assert await drive.set_speed_mm_s(50.0) == pytest.approx(50.0)
        t_cmd = asyncio.get_running_loop().time()
        assert twin.get(M.speed_cmd_1) == pytest.approx(300.0)
        await asyncio.sleep(0.25)
        before_s = asyncio.get_running_loop().time() - t_cmd
        moving = await drive.read_feedback()
        after_s = asyncio.get_running_loop().time() - t_cmd
        assert moving.speed_mm_s == pytest.approx(50.0, abs=0.05)
        # the twin sampled its position when the request reached it, somewhere between the two
        # clock readings: 50 mm/s for that time, less the speed loop's lag (~0.5 mm)
        assert moving.position_mm > 5.0
        assert 50.0 * before_s - 2.0 < moving.position_mm < 50.0 * after_s + 0.5
        await drive.set_speed_rpm(0.0)
        await asyncio.sleep(0.1)  # the lag's tail: 300 rpm * exp(-90 ms / 8 ms) < 0.05 rpm
        still = await drive.read_feedback()
        twin_mm = twin.position_mm
        await drive.stop()
    assert isinstance(still, AsdB2Feedback) and still.speed_rpm == 0.0
    assert still.position_mm == pytest.approx(twin_mm, abs=2e-4)
    assert still.following_error_mm == pytest.approx(0.0, abs=0.5)
    assert not twin.servo_on


async def test_feedback_follows_the_selected_monitor_codes(bus_link):
    twin = AsdB2Twin(1)
    twin.load_force_n = 200.0
    options = AsdB2Options(monitor_codes=(7, 54, 0, 12, 1))
    async with bus_link(bus_with(twin)) as link:
        drive = await connected(link, twin, options)
        await drive.servo_on()
        await asyncio.sleep(0.03)
        fb = await drive.read_feedback()
    assert fb.speed_rpm == 0.0 and fb.position_puu == 0
    # 200 N on a 10 mm lead is 200 * 0.010 / (2 pi) N m of the 0.64 N m rated (see
    # test_torque_from_external_load_and_acceleration); code 54 counts 0.1 %
    assert fb.torque_pct == pytest.approx(200 * 0.010 / (2 * math.pi) / 0.64 * 100, abs=0.05)
    assert fb.load_pct is not None and fb.following_error_puu is None
    assert fb.t_s is not None


async def test_speed_beyond_the_limit_is_refused_or_clamped(bus_link):
    twin = AsdB2Twin(1)
    async with bus_link(bus_with(twin)) as link:
        drive = await connected(link, twin)
        writes = len(twin.write_log)
        with pytest.raises(ValueError, match=r"P1-09.*3500 rpm outside ±3000 rpm"):
            await drive.set_speed_rpm(3500.0)
        assert len(twin.write_log) == writes
        assert await drive.set_speed_rpm(-3500.0, clamp=True) == -3000.0
    assert twin.get(M.speed_cmd_1) == pytest.approx(-3000.0)


@pytest.mark.parametrize("method", ["arst_di", "write_p0_01"])
async def test_alarm_read_and_reset(bus_link, method):
    twin = AsdB2Twin(1)
    async with bus_link(bus_with(twin)) as link:
        drive = await connected(link, twin, AsdB2Options(alarm_reset=method))
        await drive.servo_on()
        twin.inject_alarm(13)
        assert await drive.read_alarm() == (13, "emergency stop activated")
        assert not twin.servo_on
        assert await drive.reset_alarm() == (0, "no alarm")
        assert not twin.servo_on  # the reset drops SON: no surprise restart
        await drive.servo_on()
        assert twin.servo_on


async def test_end_stop_alarm_seen_through_the_driver(bus_link):
    twin = AsdB2Twin(1)
    twin.position_mm = 249.0
    async with bus_link(bus_with(twin)) as link:
        drive = await connected(link, twin)
        await drive.servo_on()
        await drive.set_speed_mm_s(100.0)
        await asyncio.sleep(0.1)
        assert await drive.read_alarm() == (15, "forward inhibit limit")
        fb = await drive.read_feedback()
        info = await drive.describe()
    assert fb.speed_rpm == 0.0 and fb.position_mm == pytest.approx(250.0, abs=1e-3)
    assert info["alarm"] == "AL015 forward inhibit limit" and info["servo_on"] is False


async def test_long_reads_are_split_and_a_forced_11_word_read_gets_exception_03(bus_link):
    a, b = AsdB2Twin(1), AsdB2Twin(2)
    async with bus_link(bus_with(a, b)) as link:
        split = link.channel(settings("leg1", 1))
        before = a.requests
        words = await split.read(0x0000, 25, name="P0-00..P0-12")
        assert len(words) == 25 and a.requests - before == 3
        raw = link.channel(settings("leg2", 2, max_read_words=125))
        with pytest.raises(DeviceRejected) as err:
            await raw.read(0x0012, 11, name="P0-09")
    assert err.value.code == 3
    text = str(err.value)
    assert "bus b2-test" in text and "unit 2" in text and "leg2, ASD-B2" in text
    assert "0x0012 P0-09" in text


async def test_commissioning_a_factory_drive_with_the_plan(bus_link):
    twin = AsdB2Twin(commissioned=False)
    old = LineSettings(38400, "N", 2)
    async with bus_link(bus_with(twin, line=old)) as link:
        wildcard = link.channel(settings("scan", 0xFF))
        assert await wildcard.read(M.comm_address.address, 1, name="P3-00") == [0x7F]
        factory = link.channel(settings("new", 0x7F, retries=0))
        assert (await AsdB2(factory).describe())["address"] == 0x7F
        await apply_plan(factory, commissioning_plan(0x7F, 3, 115200, "8N2"))
        assert twin.unit == 0x7F  # nothing changes before the power cycle
        twin.power_cycle()
        with pytest.raises(DeviceTimeout, match="unit 127"):
            await factory.read(M.comm_address.address, 1, name="P3-00")
    async with bus_link(bus_with(twin, line=LineSettings(115200, "N", 2))) as link:
        drive = AsdB2(link.channel(settings("leg3", 3)))
        await drive.connect()
        info = await drive.describe()
    assert info["address"] == 3 and info["alarm"] == "AL000 no alarm"
    assert (twin.get(M.comm_baud), twin.get(M.comm_protocol), twin.get(M.comm_mechanism)) == \
        (0x0055, 0x0066, 0)
    assert twin.get(M.di_software_mask) == 0x001D


async def test_factory_drive_is_deaf_at_another_baud(bus_link):
    twin = AsdB2Twin(commissioned=False)
    bus = bus_with(twin)  # 115200
    async with bus_link(bus) as link:
        ch = link.channel(device_settings("new", 0x7F, timeout_s=0.03, retries=0))
        with pytest.raises(DeviceTimeout):
            await ch.read(M.alarm_code.address, 1, name="P0-01")
    assert bus.counters.baud_mismatch >= 1


async def test_alarm_number_encoding_is_configurable(bus_link):
    twin = AsdB2Twin(1, options=AsdB2Options(alarm_code_hex=True))
    async with bus_link(bus_with(twin)) as link:
        drive = AsdB2(link.channel(settings("leg1", 1)), AsdB2Options(alarm_code_hex=True))
        twin.inject_alarm(20)
        assert await drive.read_alarm() == (20, "serial communication time out")
        assert twin.holding[M.alarm_code.address] == 0x20


def test_drive_needs_ten_ms_of_silence_before_a_request():
    twin = AsdB2Twin(1)
    bus = bus_with(twin)
    req = rtu.encode_read(1, rtu.READ_HOLDING, M.alarm_code.address, 1)
    first = bus.exchange(req, 0.0)
    assert first.reply is not None
    lost = bus.exchange(req, first.t_reply_end_s + 0.002)
    assert lost.reply is None and bus.counters.silence_violations == 1
    # the lost frame was itself traffic: the 10 ms count from its end
    assert bus.exchange(req, lost.t_request_end_s + 0.0101).reply is not None
    assert device_settings("leg1", 1).silence_s == pytest.approx(0.010)


# -- commissioning plan (pure) -------------------------------------------------------------------
def test_commissioning_plan_contents_and_order():
    plan = commissioning_plan(0x7F, 3, 115200, "8E1")
    by = {w.parameter: w for w in plan}
    assert plan[0].parameter == "P2-30" and plan[0].value == 0
    assert plan[-1].parameter == "P3-00" and plan[-1].value == 3
    assert by["P3-01"].value == 0x0055 and by["P3-01"].address == 0x0302
    assert by["P3-02"].value == 0x0077 and by["P3-05"].value == 0
    assert by["P2-10"].value == 0x0101 and by["P2-12"].value == 0x0114
    assert all(w.unit == 0x7F and w.description for w in plan)
    assert commissioning_plan(1, 2, 38400)[-2].value == 0x0033


@pytest.mark.parametrize("args, param", [((0x7F, 3, 14400), "P3-01"), ((0x7F, 0, 9600), "P3-00"),
                                         ((0x7F, 3, 9600, "7N2"), "P3-02")])
def test_commissioning_plan_rejects_bad_values(args, param):
    with pytest.raises(ValueError, match=param):
        commissioning_plan(*args)
