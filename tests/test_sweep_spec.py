"""Sweep files (issue 15, parts 1 and 2): validation with errors that name file, field and
range; the case expansion and its stable ids; the per-case random streams; the qmc design
points; the manifest written first, atomically, and resumed from the result rows."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from seabench.bench.store.run_record import MEASUREMENTS
from seabench.bench.sweep import manifest as mf
from seabench.bench.sweep.seeds import STREAMS, case_streams, stream_sequence
from seabench.bench.sweep.spec import SWEEP_MEASUREMENTS, load_sweep, parse_sweep
from seabench.controllers.seastate import IrregularSea
from seabench.drivers.errors import ConfigError

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "campaigns" / "sweeps" / "example.toml"

IRREGULAR = """\
name = "irr"
root_seed = 42
[motion]
duration_s = 300.0
prototype = true
[factors]
sea_states = [{ hs_m = 2.5, tp_s = 8.0, name = "storm" }, "rough"]
seeds = SEEDS
controller = CONTROLLERS
[measurements]
keep = ["lifting_end_deformation_mm", "max_compressive_stress_mpa"]
"""

DESIGNED = """\
name = "doe"
[factors]
sea_states = ["slight"]
seeds = 3
controller = ["fuzzy", "pid"]
[factors.plant]
dynamic.kvp_rad_s = [300, 500, 700]
[factors.arm]
loads.payload_kg = [10.0, 15.534]
[design]
method = "METHOD"
n = N
SEED
[design.ranges]
"plant.dynamic.coulomb_torque_nm" = [0.05, 0.2]
arm.damping.zeta = [0.02, 0.05]
[measurements]
keep = ["lifting_end_deformation_mm"]
"""


def irregular(seeds: int = 3, controllers: str = '["fuzzy", "pid"]') -> str:
    return IRREGULAR.replace("SEEDS", str(seeds)).replace("CONTROLLERS", controllers)


def designed(method: str = "sobol", n: int = 4, seed: int | None = 7) -> str:
    return (DESIGNED.replace("METHOD", method).replace("N", str(n))
            .replace("SEED", "" if seed is None else f"seed = {seed}"))


def cases_of(text: str) -> list[mf.Case]:
    return mf.expand(parse_sweep(text, "sweep.toml"))


# -- the file --------------------------------------------------------------------------------
def test_the_example_loads_and_keeps_measurements_a_run_makes():
    spec = load_sweep(EXAMPLE)
    assert spec.name == "example" and spec.source == str(EXAMPLE) and len(spec.sha256) == 64
    assert [s.key for s in spec.sea_states] == ["slight", "rough"]
    assert spec.factors.seeds == 4 and spec.factors.controller == ["fuzzy", "pid"]
    assert set(spec.measurements.keep) <= set(SWEEP_MEASUREMENTS)
    # every name a sweep may keep is one the run record measures (measure_run fills it)
    assert set(SWEEP_MEASUREMENTS) <= set(MEASUREMENTS)


@pytest.mark.parametrize("edit, field, words", [
    (("seeds = 3", "seeds = 0"), "factors.seeds", ["greater than or equal to 1", "got 0"]),
    (('controller = ["fuzzy", "pid"]', 'controller = ["fuzzy-pid"]'), "factors.controller[0]",
     ["'fuzzy' or 'pid'", "got 'fuzzy-pid'"]),
    (("hs_m = 2.5", "hs_m = 45.0"), "factors.sea_states[0].hs_m",
     ["less than or equal to 30", "got 45.0"]),
    (('"rough"]', '"stormy"]'), "factors.sea_states[1]", ["stormy", "slight, moderate, rough"]),
    (("seeds = 3", "seeds = 3\nsead = 1"), "factors.sead", ["unknown key", "sea_states, seeds"]),
    (("seeds = 3", "seeds = 3\n[factors.plant]\ndynamic.kvp_rad_s = [300, 9000]"),
     "factors.plant.dynamic.kvp_rad_s[1]", ["less than or equal to 8191", "got 9000"]),
    (("seeds = 3", "seeds = 3\n[factors.arm]\nloads.payload_kg = [12000.0]"),
     "factors.arm.loads.payload_kg[0]", ["12000", "0..10000 kg"]),
    (('"max_compressive_stress_mpa"', '"max_stress"'), "measurements.keep[1]",
     ["max_stress", "lifting_end_deformation_mm"]),
    (("duration_s = 300.0", "duration_s = 300.0\ntaper_s = 200.0"), "motion.taper_s",
     ["less than or equal to 120", "got 200.0"]),
])
def test_a_bad_field_names_the_file_the_field_and_what_is_allowed(tmp_path, edit, field, words):
    path = tmp_path / "bad.toml"
    text = irregular()
    assert edit[0] in text
    path.write_text(text.replace(edit[0], edit[1], 1), encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_sweep(path)
    err = info.value
    assert err.file == str(path) and err.field == field
    assert err.line is not None and err.line >= 1
    for w in words:
        assert w in str(err), str(err)


def test_sea_states_come_from_one_place_and_each_once():
    with pytest.raises(ConfigError, match="one place"):
        parse_sweep(irregular().replace("[factors]", '[factors]\n').replace(
            "prototype = true", 'prototype = true\npreset = "rough"'))
    with pytest.raises(ConfigError, match="same sea state as factors.sea_states\\[0\\]") as info:
        parse_sweep(irregular().replace('"rough"]', '{ hs_m = 2.5, tp_s = 8.0 }]'))
    assert info.value.field == "factors.sea_states[1]"
    with pytest.raises(ConfigError, match="seed") as info:
        parse_sweep(irregular().replace("tp_s = 8.0,", "tp_s = 8.0, seed = 3,"))
    assert info.value.field == "factors.sea_states[0].seed"


def test_a_campaign_gives_its_steps_as_sea_states():
    text = ('name = "c"\n[motion]\ncampaign = "table7"\nduration_s = 40.0\n'
            '[factors]\nseeds = 2\n[measurements]\nkeep = ["lifting_end_deformation_mm"]\n')
    spec = parse_sweep(text, "c.toml", campaigns_dir=ROOT / "campaigns")
    assert [s.key for s in spec.sea_states] == ["slight", "moderate", "rough"]
    cases = mf.expand(spec)
    assert len(cases) == 6 and all(c.motion["duration_s"] == 40.0 for c in cases)
    with pytest.raises(ConfigError, match="no campaign 'nope'") as info:
        parse_sweep(text.replace("table7", "nope"), "c.toml", campaigns_dir=ROOT / "campaigns")
    assert info.value.field == "motion.campaign"


# -- expansion -------------------------------------------------------------------------------
def test_expansion_is_the_product_of_the_factors():
    spec = load_sweep(EXAMPLE)
    cases = mf.expand(spec)
    assert len(cases) == len(spec.sea_states) * spec.factors.seeds * 2 == spec.case_count()
    spec = parse_sweep(designed(n=4), "d.toml")
    cases = mf.expand(spec)
    assert len(cases) == 1 * 3 * 2 * 3 * 2 * 4 == spec.case_count()
    assert len({c.id for c in cases}) == len(cases)
    combos = {(c.seed_index, c.factors["controller"], c.factors["plant.dynamic.kvp_rad_s"],
               c.factors["arm.loads.payload_kg"], c.factors["design_point"]) for c in cases}
    assert len(combos) == len(cases)
    # 300 and 300.0 are one value: the factor is normalised as [sim] takes it
    assert {c.factors["plant.dynamic.kvp_rad_s"] for c in cases} == {300.0, 500.0, 700.0}


def test_every_case_plays_a_validated_motion_with_its_waves_seed():
    for case in cases_of(irregular()):
        if case.sea_state == "rough":
            assert case.motion["preset"] == "rough" and "irregular" not in case.motion
        else:
            assert case.motion["irregular"]["seed"] == case.streams["waves"]
            assert case.motion["prototype"] is True and case.motion["duration_s"] == 300.0


_IDS_SCRIPT = """
import json, sys
from seabench.bench.sweep.manifest import expand
from seabench.bench.sweep.spec import parse_sweep
cases = expand(parse_sweep(sys.stdin.read(), "sweep.toml"))
print(json.dumps([[c.id, c.streams, c.motion] for c in cases]))
"""


def test_ids_and_streams_are_the_same_in_another_process():
    text = irregular()
    here = [[c.id, c.streams, c.motion] for c in cases_of(text)]
    env = {**os.environ, "PYTHONHASHSEED": "12345"}   # hash() differs: the ids must not
    out = subprocess.run([sys.executable, "-c", _IDS_SCRIPT], input=text, text=True,
                         capture_output=True, env=env, timeout=60, check=True)
    assert json.loads(out.stdout) == here


def test_adding_seeds_keeps_the_existing_cases():
    few, more = cases_of(irregular(seeds=3)), cases_of(irregular(seeds=5))
    assert len(more) == len(few) * 5 // 3
    assert [(c.id, c.streams, c.motion, c.digest) for c in more[:len(few)]] == \
        [(c.id, c.streams, c.motion, c.digest) for c in few]
    assert {c.id for c in more[len(few):]}.isdisjoint({c.id for c in few})


def test_adding_a_controller_or_a_sea_state_keeps_the_existing_cases():
    one = {c.id: c for c in cases_of(irregular(controllers='["fuzzy"]'))}
    two = {c.id: c for c in cases_of(irregular(controllers='["fuzzy", "pid"]'))}
    assert set(one) < set(two)
    assert all(two[i].streams == c.streams and two[i].motion == c.motion for i, c in one.items())
    # a sea state inserted in front changes nobody else's randomness
    front = {c.id: c for c in cases_of(irregular().replace('sea_states = [',
                                                           'sea_states = ["moderate", '))}
    assert set(two) < set(front)
    assert all(front[i].streams == c.streams for i, c in two.items())


def test_every_controller_of_a_sea_state_and_seed_sees_the_same_waves():
    cases = cases_of(irregular(seeds=3))
    by_draw: dict[tuple, list[mf.Case]] = {}
    for c in cases:
        by_draw.setdefault((c.sea_state, c.seed_index), []).append(c)
    assert len(by_draw) == 2 * 3
    for (sea, k), group in by_draw.items():
        assert sorted(c.factors["controller"] for c in group) == ["fuzzy", "pid"]
        assert group[0].streams == group[1].streams and group[0].motion == group[1].motion
        assert group[0].id != group[1].id
        assert group[0].streams == case_streams(42, sea, k)   # from (sea state, seed) alone
    waves = [g[0].streams["waves"] for g in by_draw.values()]
    assert len(set(waves)) == len(waves)


def test_the_streams_are_distinct_uint32_seeds_the_sea_takes():
    cases = cases_of(irregular(seeds=4))
    for c in cases:
        assert list(c.streams) == list(STREAMS)
        assert len(set(c.streams.values())) == 3
        assert all(isinstance(v, int) and 0 <= v < 2 ** 32 for v in c.streams.values())
    storm = [c for c in cases if c.sea_state != "rough" and c.factors["controller"] == "pid"]
    t = np.linspace(0.0, 60.0, 601)
    a, b = (IrregularSea(2.5, 8.0, seed=c.streams["waves"]).pose(t) for c in storm[:2])
    again = IrregularSea(2.5, 8.0, seed=storm[0].streams["waves"]).pose(t)
    assert np.array_equal(a, again) and not np.allclose(a, b)
    # the named streams are independent draws, not one generator read three times
    draws = [np.random.default_rng(stream_sequence(42, "rough", 0, s)).standard_normal(4000)
             for s in STREAMS]
    assert abs(np.corrcoef(draws)[np.triu_indices(3, 1)]).max() < 0.1
    # another root gives other seeds
    assert case_streams(43, "rough", 0) != case_streams(42, "rough", 0)


# -- design of experiments -------------------------------------------------------------------
@pytest.mark.parametrize("method, n", [("sobol", 8), ("latin-hypercube", 6), ("halton", 5)])
def test_design_points_are_reproducible_and_inside_their_ranges(method, n):
    spec = parse_sweep(designed(method, n), "d.toml")
    pts = spec.design_points()
    assert pts == parse_sweep(designed(method, n), "d.toml").design_points()
    assert len(pts) == n and len({tuple(p.values()) for p in pts}) == n
    for p in pts:
        assert 0.05 <= p["plant.dynamic.coulomb_torque_nm"] <= 0.2
        assert 0.02 <= p["arm.damping.zeta"] <= 0.05
    assert parse_sweep(designed(method, n, seed=8), "d.toml").design_points() != pts
    # without a seed the points come from root_seed: still the same every time
    unseeded = parse_sweep(designed(method, n, seed=None), "d.toml").design_points()
    assert unseeded == parse_sweep(designed(method, n, seed=None), "d.toml").design_points()


def test_a_latin_hypercube_takes_each_slice_once_and_sobol_keeps_its_first_points():
    n = 6
    pts = parse_sweep(designed("latin-hypercube", n), "d.toml").design_points()
    zeta = np.array([p["arm.damping.zeta"] for p in pts])
    assert sorted(np.floor((zeta - 0.02) / 0.03 * n).astype(int)) == list(range(n))
    four = parse_sweep(designed("sobol", 4), "d.toml").design_points()
    eight = parse_sweep(designed("sobol", 8), "d.toml").design_points()
    assert eight[:4] == four
    with pytest.raises(ConfigError, match="power of 2") as info:
        parse_sweep(designed("sobol", 6), "d.toml")
    assert info.value.field == "design.n"


def test_a_design_range_must_be_a_continuous_parameter_within_its_bounds():
    with pytest.raises(ConfigError, match="outside the allowed") as info:
        parse_sweep(designed().replace("[0.02, 0.05]", "[0.02, 1.5]"), "d.toml")
    assert info.value.field == "design.ranges.arm.damping.zeta[1]"
    with pytest.raises(ConfigError, match="not a continuous parameter"):
        parse_sweep(designed().replace("arm.damping.zeta", "arm.geometry.arm_heading"), "d.toml")
    with pytest.raises(ConfigError, match="in one place"):
        parse_sweep(designed().replace("arm.damping.zeta", "arm.loads.payload_kg"), "d.toml")


# -- the manifest ----------------------------------------------------------------------------
def test_the_manifest_round_trips(tmp_path):
    spec = load_sweep(EXAMPLE)
    cases = mf.expand(spec)
    path = mf.write_manifest(cases, tmp_path, spec)
    assert path == tmp_path / mf.MANIFEST_FILE
    back = mf.read_manifest(tmp_path)
    assert back.cases == cases
    assert back.status == {c.id: "pending" for c in cases}
    assert back.header["sweep"] == "example" and back.header["sha256"] == spec.sha256
    assert back.header["measurements"] == spec.measurements.keep
    assert back.header["count"] == len(cases) and back.header["root_seed"] == spec.root_seed


def test_pending_skips_finished_cases_and_retries_error_rows(tmp_path):
    cases = mf.expand(load_sweep(EXAMPLE))
    mf.write_manifest(cases, tmp_path)
    assert mf.pending(tmp_path, cases) == cases
    mf.mark_done(tmp_path, cases[0], {"outcome": "completed", "lifting_end_deformation_mm": 2.1,
                                      "wall_s": np.float64(3.5)})
    mf.mark_done(tmp_path, cases[1].id, {"outcome": "completed"})
    mf.mark_done(tmp_path, cases[2], {"outcome": "error", "error": "bench faulted"})
    left = mf.pending(tmp_path, cases)
    assert left == [cases[2], *cases[3:]]
    assert mf.pending(tmp_path, cases, retry_errors=False) == cases[3:]
    row = mf.read_row(tmp_path, cases[0].id)
    assert row["case_id"] == cases[0].id and row["wall_s"] == 3.5
    # a rewritten manifest carries each case's status
    mf.write_manifest(cases, tmp_path)
    status = mf.read_manifest(tmp_path).status
    assert [status[c.id] for c in cases[:4]] == ["done", "done", "error", "pending"]
    # a rerun resumes: the first 8 of the stable order, less those done
    assert mf.pending(tmp_path, mf.first(cases, 8)) == [cases[2], *cases[3:8]]
    with pytest.raises(ValueError):
        mf.mark_done(tmp_path, "../escape", {"outcome": "completed"})


def test_a_row_of_another_case_under_the_same_id_is_not_finished(tmp_path):
    cases = cases_of(irregular())
    mf.mark_done(tmp_path, cases[0], {"outcome": "completed"})
    other = cases_of(irregular().replace("duration_s = 300.0", "duration_s = 200.0"))
    assert other[0].id == cases[0].id and other[0].digest != cases[0].digest
    assert other[0] in mf.pending(tmp_path, other)
    mf.write_manifest(cases, tmp_path)
    with pytest.raises(mf.ManifestError, match="new output folder"):
        mf.write_manifest(other, tmp_path)
    assert mf.read_manifest(tmp_path).cases == cases


def test_a_crash_mid_write_leaves_the_manifest_whole(tmp_path, monkeypatch):
    cases = mf.expand(load_sweep(EXAMPLE))
    mf.write_manifest(cases[:4], tmp_path)
    before = (tmp_path / mf.MANIFEST_FILE).read_bytes()
    # a writer killed mid-write leaves its temporary file behind, half written
    stray = tmp_path / ".manifest.json.k1ll3d.tmp"
    stray.write_text(before.decode()[: len(before) // 2], encoding="utf-8")
    assert mf.read_manifest(tmp_path).cases == cases[:4]
    # a write that fails before its rename changes nothing and removes its own temp file
    def crash(src, dst):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(mf.os, "replace", crash)
    with pytest.raises(OSError, match="No space"):
        mf.write_manifest(cases, tmp_path)
    monkeypatch.undo()
    assert (tmp_path / mf.MANIFEST_FILE).read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == [stray.name, mf.MANIFEST_FILE]
    # the next write goes through, the stray file notwithstanding
    mf.write_manifest(cases, tmp_path)
    assert mf.read_manifest(tmp_path).cases == cases


def test_a_broken_or_missing_manifest_names_its_file(tmp_path):
    with pytest.raises(mf.ManifestError, match="manifest.json: cannot read"):
        mf.read_manifest(tmp_path)
    (tmp_path / mf.MANIFEST_FILE).write_text('{"format": "seabench-sweep-manifest/1", "ca',
                                             encoding="utf-8")
    with pytest.raises(mf.ManifestError, match="not a JSON manifest"):
        mf.read_manifest(tmp_path)


def test_first_takes_whole_seed_blocks_in_a_stable_order():
    cases = cases_of(irregular(seeds=5))
    block = 2 * 2                                     # sea states x controllers per seed
    head = mf.first(cases, 2 * block)
    assert [c.seed_index for c in head] == [0] * block + [1] * block
    assert mf.first(list(reversed(cases)), 3) == mf.first(list(reversed(cases)), 3)
    assert [c.seed_index for c in mf.first(list(reversed(cases)), block)] == [0] * block
    assert mf.first(cases, None) == cases and mf.first(cases, 0) == []
    with pytest.raises(ValueError):
        mf.first(cases, -1)


# -- sea states seen through an RAO table ----------------------------------------------------
RAO_SWEEP = """\
name = "rao"
[motion]
duration_s = 30.0
taper_s = 5.0
prototype = true
[factors]
seeds = 2
controller = ["fuzzy", "pid"]
sea_states = [
  { table = "box_barge", point_m = [40.0, 10.0, 3.0], heading_deg = 180, hs_m = 2.0, tp_s = 9.0 },
  { table = "box_barge", point_m = [-40.0, 10.0, 3.0], heading_deg = 180, hs_m = 2.0, \
tp_s = 9.0, name = "bow" },
  { table = "barge_pair", body = "a", point_m = [0.0, -10.0, 3.0], heading_deg = 150, \
hs_m = 1.5, tp_s = 10.0, \
relative_to = { table = "barge_pair", body = "b", point_m = [0.0, 10.0, 3.0] } },
]
[measurements]
keep = ["lifting_end_deformation_mm"]
"""


def test_an_rao_sea_state_is_swept_with_its_waves_seed_and_every_field_in_its_key():
    spec = parse_sweep(RAO_SWEEP, "rao.toml")
    aft, bow, pair = spec.sea_states
    assert aft.slug == "rao-box_barge-h180-hs2-tp9" and bow.slug == "bow"
    assert pair.slug == "rao-barge_pair-rel-h150-hs1.5-tp10"
    assert aft.key != bow.key and "relative_to=barge_pair/b" in pair.key   # points differ
    assert all(s.irregular for s in spec.sea_states)   # random: Gumbel fits per sea state
    cases = mf.expand(spec)
    assert len(cases) == 3 * 2 * 2 and len({c.id for c in cases}) == len(cases)
    for case in cases:
        rao = case.motion["rao"]
        assert rao["seed"] == case.streams["waves"] and case.motion["prototype"] is True
    # the controllers of one sea state and seed index see the same waves, and so do the two
    # deck points of one sea (common random numbers); the pair's sea has waves of its own
    by = {}
    for c in cases:
        by.setdefault((c.sea_state, c.seed_index), set()).add(c.motion["rao"]["seed"])
    assert all(len(seeds) == 1 for seeds in by.values())
    for k in range(2):
        a, b, p = (by[(s.key, k)] for s in (aft, bow, pair))
        assert a == b and a != p
    streams = {(c.sea_state, c.seed_index): c.streams for c in cases}
    assert streams[(aft.key, 0)] == streams[(bow.key, 0)] != streams[(aft.key, 1)]
    assert cases[0].motion["rao"]["point_m"] in ((40.0, 10.0, 3.0), [40.0, 10.0, 3.0])


@pytest.mark.parametrize("edit, field, words", [
    (('table = "box_barge", point', 'table = "../../etc/passwd", point'),
     "factors.sea_states[0].table", ["should match pattern"]),
    (("heading_deg = 180, hs_m = 2.0, tp_s = 9.0 }", "heading_deg = 400, hs_m = 2.0, tp_s = 9.0 }"),
     "factors.sea_states[0].heading_deg", ["less than or equal to 360"]),
    (("hs_m = 2.0, tp_s = 9.0 }", "hs_m = 2.0, tp_s = 9.0, seed = 4 }"),
     "factors.sea_states[0].seed", ["wave seed"]),
    ((', name = "bow" }', ' }'),
     "factors.sea_states[1]", ["already another sea state's"]),
])
def test_a_bad_rao_sea_state_names_its_field(tmp_path, edit, field, words):
    assert edit[0] in RAO_SWEEP
    path = tmp_path / "rao.toml"
    path.write_text(RAO_SWEEP.replace(edit[0], edit[1], 1), encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_sweep(path)
    assert info.value.field == field, (info.value.field, str(info.value))
    for w in words:
        assert w in str(info.value), str(info.value)


def test_motion_may_give_the_one_rao_sea_state():
    text = ('name = "one"\n[motion]\nduration_s = 60.0\nprototype = true\n'
            'rao = { table = "box_barge", point_m = [40.0, 10.0, 3.0], hs_m = 2.0, tp_s = 8.0 }\n'
            '[factors]\nseeds = 3\n[measurements]\nkeep = ["lifting_end_deformation_mm"]\n')
    spec = parse_sweep(text, "one.toml")
    [sea] = spec.sea_states
    assert sea.key.startswith("rao:box_barge/None@[40.0, 10.0, 3.0]")
    assert len({c.motion["rao"]["seed"] for c in mf.expand(spec)}) == 3
    with pytest.raises(ConfigError, match="give one of preset, irregular, rao, campaign") as info:
        parse_sweep(text.replace("prototype = true\n", 'prototype = true\npreset = "rough"\n'),
                    "one.toml")
    assert info.value.field == "motion.rao"
