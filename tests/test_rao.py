"""RAO tables (controllers.rao): the CSV format and its checks, the phase convention, deck
points and relative motion, the bundled box barge, and the ``rao`` motion spec."""
from __future__ import annotations

import math

import numpy as np
import pytest

from seabench.bench.config import LoopConfig, PlatformConfig
from seabench.bench.loop.motionspec import plan_motion, preflight
from seabench.controllers import rao
from seabench.controllers.seastate import DOFS, IrregularSea, MotionError, to_model_scale
from seabench.drivers.errors import ConfigError

HEADER = """# seabench-rao 1
# phase_convention = {conv}
# phase_unit = deg
# units = surge:m/m, sway:m/m, heave:m/m, roll:deg/m, pitch:deg/m, yaw:deg/m
# frame = x forward, y port, z up
# reference_point_m = 0,0,0
# wave_phase_origin_m = 0,0
# heading_convention = 180 head seas (waves travelling towards -x)
# source = hand-made test table
omega_rad_s,heading_deg,dof,amplitude,phase
"""


def table_text(cells: dict[str, tuple[float, float]], conv: str = "+iwt",
               omegas: tuple[float, ...] = (0.01, 10.0), headings: tuple[float, ...] = (180.0,),
               ) -> str:
    """A table whose DOFs have the same (amplitude, phase deg) at every frequency, heading."""
    rows = [f"{w:g},{h:g},{d},{cells.get(d, (0, 0))[0]:.17g},{cells.get(d, (0, 0))[1]:.17g}"
            for h in headings for w in omegas for d in DOFS]
    return HEADER.format(conv=conv) + "\n".join(rows) + "\n"


def random_table(seed: int = 0, body: str = "", ref=(1.0, -2.0, 3.0)) -> rao.RaoTable:
    rng = np.random.default_rng(seed)
    h = rng.normal(size=(3, 6, 5)) + 1j * rng.normal(size=(3, 6, 5))
    return rao.RaoTable.from_complex([0.2, 0.4, 0.7, 1.0, 1.6], [0.0, 90.0, 180.0], h,
                                     reference_point_m=ref, wave_phase_origin_m=(0.5, -0.5),
                                     body=body)


# -- the format -----------------------------------------------------------------------------
def test_round_trip_of_one_body_and_of_a_multibody_table(tmp_path):
    t = random_table()
    path = tmp_path / "t.csv"
    path.write_text(rao.format_rao_csv(t, source="test"), encoding="utf-8")
    back = rao.load_rao_csv(path)
    np.testing.assert_allclose(back.h, t.h, rtol=1e-8, atol=1e-12)
    np.testing.assert_array_equal(back.reference_point_m, t.reference_point_m)
    np.testing.assert_array_equal(back.wave_phase_origin_m, t.wave_phase_origin_m)
    assert back.source == str(path) and back.meta["source"] == "test"
    a, b = random_table(1, "barge_a", (0, 20, 0)), random_table(2, "barge_b", (0, -20, 0))
    bodies = rao.load_rao_bodies(rao.format_rao_csv([a, b], source="pair"), "pair.csv")
    assert list(bodies) == ["barge_a", "barge_b"]
    np.testing.assert_allclose(bodies["barge_b"].h, b.h, rtol=1e-8, atol=1e-12)
    np.testing.assert_array_equal(bodies["barge_b"].reference_point_m, [0, -20, 0])
    with pytest.raises(MotionError, match=r"pair\.csv: several bodies \(bodies: 'barge_a', "):
        rao.load_rao_csv(rao.format_rao_csv([a, b], source="pair"), "pair.csv")


GOOD = table_text({"heave": (1.0, 0.0)})
LINE_OF_ROW1 = GOOD.splitlines().index("0.01,180,surge,0,0") + 1


def _swap(old: str, new: str, text: str = GOOD) -> str:
    assert old in text
    return text.replace(old, new, 1)


