"""The configuration refuses nonsense before anything opens a port: leg roles, units a device
cannot have, and limits that are not finite or outside what the bench can physically do. Each
refusal names the file, the line, the field (or device) and what is allowed."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from seabench.bench.config import parse_config
from seabench.drivers.errors import ConfigError

ROOT = Path(__file__).resolve().parent.parent
SIM = (ROOT / "config" / "bench.sim.toml").read_text()


def device_block(text: str, name: str) -> str:
    """The ``[[devices]]`` table of device NAME, as it stands in TOML text."""
    m = re.search(r'\[\[devices\]\]\nname = "' + name + r'"\n.*?(?=\n\[\[devices\]\]|\Z)', text,
                  re.S)
    assert m, name
    return m.group(0)


def with_device(name: str, old: str, new: str, text: str = SIM) -> str:
    """TEXT with ``old`` replaced by ``new`` inside device NAME's table only."""
    block = device_block(text, name)
    assert old in block, (name, old)
    return text.replace(block, block.replace(old, new, 1))


def with_value(section: str, key: str, value: str, text: str = SIM) -> str:
    """TEXT with ``[section] key = value``, replacing the key if the section has it."""
    header = f"[{section}]\n"
    if header not in text:
        return text.rstrip("\n") + f"\n\n{header}{key} = {value}\n"
    head, _, rest = text.partition(header)
    body, sep, tail = rest.partition("\n[")
    if re.search(rf"^{key}\s*=", body, re.M):
        body = re.sub(rf"^{key}\s*=.*$", f"{key} = {value}", body, count=1, flags=re.M)
    else:
        body = f"{key} = {value}\n" + body
    return head + header + body + sep + tail


def refusal(text: str) -> str:
    with pytest.raises(ConfigError) as err:
        parse_config(text, "bench.toml")
    return str(err.value)


def line_of(text: str, needle: str, after: str = "") -> int:
    """Line number of the first line holding NEEDLE, after the first holding AFTER."""
    lines = text.splitlines()
    start = next(i for i, ln in enumerate(lines) if after in ln) if after else 0
    return next(i for i, ln in enumerate(lines[start:], start + 1) if needle in ln)


def test_the_shipped_configs_are_valid():
    for name in ("bench.sim.toml", "bench.example.toml"):
        cfg = parse_config((ROOT / "config" / name).read_text(), name)
        assert [d.role for d in cfg.legs()] == [f"leg{i}" for i in range(1, 7)]


# -- roles ---------------------------------------------------------------------------------
def test_two_devices_with_role_leg1_are_refused():
    text = with_device("leg2", 'role = "leg2"', 'role = "leg1"')
    line = line_of(text, "role =", after='name = "leg2"')
    assert refusal(text) == (f"bench.toml:{line}: devices[1] (leg2): role 'leg1' is already "
                             f"devices[0] (leg1); one device per role")


def test_a_missing_leg_is_refused():
    text = SIM.replace(device_block(SIM, "leg6") + "\n", "")
    assert 'name = "leg6"' not in text
    msg = refusal(text)
    assert msg.startswith("bench.toml: devices: no device has role leg6")
    assert "leg1..leg6, load, attitude and laser once each" in msg


def test_leg7_is_refused_naming_the_allowed_roles():
    text = with_device("leg6", 'role = "leg6"', 'role = "leg7"')
    line = line_of(text, 'role = "leg7"')
    assert refusal(text) == (f"bench.toml:{line}: devices[5] (leg6): role 'leg7' is not one of "
                             f"leg1..leg6, load, attitude, laser, strain")


@pytest.mark.parametrize("typo", ["legs1", "Leg1", "leg 1", "lasers", "imu"])
def test_a_role_typo_is_refused(typo):
    msg = refusal(with_device("leg1", 'role = "leg1"', f'role = "{typo}"'))
    assert f"devices[0] (leg1): role {typo!r} is not one of leg1..leg6" in msg


@pytest.mark.parametrize("device, role, kind, has", [
    ("load", "laser", "laser", "asd-b2"),
    ("laser", "leg1", "asd-b2", "laser"),
    ("strain", "attitude", "wt901c485", "strain"),
])
def test_a_role_on_a_device_of_the_wrong_kind_is_refused(device, role, kind, has):
    text = with_device(device, f'role = "{device}"', f'role = "{role}"')
    msg = refusal(text)
    assert f"role '{role}' needs a {kind} device, not {has}" in msg
    line = line_of(text, "role =", after=f'name = "{device}"')
    assert msg.startswith(f"bench.toml:{line}: devices[")


