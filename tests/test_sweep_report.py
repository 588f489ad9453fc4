"""bench sweep report on rows written as a sweep writes them: the fits, their prototype scale,
the responses beside the spectral estimate, the plots."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from seabench.bench.store.strain import load_material
from seabench.bench.sweep.manifest import expand, mark_done, write_manifest
from seabench.bench.sweep.report import sweep_report
from seabench.bench.sweep.spec import parse_sweep

SWEEP = """
name = "report"
root_seed = 3
[motion]
duration_s = 60.0
taper_s = 5.0
[factors]
sea_states = [{ name = "rough", hs_m = 3.0, tp_s = 10.0, gamma = 3.3, prototype = true }]
seeds = 40
controller = ["fuzzy"]
[measurements]
keep = ["max_tensile_stress_mpa", "lifting_end_deformation_mm"]
"""


def test_the_report_fits_scales_and_checks_against_the_spectral_estimate(tmp_path: Path):
    spec = parse_sweep(SWEEP, source="report.toml")
    cases = expand(spec)
    write_manifest(cases, tmp_path, spec)
    rng = np.random.default_rng(5)
    sigma, n_up = 15.0, 40
    for c in cases:
        # a Gaussian narrow-band response: its maximum over N cycles is Rayleigh-extreme
        peaks = sigma * np.sqrt(-2 * np.log(rng.uniform(size=n_up)))
        mark_done(tmp_path, c, {
            "outcome": "completed", "factor_sea_state": c.sea_state, "sea": c.sea,
            "factor_controller": c.factors["controller"],
            "max_tensile_stress_mpa": float(rng.gumbel(9.0, 0.4)),
            "lifting_end_deformation_mm": float(rng.gumbel(20.0, 1.0)),
            "response_heave_max_mm": float(peaks.max()), "response_heave_sigma_mm": sigma,
            "response_heave_upcrossings": n_up,
            "response_pitch_max_deg": None, "response_pitch_sigma_deg": None,
            "response_pitch_upcrossings": None})
    rep = sweep_report(tmp_path)
    assert rep["completed"] == 40 and len(rep["groups"]) == 1
    g = rep["groups"][0]
    # the group and its plots by the sea's name; its key stays beside it
    assert g["name"] == "rough" and g["sea_state"].startswith("jonswap:hs_m=3.0")
    assert Path(g["measurements"]["max_tensile_stress_mpa"]["plot"]).name.startswith("rough-")
    stress = g["measurements"]["max_tensile_stress_mpa"]
    assert stress["gumbel"]["mpm"] == pytest.approx(9.0, abs=0.3)
    lo, hi = stress["gumbel"]["intervals"]["mpm"]
    assert lo < stress["gumbel"]["mpm"] < hi
    c_e = load_material().similitude.ratio("stress")
    assert c_e > 10    # the acrylic model: C_E = E_p / E_m, not 1
    assert stress["prototype"]["ratio"] == pytest.approx(c_e)
    assert stress["prototype"]["gumbel"]["mpm"] == pytest.approx(stress["gumbel"]["mpm"] * c_e)
    assert g["measurements"]["lifting_end_deformation_mm"]["prototype"]["ratio"] == 50.0
    heave = g["responses"]["response_heave_max_mm"]
    assert heave["spectral"]["mpm"] == pytest.approx(sigma * math.sqrt(2 * math.log(n_up)))
    assert 0.9 < heave["ratio_mpm_gumbel_to_spectral"] < 1.1, heave
    assert "no sigma" in g["responses"]["response_pitch_max_deg"]["error"]
    for m in (stress, heave):
        png = Path(m["plot"])
        assert png.stat().st_size > 10_000 and ":" not in png.name
    assert (tmp_path / "report.json").is_file()