@pytest.mark.parametrize("text, pattern", [
    (_swap("# seabench-rao 1", "# seabench-rao 2"), r"line 1, must be '# seabench-rao 1'"),
    (_swap("# phase_convention = +iwt", "# phase_convention = e^iwt"),
     r"line 2, key phase_convention: 'e\^iwt' not allowed \(allowed: \+iwt, -iwt\)"),
    (_swap("# phase_unit = deg", "# phase_unit = grad"),
     r"line 3, key phase_unit: 'grad' not allowed \(allowed: deg, rad\)"),
    (_swap("roll:deg/m", "roll:m/m"), r"line 4, key units: roll unit 'm/m' not allowed "
                                      r"\(allowed: rad/m, deg/m\)"),
    (_swap(", yaw:deg/m", ""), r"line 4, key units: missing yaw"),
    (_swap("heave:m/m", "heave:m/m, heave:m/m"), r"line 4, key units: repeated DOF 'heave'"),
    (_swap("y port, z up", "y starboard, z down"),
     r"line 5, key frame: 'x forward, y starboard, z down' not allowed "
     r"\(allowed: x forward, y port, z up\)"),
    (_swap("= 0,0,0", "= 0,0"), r"line 6, key reference_point_m: expected 3 finite numbers"),
    (_swap("wave_phase_origin_m = 0,0", "wave_phase_origin_m = 0,nan"),
     r"line 7, key wave_phase_origin_m: expected 2 finite numbers"),
    (_swap("= 180 head seas", "= 0 head seas"), r"line 8, key heading_convention: must be "
                                               r"'180 head seas"),
    (_swap("# source = hand-made test table\n", ""), r"t\.csv: header lacks source"),
    (_swap("# source", "# sauce"), r"line 9, unknown key 'sauce' \(allowed: phase_convention"),
    (_swap("# source = hand-made test table\n",
           "# source = a\n# source = b\n"), r"line 10, key source given twice \(first on line 9\)"),
    (_swap("omega_rad_s,heading_deg", "omega,heading_deg"), r"line 10, columns must be "
                                                            r"omega_rad_s,heading_deg,dof"),
    (_swap("0.01,180,surge,0,0", "0.01,180,surge,0"), rf"line {LINE_OF_ROW1}, expected 5 "
                                                      r"columns, got 4"),
    (_swap("0.01,180,surge,0,0", "0.01,180,surge,big,0"),
     rf"line {LINE_OF_ROW1}, column amplitude: not a number"),
    (_swap("0.01,180,surge,0,0", "0.01,180,surge,inf,0"),
     rf"line {LINE_OF_ROW1}, column amplitude: not finite"),
    (_swap("0.01,180,surge,0,0", "0.01,180,surge,-1,0"),
     rf"line {LINE_OF_ROW1}, column amplitude: must be >= 0"),
    (_swap("0.01,180,surge,0,0", "0,180,surge,0,0"),
     rf"line {LINE_OF_ROW1}, column omega_rad_s: must be > 0"),
    (_swap("0.01,180,surge,0,0", "0.01,400,surge,0,0"),
     rf"line {LINE_OF_ROW1}, column heading_deg: must be within 0..360"),
    (_swap("0.01,180,surge,0,0", "0.01,180,Surge,0,0"),
     rf"line {LINE_OF_ROW1}, column dof: 'Surge' not allowed \(allowed: surge, sway, heave"),
    (_swap("0.01,180,surge,0,0", "0.01,180,sway,0,0"),
     rf"line {LINE_OF_ROW1 + 1}, sway at omega 0.01 rad/s, heading 180 deg repeats line "
     rf"{LINE_OF_ROW1}"),
    (GOOD.replace("10,180,yaw,0,0\n", ""), r"t\.csv: no yaw row at omega 10 rad/s, heading 180"),
    ("\n".join(line for line in GOOD.splitlines() if not line.startswith("10,")) + "\n",
     r"t\.csv: needs at least 2 frequencies, got 1"),
    (_swap("omega_rad_s,", "body,omega_rad_s,").replace("\n0.01,", "\nbarge_a,0.01,")
     .replace("\n10,", "\nbarge_a,10,"),
     r"line 6, a table with a body column gives reference_point_m.BODY per body"),
    (_swap("# reference_point_m = 0,0,0", "# reference_point_m.barge_a = 0,0,0")
     .replace("omega_rad_s,", "body,omega_rad_s,").replace("\n0.01,", "\nbarge_b,0.01,"),
     rf"line {LINE_OF_ROW1}, column body: no reference_point_m.barge_b in the header "
     r"\(have: barge_a\)"),
])
def test_every_validation_error_names_file_line_and_field(text, pattern):
    with pytest.raises(MotionError, match=pattern) as err:
        rao.load_rao_csv(text, "t.csv")
    assert str(err.value).startswith("t.csv")


def test_an_unreadable_file_is_named(tmp_path):
    with pytest.raises(MotionError, match=r"nothere\.csv: cannot read"):
        rao.load_rao_csv(tmp_path / "nothere.csv")