@pytest.mark.parametrize("device", ["load", "attitude", "laser"])
def test_the_load_attitude_and_laser_roles_are_needed(device):
    msg = refusal(with_device(device, f'role = "{device}"', 'role = ""'))
    assert f"no device has role {device}" in msg


def test_a_bench_without_a_modbus_strain_device_is_valid():
    """The paper's DH5902N has no Modbus: its data come from DHDAS exports after the run."""
    text = SIM.replace(device_block(SIM, "strain"), "")
    cfg = parse_config(text, "bench.toml")
    assert not cfg.by_role("strain") and len(cfg.devices) == 9


# -- units -----------------------------------------------------------------------------------
def test_a_duplicate_unit_on_one_bus_is_refused():
    text = with_device("leg2", "unit = 2", "unit = 1")
    line = line_of(text, "unit =", after='name = "leg2"')
    assert refusal(text) == (f"bench.toml:{line}: devices[1] (leg2): unit 1 on bus legs-a "
                             f"already used by leg1")


def test_two_bus_names_on_one_port_are_refused():
    """Otherwise leg1 and leg3 could share a unit on the same wire unnoticed."""
    msg = refusal(SIM.replace('port = "sim://legs-b"', 'port = "sim://legs-a"'))
    assert "buses.legs-b: port sim://legs-a is already bus legs-a" in msg


@pytest.mark.parametrize("device, unit, bound", [
    ("leg1", "0", "greater than or equal to 1"),            # Modbus broadcast
    ("leg1", "128", "less than or equal to 127"),           # ASD-B2 P3-00 0x01..0x7F
    ("load", "0xFF", "less than or equal to 127"),          # the B2 wildcard is not an address
    ("attitude", "0x80", "less than or equal to 127"),      # WT901 IICADDR 0x01..0x7F
    ("laser", "248", "less than or equal to 247"),          # Modbus reserved 248..255
    ("strain", "0", "greater than or equal to 1"),
])
def test_a_unit_the_device_cannot_have_is_refused(device, unit, bound):
    old = re.search(r"unit = \S+", device_block(SIM, device)).group(0)
    msg = refusal(with_device(device, old, f"unit = {unit}"))
    assert re.search(rf"devices\[\d\]\.unit: Input should be {bound} \(got {int(unit, 0)}\)", msg)


def test_an_rf602_laser_takes_addresses_up_to_128():
    text = with_device("laser", 'profile = "generic"', 'profile = "rf602"')
    assert parse_config(text).by_role("laser")[0].unit == 0x10
    msg = refusal(with_device("laser", "unit = 0x10", "unit = 200", text))
    assert "unit 200: an RF602 takes addresses 1..128" in msg


# -- limits ----------------------------------------------------------------------------------
def test_a_following_error_limit_of_1e9_is_refused():
    text = with_value("loop", "following_error_limit_mm", "1e9")
    assert refusal(text) == (f"bench.toml:{line_of(text, 'following_error_limit_mm')}: "
                             "loop.following_error_limit_mm 1e+09 must be at most "
                             "platform.leg_stroke_mm 190 (a larger one never trips)")


def test_an_infinite_stale_time_is_refused():
    text = with_value("loop", "stale_sensor_s", "inf")
    assert refusal(text) == (f"bench.toml:{line_of(text, 'stale_sensor_s')}: loop.stale_sensor_s: "
                             "Input should be a finite number (got inf)")


def test_a_stale_time_above_10_s_is_refused():
    assert "loop.stale_sensor_s: Input should be less than or equal to 10 (got 11.0)" in \
        refusal(with_value("loop", "stale_sensor_s", "11.0"))


@pytest.mark.parametrize("field", [
    "base_radius_mm", "top_radius_mm", "base_half_angle_deg", "top_half_angle_deg",
    "neutral_height_mm", "leg_min_mm", "leg_stroke_mm", "leg_speed_max_mm_s", "translation_mm",
    "translation_speed_mm_s", "translation_accel_g", "rotation_deg", "rotation_speed_deg_s",
    "rotation_accel_deg_s2"])
@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_a_platform_field_must_be_finite(field, value):
    text = with_value("platform", field, value)
    assert refusal(text) == (f"bench.toml:{line_of(text, field)}: platform.{field}: "
                             f"Input should be a finite number (got {float(value)!r})")


