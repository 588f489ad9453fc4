"""bench sweep end to end: a small sweep on a local Dask cluster of two worker processes, each
case the virtual-time simulated bench in its worker; resumed, repeated, reported."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("distributed")

from seabench.bench.sweep.manifest import read_manifest, read_row  # noqa: E402
from seabench.bench.sweep.runner import run_sweep  # noqa: E402
from seabench.bench.sweep.spec import parse_sweep  # noqa: E402

TINY = """
name = "tiny"
root_seed = 7
[motion]
duration_s = 12.0
taper_s = 2.0
[factors]
sea_states = ["slight"]
seeds = 3
controller = ["fuzzy"]
[measurements]
keep = ["max_tensile_stress_mpa", "heave_rms_error_pct", "lifting_end_deformation_mm"]
"""
KEEP = ["max_tensile_stress_mpa", "heave_rms_error_pct", "lifting_end_deformation_mm"]


@pytest.mark.timeout(300)
def test_a_sweep_runs_on_two_workers_resumes_and_repeats(tmp_path: Path) -> None:
    spec = parse_sweep(TINY, source="tiny.toml")
    first = run_sweep(spec, tmp_path / "a", workers=2, limit=2)
    assert first.failures == 0, [r["error"] for r in first.ran]
    assert len(first.ran) == 2 and first.cases == 3
    assert {r["worker"] for r in first.ran} <= set(first.workers)   # rows name their worker
    for r in first.ran:
        assert all(r[m] is not None and r[m] > 0 for m in KEEP), r
        # the measured heave over the steady window: slight heaves 13.5 mm at 4 s, so over
        # 12 - 2 x 2 s two cycles and an excursion near the amplitude
        assert 10.0 < r["response_heave_max_mm"] < 17.0, r
        assert r["response_heave_sigma_mm"] == pytest.approx(13.5 / 2 ** 0.5, rel=0.25), r
        assert r["response_heave_upcrossings"] >= 1
        assert read_row(tmp_path / "a", r["case_id"])["outcome"] == "completed"
    # the realisations differ (own calibration and noise streams); compared as whole rows,
    # since one quantised maximum can coincide (the stress resolves in 0.0096 MPa steps)
    assert len({tuple(r[m] for m in KEEP) for r in first.ran}) == 2

    # a rerun resumes: the two finished cases are skipped, the third runs
    rest = run_sweep(spec, tmp_path / "a", workers=1)
    assert (rest.skipped, len(rest.ran), rest.failures) == (2, 1, 0)
    status = read_manifest(tmp_path / "a")
    assert len(status.cases) == 3

    # the same sweep into another folder, on one worker: identical measurements per case
    again = run_sweep(spec, tmp_path / "b", workers=1, limit=2)
    by_id = {r["case_id"]: [r[m] for m in KEEP] for r in first.ran}
    assert {r["case_id"]: [r[m] for m in KEEP] for r in again.ran} == by_id

    import pyarrow.dataset as ds
    table = ds.dataset(tmp_path / "a" / "parts").to_table()
    assert sorted(table.column("case_id").to_pylist()) == sorted(
        c.id for c in status.cases)

    # the report: 3 cases are too few for a fit, and it says so per measurement
    r = subprocess.run([sys.executable, "-m", "seabench", "sweep", "report",
                        str(tmp_path / "a"), "--json"], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    m = rep["groups"][0]["measurements"]["max_tensile_stress_mpa"]
    assert "at least 10" in m["error"] and m["n"] == 3
    assert "at least 10" in rep["groups"][0]["responses"]["response_heave_max_mm"]["error"]


def test_a_failing_case_comes_back_as_an_error_row(tmp_path: Path) -> None:
    """A case the bench refuses (far outside the envelope) is an error row, not lost, and
    stays pending for the rerun."""
    from seabench.bench.sweep.manifest import expand
    from seabench.bench.sweep.runner import run_case
    spec = parse_sweep(TINY, source="tiny.toml")
    case = expand(spec)[0].model_dump()
    case["motion"] = {"regular": {"heave_mm": 900.0, "heave_period_s": 2.0}, "duration_s": 30.0}
    row = run_case(case, None, KEEP)
    assert row["outcome"] == "error" and "heave" in row["error"], row
    assert all(row[m] is None for m in KEEP)


RAO_CASES = """
name = "rao-tiny"
[motion]
duration_s = 40.0
taper_s = 5.0
prototype = true
[factors]
sea_states = [{ table = "box_barge", point_m = [40.0, 10.0, 3.0], heading_deg = 180, \
hs_m = 2.0, tp_s = 9.0 }]
[measurements]
keep = ["lifting_end_deformation_mm"]
"""


@pytest.mark.timeout(300)
def test_a_case_seen_through_an_rao_table_plays_and_measures_the_response() -> None:
    """A sweep's RAO sea state: the case plays the deck point's motion (the case's waves
    seed, similitude to model scale) on the simulated bench and its row has the measurement
    and the heave response's statistics the report fits."""
    from seabench.bench.sweep.manifest import expand
    from seabench.bench.sweep.runner import run_case
    [case] = expand(parse_sweep(RAO_CASES, source="rao.toml"))
    row = run_case(case.model_dump(), None, ["lifting_end_deformation_mm"])
    assert row["outcome"] == "completed", row
    assert row["sea"] == "rao-box_barge-h180-hs2-tp9"    # the report's name for its group
    assert row["lifting_end_deformation_mm"] > 0
    assert row["response_heave_sigma_mm"] > 1.0 and row["response_heave_upcrossings"] > 5


SEAS = """
name = "seas"
[motion]
duration_s = 60.0
taper_s = 5.0
[factors]
sea_states = ["slight", {{ hs_m = {hs_m}, tp_s = 8.0, gamma = 3.3, prototype = true, \
name = "proto" }}]
seeds = 2
[measurements]
keep = ["heave_rms_error_pct"]
"""


def test_a_sea_that_pre_flight_refuses_refuses_the_sweep_before_any_worker(
        tmp_path: Path) -> None:
    """Each sea state's first case is pre-flighted before a worker starts: a sea beyond the
    envelope stops the sweep with the sea, the case and the DOF named (its other seeds
    are the same spectrum, and fits over the cases let through would miss the largest
    motions); one the loop follows only in part starts, with the bandwidth warning."""
    from seabench.bench.sweep.manifest import expand
    from seabench.bench.sweep.runner import check_seas
    from seabench.drivers.errors import ConfigError

    spec = parse_sweep(SEAS.format(hs_m=2.5), source="seas.toml")
    cases = expand(spec)
    warnings = check_seas(cases)
    # the prototype JONSWAP of Tp 8 s is Tp 1.13 s at 1:50: above the 10 Hz loop's band
    [line] = warnings
    assert "'proto'" in line and "above" in line and "Hz" in line, line
    proto = next(c for c in cases if c.sea == "proto")
    assert f"case {proto.id}" in line

    huge = parse_sweep(SEAS.format(hs_m=25.0), source="seas.toml")
    with pytest.raises(ConfigError) as err:
        check_seas(expand(huge))
    text = str(err.value)
    assert "'proto'" in text and "pre-flight rejected" in text and "no case was started" in text
    assert "heave" in text or "leg" in text, text
    with pytest.raises(ConfigError, match="pre-flight rejected"):
        run_sweep(huge, tmp_path / "out", workers=1)
    rows = tmp_path / "out" / "rows"
    assert not rows.exists() or not any(rows.iterdir())      # nothing ran