# -- conventions --------------------------------------------------------------------------
def test_a_minus_iwt_table_is_conjugated_into_the_same_motion():
    plus = rao.load_rao_csv(table_text({"heave": (0.9, 40.0), "pitch": (0.5, -70.0)}), "p")
    minus = rao.load_rao_csv(table_text({"heave": (0.9, -40.0), "pitch": (0.5, 70.0)},
                                        conv="-iwt"), "m")
    np.testing.assert_allclose(minus.h, plus.h, atol=1e-15)
    assert np.angle(plus.h[0, 2, 0], deg=True) == pytest.approx(40.0)
    t = np.linspace(0, 30, 301)
    a = rao.RaoSea(2.0, 8.0, seed=4, table=plus, point_m=(20, 5, 2)).pose(t)
    b = rao.RaoSea(2.0, 8.0, seed=4, table=minus, point_m=(20, 5, 2)).pose(t)
    np.testing.assert_allclose(b, a, atol=1e-12)
    assert np.ptp(a[:, 2]) > 0.5  # a real motion, not two zeros


def test_one_wave_component_through_a_known_rao_follows_the_hand_formula():
    # one component of amplitude a, frequency w, phase p at the origin: eta = a cos(w t + p)
    # (the default DeckRAO's heave is the elevation itself); an RAO |H| = 0.8, phase +30 deg
    # (+iwt) gives heave = 0.8 a cos(w t + p + 30 deg), i.e. the response LEADS the wave
    table = rao.load_rao_csv(table_text({"heave": (0.8, 30.0)}), "one")
    wave = IrregularSea(2.0, 8.0, seed=11, n_components=1)
    sea = rao.RaoSea(2.0, 8.0, seed=11, table=table, n_components=1)
    a, w, p = wave.amplitude_m[0], wave.omega[0], np.angle(wave.z[2, 0])
    assert sea.omega[0] == w and sea.amplitude_m[0] == a  # the same wave component
    t = np.linspace(0.0, 20.0, 201)
    np.testing.assert_allclose(wave.pose(t)[:, 2], a * np.cos(w * t + p), atol=1e-12)
    np.testing.assert_allclose(sea.pose(t)[:, 2], 0.8 * a * np.cos(w * t + p + math.radians(30)),
                               atol=1e-12)
    np.testing.assert_allclose(np.delete(sea.pose(t), 2, axis=1), 0.0, atol=1e-15)
    # the velocity is the derivative of that formula
    np.testing.assert_allclose(sea.velocity(t)[:, 2],
                               -0.8 * a * w * np.sin(w * t + p + math.radians(30)), atol=1e-12)


def test_the_bundled_barge_follows_long_head_waves_with_the_hand_phases():
    # a long wave travelling towards -x, eta = a cos(w t + k x): a barge rides it, so heave
    # = eta(0) (phase 0), surge = the orbital displacement -a sin(w t) (phase +90 deg, +iwt)
    # and pitch (positive bow down) = a k sin(w t) (amplitude k, phase -90 deg). A table read
    # in the wrong convention would have +90 deg pitch.
    t = rao.bundled_table("box_barge")
    w = float(t.omega_rad_s[0])
    h = t.transfer([w], 180.0)[:, 0]
    k = w ** 2 / 9.80665
    assert abs(h[2]) == pytest.approx(1.0, abs=0.01) and abs(np.angle(h[2], deg=True)) < 1.0
    assert np.angle(h[0], deg=True) == pytest.approx(90.0, abs=1.0)
    assert abs(h[4]) == pytest.approx(k, rel=0.05)
    assert np.angle(h[4], deg=True) == pytest.approx(-90.0, abs=1.0)
    # following seas mirror the pitch phase
    assert np.angle(t.transfer([w], 0.0)[4, 0], deg=True) == pytest.approx(90.0, abs=1.0)


def test_interpolation_is_linear_on_real_and_imaginary_parts_and_zero_outside():
    t = random_table(3)
    h = t.transfer([0.3, 0.1, 2.0, 0.2], 45.0)
    mid = 0.5 * (t.h[0, :, 0] + t.h[0, :, 1]) * 0.5 + 0.5 * (t.h[1, :, 0] + t.h[1, :, 1]) * 0.5
    np.testing.assert_allclose(h[:, 0], mid, atol=1e-12)
    np.testing.assert_array_equal(h[:, 1:3], 0.0)
    np.testing.assert_allclose(h[:, 3], 0.5 * (t.h[0, :, 0] + t.h[1, :, 0]), atol=1e-12)
    np.testing.assert_allclose(t.transfer([0.7], 450.0)[:, 0], t.h[1, :, 2])  # wraps to 90
    with pytest.raises(MotionError, match=r"heading 200 deg outside the table's headings "
                                          r"0\.\.180 deg"):
        t.transfer([0.5], 200.0)