@pytest.mark.parametrize("section, field", [
    ("loop", "rate_hz"), ("loop", "following_error_limit_mm"), ("loop", "taper_s"),
    ("recording", "flush_s"), ("sim", "leg_speed_error_pct"), ("limits", "max_motion_s"),
    ("limits", "preflight_memory_mb"), ("security", "lease_timeout_s"),
    ("buses.legs-a", "timeout_ms")])
def test_every_limit_must_be_finite(section, field):
    text = with_value(section, field, "nan")
    assert f"{section}.{field}: Input should be a finite number (got nan)" in refusal(text)


@pytest.mark.parametrize("device, option", [
    ("leg1", "screw_lead_mm = nan"), ("leg1", "max_speed_rpm = inf"),
    ("load", "arst_pulse_s = nan"), ("attitude", "rate_hz = 25.0, unlock_pause_s = nan"),
    ("laser", 'profile = "generic", rate_hz = 25.0, scale = inf'),
    ("strain", "rate_hz = nan")])
def test_device_options_must_be_finite(device, option):
    block = device_block(SIM, device)
    new = re.sub(r"options = \{.*\}", f"options = {{ {option} }}", block) if "options" in block \
        else block + f"\noptions = {{ {option} }}"
    msg = refusal(SIM.replace(block, new))
    assert re.search(r"devices\[\d\]\.options\.\w+: Input should be a finite number", msg), msg


def test_a_zero_laser_scale_is_refused():
    msg = refusal(with_device("laser", "rate_hz = 25.0 }", "rate_hz = 25.0, scale = 0 }"))
    assert "scale 0 would make every distance the offset" in msg


@pytest.mark.parametrize("section, field, value, allowed", [
    ("loop", "taper_s", "121", "less than or equal to 120"),
    ("loop", "rate_hz", "0", "greater than 0"),
    ("sim", "seed", "-1", "greater than or equal to 0"),
    ("platform", "rotation_deg", "90", "less than 90"),
])
def test_limits_outside_their_range_are_refused(section, field, value, allowed):
    assert f"{section}.{field}: Input should be {allowed}" in \
        refusal(with_value(section, field, value))


def test_a_stroke_longer_than_the_retracted_leg_is_refused():
    msg = refusal(with_value("platform", "leg_stroke_mm", "400"))
    assert "platform: leg_stroke_mm 400 must be less than leg_min_mm 398.2" in msg


def test_a_neutral_pose_outside_the_stroke_is_refused():
    msg = refusal(with_value("platform", "neutral_height_mm", "600"))
    assert "platform: neutral leg extension" in msg and "outside the stroke 0..190.0 mm" in msg


def test_a_leg_speed_the_drives_cannot_reach_is_refused():
    """3000 rpm on a 10 mm lead is 500 mm/s: the pre-flight must not plan faster legs."""
    msg = refusal(with_value("platform", "leg_speed_max_mm_s", "600"))
    assert ("platform.leg_speed_max_mm_s 600 is more than devices[0] (leg1) can drive: 500 mm/s "
            "at options.max_speed_rpm 3000") in msg


def test_a_loop_rate_the_buses_cannot_carry_is_refused_with_the_rate_they_allow():
    """50 Hz leaves 20 ms a cycle; two ASD-B2s on a bus need their feedback read and speed
    write, each after the drive's 10 ms silence: refused at the rate's line, naming the bus
    and the fastest rate (the theoretical one); 14 Hz fits, and a slower line allows less."""
    msg = refusal(with_value("loop", "rate_hz", "50.0"))
    assert msg.startswith(f"bench.toml:{line_of(SIM, 'rate_hz')}: loop.rate_hz 50 leaves 20.0 ms")
    m = re.search(r"bus (legs-\w) needs ([\d.]+) ms of wire time in each \((leg\d, leg\d): "
                  r".* at most ([\d.]+) Hz", msg)
    assert m, msg
    need_ms, most_hz = float(m.group(2)), float(m.group(4))
    assert 20.0 < need_ms < 100.0 and most_hz == pytest.approx(1e3 / need_ms, abs=0.1)
    assert parse_config(with_value("loop", "rate_hz", "14.0"), "bench.toml").loop.rate_hz == 14.0
    slow = SIM.replace("baudrate = 115200", "baudrate = 19200")
    assert "baudrate = 19200" in slow
    slower = refusal(with_value("loop", "rate_hz", "10.0", slow))
    assert "at 19200 baud" in slower and "at most" in slower
