"""The dynamic plant (sim/plant.py): each leg's speed loop, friction and backlash against
textbook expectations, the platform's statics against a force balance, and the full stack on
it: the paper's following-error spikes at the top and bottom of each stroke.

Expected values come from the loop equations and statics written out here, never from the
plant's own functions; time is the plant's own step count (no clock).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from seabench.bench.config import DEFAULT_CONFIG, load_config, parse_config
from seabench.bench.loop.motionspec import plan_motion
from seabench.bench.loop.session import bench_session, enable_and_park, play
from seabench.controllers import kinematics as kin
from seabench.controllers.constants import GRAVITY_M_S2
from seabench.drivers import clock
from seabench.drivers.errors import ConfigError
from seabench.sim.plant import DynamicLegs, DynamicParams, _expm, leg_load, top_wrench

LEAD_M = 0.010                      # 10 mm per motor revolution
R = LEAD_M / (2 * math.pi)          # m of travel per motor radian


def legs(n: int = 1, **changes) -> DynamicLegs:
    """Legs with no load at all (no reflected mass, no static force) unless told."""
    d = DynamicLegs(DynamicParams(**changes), np.full(n, LEAD_M))
    d.set_load(np.zeros((n, n)), np.zeros(n))
    return d


def run(d: DynamicLegs, w_cmd: float, seconds: float, accel: float = 1e9) -> None:
    """Hold the speed command ``w_cmd`` (rad/s) for ``seconds``, one step per call."""
    rpm = [w_cmd * 60 / (2 * math.pi)] * d.n
    for _ in range(round(seconds / d.h)):
        d.advance(1, rpm, [True] * d.n, accel)


def test_expm_agrees_with_scipy():
    rng = np.random.default_rng(7)
    a = rng.normal(size=(6, 6, 6)) * 4
    np.testing.assert_allclose(_expm(a), expm(a), rtol=1e-11, atol=1e-11)


def test_p_only_speed_loop_droops_by_the_load_over_its_gain():
    # KVI = 0: J w' = J_hat KVP (w_ref - w) - b w - T_load, so at rest
    # w = (J_hat KVP w_ref - T_load) / (J_hat KVP + b): the textbook droop of a P loop
    d = legs(kvi_rad_s=0.0, coulomb_torque_nm=0.0, stribeck_ratio=1.0)
    force_n = 60.0
    d.set_load(np.zeros((1, 1)), np.array([force_n]))
    run(d, 100.0, 0.2)
    p = d.p
    t_load = R * force_n / p.screw_efficiency        # the motor drives the load
    gain = d.j_hat[0] * p.kvp_rad_s
    expected = (gain * 100.0 - t_load) / (gain + p.viscous_nm_s_rad)
    assert d.w[0] == pytest.approx(expected, rel=1e-6)
    assert d.w[0] < 99.0                              # the droop is real, not rounding


def test_pi_speed_loop_removes_the_droop_and_carries_the_load():
    d = legs(coulomb_torque_nm=0.0, stribeck_ratio=1.0)
    d.set_load(np.zeros((1, 1)), np.array([60.0]))
    run(d, 100.0, 0.5)
    assert d.w[0] == pytest.approx(100.0, abs=1e-6)
    expected = R * 60.0 / d.p.screw_efficiency + d.p.viscous_nm_s_rad * 100.0
    assert d.torque[0] == pytest.approx(expected, rel=1e-6)


def test_speed_loop_step_response_is_the_second_order_textbook_one():
    # a P loop with the inertia known (J_hat = J), no friction, through the current loop's
    # lag tau_i: w/w_ref = KVP / (tau_i s^2 + s + KVP). The defaults (KVP 500 rad/s, tau_i
    # 0.5 ms) make 4 tau_i KVP = 1, a double pole at -2 KVP: w(t) = 1 - (1 + 2 KVP t) e^-2KVPt
    p = DynamicParams(kvi_rad_s=0.0, coulomb_torque_nm=0.0, stribeck_ratio=1.0,
                      viscous_nm_s_rad=0.0)
    assert 4 * p.current_loop_tau_ms * 1e-3 * p.kvp_rad_s == pytest.approx(1.0)
    d = DynamicLegs(p, np.array([LEAD_M]), h=1e-4)
    d.set_load(np.zeros((1, 1)), np.zeros(1))
    a = 2 * p.kvp_rad_s
    for k in range(1, 101):
        d.advance(1, [60 / (2 * math.pi)], [True], 1e9)     # 1 rad/s
        t = k * d.h
        assert d.w[0] == pytest.approx(1 - (1 + a * t) * math.exp(-a * t), abs=1e-9)


def test_static_friction_holds_a_load_below_it_and_lets_go_above():
    # the servo on with a zero command and a loop too weak to matter: friction alone
    # carries the back-driving load (through the screw: T = R F eta) up to the static
    # friction, and the leg does not creep
    t_s = DynamicParams().coulomb_torque_nm * DynamicParams().stribeck_ratio
    below = 0.8 * t_s * DynamicParams().screw_efficiency / R
    d2 = legs(kvp_rad_s=1e-3, kvi_rad_s=0.0)
    d2.set_load(np.zeros((1, 1)), np.array([below]))
    run(d2, 0.0, 0.5)
    assert d2.theta[0] == 0.0 and d2.w[0] == 0.0
    d3 = legs(kvp_rad_s=1e-3, kvi_rad_s=0.0)
    d3.set_load(np.zeros((1, 1)), np.array([1.5 * t_s * d3.p.screw_efficiency / R]))
    run(d3, 0.0, 0.2)
    assert d3.theta[0] < -1.0                         # back-driven: the rod retracts


def test_backlash_lags_the_rod_by_the_gap_after_a_reversal():
    d = legs(backlash_mm=0.04, axial_stiffness_n_per_um=1e4)
    run(d, 20.0, 0.3)                                  # extend 20 rad/s
    forward = d.rod_offset_m()[0]
    run(d, -20.0, 0.3)                                 # reverse
    backward = d.rod_offset_m()[0]
    # the play operator: after a long enough move the rod trails the nut by half the gap
    assert forward == pytest.approx(-0.02e-3, abs=1e-8)
    assert backward - forward == pytest.approx(0.04e-3, abs=1e-8)


def test_servo_off_holds_the_leg():
    d = legs()
    run(d, 50.0, 0.1)
    theta = d.theta[0]
    d.advance(1, [500.0], [False], 1e9)
    assert d.theta[0] == theta and d.w[0] == 0.0 and d.torque[0] == 0.0


def test_a_servo_switched_on_again_ramps_to_the_command_it_still_has():
    # the drive's ramp starts again from zero when the servo comes back on, and reaches the
    # speed command the master left in place (it once stopped ramping for good when every
    # other leg had arrived at its command)
    d = legs(2, coulomb_torque_nm=0.0, stribeck_ratio=1.0)
    rpm = [60 * 20.0 / (2 * math.pi)] * 2               # 20 rad/s on both
    accel = 2000.0                                      # rad/s^2: 10 ms to 20 rad/s
    for _ in range(100):
        d.advance(1, rpm, [True, True], accel)
    d.advance(1, rpm, [True, False], accel)             # leg 2's servo off for one step
    assert d.w[1] == 0.0
    for _ in range(200):
        d.advance(1, rpm, [True, True], accel)
    assert d.w[0] == pytest.approx(20.0, abs=1e-6)
    assert d.w[1] == pytest.approx(20.0, abs=1e-6)


def test_a_leg_held_by_friction_stands_exactly_still():
    # below the static friction the leg is held at rest: its speed is zero, not a rounding
    # error from it (the load's efficiency at rest was once picked by that error's sign)
    t_s = DynamicParams().coulomb_torque_nm * DynamicParams().stribeck_ratio
    for share in np.linspace(0.05, 0.95, 19):           # of the static friction
        d = legs()
        d.set_load(np.zeros((1, 1)), np.array([share * t_s * d.p.screw_efficiency / R]))
        for _ in range(50):
            d.advance(1, [0.0], [True], 1e9)
            assert d.w[0] == 0.0, f"load {share:.0%} of the static friction"


def test_static_leg_forces_balance_the_tops_weight():
    cfg = load_config()
    geom = kin.PlatformGeometry.from_config(cfg.platform)
    pose = np.array([0.01, -0.02, 0.03, 0.05, -0.04, 0.02])
    lengths, jac = kin._lengths_and_jacobian(geom, pose[None])
    euler_rate = kin._euler_rate_matrix(pose[None, 3:])[0]
    mass = 12.0
    _, forces = leg_load(jac[0], euler_rate, mass, (0.25, 0.25, 0.45),
                         top_wrench(mass))
    # statics by hand: legs push along u_i from base to top joint; their sum holds m g
    # up and has no moment about the top frame's origin
    legs_v, r = kin._legs(geom, pose[None])
    u = legs_v[0] / np.linalg.norm(legs_v[0], axis=1)[:, None]
    total = (forces[:, None] * u).sum(axis=0)
    np.testing.assert_allclose(total, [0.0, 0.0, mass * GRAVITY_M_S2], atol=1e-9)
    moment = np.cross(r[0], forces[:, None] * u).sum(axis=0)
    np.testing.assert_allclose(moment, 0.0, atol=1e-9)


def test_reflected_mass_of_pure_heave():
    # heaving the top at a: each leg lengthens at u_z a, so M_L's quadratic form on those
    # leg accelerations is the top's m a^2 (kinetic energy is the same in either coordinate)
    cfg = load_config()
    geom = kin.PlatformGeometry.from_config(cfg.platform)
    pose = np.zeros(6)
    _, jac = kin._lengths_and_jacobian(geom, pose[None])
    m_l, _ = leg_load(jac[0], np.eye(3), 12.0, (0.25, 0.25, 0.45), np.zeros(6))
    l_dd = jac[0] @ np.array([0, 0, 1.0, 0, 0, 0])
    assert l_dd @ m_l @ l_dd == pytest.approx(12.0, rel=1e-12)


def test_configuration_names_a_bad_plant_and_a_bad_parameter():
    text = DEFAULT_CONFIG.read_text(encoding="utf-8")
    assert parse_config(text).sim.plant == "dynamic"           # the default
    bad_plant = text.replace("[sim]\n", '[sim]\nplant = "rigid"\n', 1)
    with pytest.raises(ConfigError, match=r"sim\.plant.*'ideal' or 'dynamic'"):
        parse_config(bad_plant, "bench.toml")
    bad_gain = text.rstrip("\n") + "\n\n[sim.dynamic]\nkvp_rad_s = 9000\n"
    with pytest.raises(ConfigError, match=r"sim\.dynamic\.kvp_rad_s.*8191"):
        parse_config(bad_gain, "bench.toml")
    dynamic = parse_config(text.replace("[sim]\n", '[sim]\nplant = "dynamic"\n', 1))
    assert dynamic.sim.plant == "dynamic"


# -- the full stack on the dynamic plant: the paper's reversal spikes --------------------------

def _reversal_ratio(plant: str) -> tuple[np.ndarray, np.ndarray]:
    """Play moderate (virtual time, in-process link) on ``plant``; per leg, the RMS following
    error near velocity reversals (|target speed| under 20 % of its peak) over the RMS
    mid-stroke (above 80 %), in the steady window; and the peak |following error| (mm)."""
    cfg = load_config()
    cfg = cfg.model_copy(update={"sim": cfg.sim.model_copy(update={"plant": plant})})

    async def go():
        async with bench_session(cfg, sim=True) as rt:
            await enable_and_park(rt)
            planned = plan_motion({"preset": "moderate", "duration_s": 30.0},
                                  default_taper_s=cfg.loop.taper_s)
            result = await play(rt, planned)
            assert result["state"] == "parked", result.get("fault")
            h = rt.history
            return (np.asarray(h.t_s) - rt.motion_t0, np.asarray(h.leg_target_mm),
                    np.asarray(h.leg_meas_mm), planned.taper_s, planned.duration_s)
    t, target, measured, taper, duration = clock.run(go(), virtual=True)
    steady = (t > taper + 1.0) & (t < duration - taper)
    error = (target - measured)[steady]
    speed = np.abs(np.gradient(target, t, axis=0))[steady]
    peak_speed = speed.max(axis=0)
    ratios = []
    for i in range(error.shape[1]):
        near = speed[:, i] < 0.2 * peak_speed[i]
        mid = speed[:, i] > 0.8 * peak_speed[i]
        ratios.append(np.sqrt(np.mean(error[near, i] ** 2) / np.mean(error[mid, i] ** 2)))
    return np.array(ratios), np.abs(error).max(axis=0)


def test_dynamic_plant_shows_following_error_spikes_at_reversals():
    ratio, peak_mm = _reversal_ratio("dynamic")
    assert np.all(ratio > 2.0), ratio
    # order of magnitude from plant-facts section 0: friction lost motion ~0.06 rad ~0.09 mm
    # per reversal at a 10 mm lead, plus up to 0.05 mm of backlash: 0.05..0.3 mm
    assert np.all((peak_mm > 0.05) & (peak_mm < 0.3)), peak_mm


def test_ideal_plant_has_no_reversal_spikes():
    ratio, _ = _reversal_ratio("ideal")
    # a pure speed lag: the following error follows the speed, largest mid-stroke
    assert np.all(ratio < 1.0), ratio