# -- deck points and relative motion ---------------------------------------------------------
def test_a_lever_arm_combines_the_complex_raos_before_their_magnitudes():
    # heave 0.5 m/m (phase 0), pitch 0.01 rad/m at -90 deg (= 0.573 deg/m), at 30 m forward and
    # 4 m up: heave_P = 0.5 - 30 * (-0.01 j) = 0.5 + 0.3 j, |.| = 0.5831 (not 0.8, not 0.2);
    # surge_P = pitch * 4 = -0.04 j; rotations unchanged
    table = rao.load_rao_csv(table_text({"heave": (0.5, 0.0),
                                         "pitch": (math.degrees(0.01), -90.0)}), "lever")
    h = rao.at_point(table.transfer([1.0], 180.0), (30.0, 0.0, 4.0))[:, 0]
    assert h[2] == pytest.approx(0.5 + 0.3j, abs=1e-12)
    assert abs(h[2]) == pytest.approx(math.hypot(0.5, 0.3), abs=1e-12)
    assert h[0] == pytest.approx(-0.04j, abs=1e-12)
    assert h[4] == pytest.approx(-0.01j, abs=1e-12)
    # the sea at that point has that heave amplitude on each component
    sea = rao.RaoSea(2.0, 8.0, seed=2, table=table, point_m=(30.0, 0.0, 4.0))
    np.testing.assert_allclose(np.abs(sea.z[2]), math.hypot(0.5, 0.3) * sea.amplitude_m)


def test_two_identical_barges_at_the_same_point_have_no_relative_motion():
    t = rao.bundled_table("box_barge")
    rel = rao.relative_motion(t, t, (40, 10, 3), (40, 10, 3))
    np.testing.assert_array_equal(rel.transfer(np.linspace(0.2, 1.8, 9), 150.0), 0.0)
    sea = rao.RelativeRaoSea(2.0, 8.0, seed=5, table_a=t, table_b=t, heading_deg=150.0,
                             point_a_m=(40, 10, 3), point_b_m=(40, 10, 3))
    np.testing.assert_array_equal(sea.pose(np.linspace(0, 60, 61)), 0.0)
    # placed 70 m apart across the waves, the same point moves differently: the waves' delay
    apart = rao.RelativeRaoSea(2.0, 8.0, seed=5, table_a=t, table_b=t, heading_deg=150.0,
                               point_a_m=(40, 10, 3), point_b_m=(40, 10, 3),
                               offset_b_m=(0.0, -70.0))
    assert np.ptp(apart.pose(np.linspace(0, 60, 601))[:, 2]) > 0.3
    # and the relative heave is heave_a - heave_b of the two deck points
    a = rao.RaoSea(2.0, 8.0, seed=5, table=t, heading_deg=150.0, point_m=(40, 10, 3))
    b = rao.RaoSea(2.0, 8.0, seed=5, table=t, heading_deg=150.0, point_m=(40, 10, 3),
                   offset_m=(0.0, -70.0))
    tt = np.linspace(0, 30, 31)
    np.testing.assert_allclose(apart.pose(tt), a.pose(tt) - b.pose(tt), atol=1e-12)


def test_a_table_rao_sea_has_the_irregular_seas_waves():
    t = rao.bundled_table("box_barge")
    default = IrregularSea(2.5, 9.0, 2.0, seed=8)
    sea = rao.RaoSea(2.5, 9.0, 2.0, seed=8, table=t)
    np.testing.assert_array_equal(sea.omega, default.omega)
    np.testing.assert_array_equal(sea.amplitude_m, default.amplitude_m)
    # the heave of the barge in long head waves is close to the wave's own heave
    assert np.std(sea.pose(np.arange(0, 600, 0.5))[:, 2]) < np.std(
        default.pose(np.arange(0, 600, 0.5))[:, 2])
    assert sea.uncovered_pct == 0.0


def test_a_sea_below_the_tables_frequencies_is_refused():
    # the table says 0 below 0.5 rad/s, where a 12 s sea has much of its energy
    table = rao.load_rao_csv(table_text({"heave": (1.0, 0.0)}, omegas=(0.5, 10.0)), "high")
    with pytest.raises(MotionError, match=r"^\d+\.\d % of the sea's wave variance lies below "
                                          r"the RAO table's lowest frequency 0\.5 rad/s"):
        rao.RaoSea(2.0, 12.0, table=table)
    assert rao.RaoSea(2.0, 6.0, table=table).uncovered_pct == 0.0  # 0.5 wp is above it


# -- bundled tables and motion specs ----------------------------------------------------------
def test_the_bundled_box_barge_loads_and_says_where_it_comes_from():
    assert "box_barge" in rao.bundled_names()
    t = rao.bundled_table("box_barge")
    assert t.h.shape == (13, 6, 20)
    assert t.meta["source"].startswith("Capytaine")
    assert t.omega_range_rad_s == (0.1, 2.0)
    with pytest.raises(MotionError, match=r"no bundled RAO table '\.\./box_barge' \(have: "
                                          r".*box_barge.*a name, not a path\)"):
        rao.bundled_table("../box_barge")
    with pytest.raises(MotionError, match="no bundled RAO table 'nope'"):
        rao.bundled_table("nope")


CONFIG = PlatformConfig()


def test_a_rao_spec_and_a_relative_one_pass_preflight_in_a_moderate_sea():
    one = {"rao": {"table": "box_barge", "hs_m": 2.0, "tp_s": 8.0, "heading_deg": 180,
                   "point_m": [40, 10, 3], "seed": 1}, "prototype": True, "duration_s": 60}
    planned = plan_motion(one)
    assert planned.seed == 1 and "rao box_barge at (40,10,3) m" in planned.description
    assert preflight(planned, CONFIG, loop=LoopConfig()).accepted
    rel = {"rao": {"hs_m": 2.0, "tp_s": 8.0, "heading_deg": 150, "point_m": [0, -15, 3],
                   "seed": 1, "relative_to": {"table": "box_barge", "point_m": [0, 15, 3],
                                              "offset_m": [0, -70]}},
           "prototype": True, "duration_s": 60}
    planned = plan_motion(rel)
    assert "relative to box_barge at (0,15,3) m offset 0,-70 m" in planned.description
    report = preflight(planned, CONFIG, loop=LoopConfig())
    assert report.accepted, report.message
    # it is the model-scale relative sea, tapered
    sea = rao.RelativeRaoSea(2.0, 8.0, seed=1, table_a=rao.bundled_table("box_barge"),
                             table_b=rao.bundled_table("box_barge"), heading_deg=150,
                             point_a_m=(0, -15, 3), point_b_m=(0, 15, 3), offset_b_m=(0, -70))
    tt = np.array([10.0, 20.0, 30.0])
    np.testing.assert_allclose(planned.motion.pose(tt), to_model_scale(sea).pose(tt))


def test_a_rough_sea_on_the_barge_is_refused_naming_the_dof():
    spec = {"rao": {"hs_m": 8.0, "tp_s": 10.0, "heading_deg": 180, "point_m": [40, 0, 3],
                    "seed": 1}, "prototype": True, "duration_s": 60}
    report = preflight(plan_motion(spec), CONFIG, loop=LoopConfig())
    assert not report.accepted
    first = report.violations[0]
    assert first.item in DOFS
    assert report.message.startswith(f"rejected: {first.item} {first.quantity}")


@pytest.mark.parametrize("table, field", [("../../etc/passwd", "rao.table"),
                                          ("box_barge.csv", "rao.table"),
                                          ("Box", "rao.table")])
def test_a_rao_spec_names_a_bundled_table_never_a_path(table, field):
    with pytest.raises(ConfigError) as err:
        plan_motion({"rao": {"table": table, "hs_m": 2.0, "tp_s": 8.0}})
    assert err.value.field == field
    with pytest.raises(ConfigError, match="no bundled RAO table 'nothere'") as err:
        plan_motion({"rao": {"table": "nothere", "hs_m": 2.0, "tp_s": 8.0}})
    assert err.value.field == "rao.table"


def test_bench_rao_compute_names_the_extra_when_capytaine_is_missing(monkeypatch):
    from seabench.bench.cli.rao import main_rao
    monkeypatch.setitem(__import__("sys").modules, "capytaine", None)  # import fails
    with pytest.raises(ConfigError, match=r"needs Capytaine, the optional extra 'rao': "
                                          r"pip install 'seabench\[rao\]'"):
        main_rao(["compute", "--barge", "100,30,5"])
    with pytest.raises(ConfigError, match=r"^--barge: wants L,B,T"):
        main_rao(["compute", "--barge", "100,30"])


def test_bench_rao_list_names_the_bundled_table(capsys):
    from seabench.bench.cli.rao import main_rao
    assert main_rao(["list"]) == 0
    lines = capsys.readouterr().out.splitlines()  # one line per table, sorted by name
    assert any(line.startswith("box_barge: Capytaine 3.0.0 BEM") for line in lines)

