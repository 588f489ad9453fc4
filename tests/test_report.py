"""RunRecording (what a played motion records) and the HTML report written from it."""
from __future__ import annotations

import asyncio
import base64
import hashlib
import json
import re
from html import unescape

import numpy as np
import pytest

from seabench.bench.config import load_config
from seabench.bench.loop.motionspec import plan_motion
from seabench.bench.campaigns.report import main_report, paper_rows, write_run_report
from seabench.bench.store.run_record import RunRecording, measure_run
from seabench.bench.store.runread import RunReader
from seabench.bench.loop.session import bench_session, enable_and_park, play
from seabench.drivers import clock


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A 20 s rough-sea run on the simulated bench, recorded as the dashboard would."""
    runs = tmp_path_factory.mktemp("runs")
    cfg = load_config()
    planned = plan_motion({"preset": "rough", "duration_s": 20.0}, default_taper_s=3.0)

    async def go():
        async with bench_session(cfg, sim=True) as rt:
            await enable_and_park(rt)
            rec = RunRecording.start(rt, planned, directory=str(runs), operator="ana")
            rec.command("ana", "start", preset="rough")
            result = await play(rt, planned, who="ana")
            assert rt.sample_listeners.count(rec._on_sample) == 1
            run_id = rec.finish("completed", result)
            assert rec._on_sample not in rt.sample_listeners
            assert rec.finish("completed") == run_id            # idempotent
            return run_id
    return runs / clock.run(go(), virtual=True)


def test_channels_have_units_and_values(run_dir):
    with RunReader(run_dir) as run:
        ch = run.channels
        a = run.arrays()
    for name in ("heave_cmd_mm", "pitch_meas_deg", "leg1_position_mm", "leg6_speed_cmd_mm_s",
                 "leg3_load_pct", "leg2_following_error_mm", "attitude_pitch_deg",
                 "attitude_acc_z_g", "laser_mm", "laser_t_s", "strain_a_ue", "stress_b_mpa",
                 "pose_t_s"):
        assert name in ch
    moving = np.abs(a["heave_cmd_mm"]) > 1
    assert moving.sum() > 100 and np.nanmax(a["heave_meas_mm"]) == pytest.approx(23.0, abs=0.5)
    assert np.allclose(a["stress_a_mpa"], a["strain_a_ue"] * 3.2e9 * 1e-12, equal_nan=True)
    assert np.nanmean(a["attitude_acc_z_g"]) == pytest.approx(1.0, abs=0.01)
    assert np.all(np.diff(a["t_s"]) > 0)


def test_manifest_and_events(run_dir):
    with RunReader(run_dir) as run:
        m = run.manifest
        kinds = [e.kind for e in run.events()]
        states = [e.text for e in run.events("state")]
        cmd = run.events("command")
    cfg = load_config()
    assert m["config_text"] == open(cfg.source, encoding="utf-8").read()
    assert m["config_sha256"] == cfg.sha256 == hashlib.sha256(m["config_text"].encode()).hexdigest()
    assert m["controller"]["name"] == "fuzzy" and "kp0" in m["controller"]["params"]
    assert "[" in m["controller"]["fuzzy_rules_toml"]
    assert m["sea_state"]["name"] == "preset rough" and m["sea_state"]["duration_s"] == 20.0
    assert m["operator"] == "ana" and m["outcome"] == "completed" and m["git_revision"]
    assert m["software"]["numpy"] and m["started_utc"] and m["stopped_utc"]
    assert "parked -> running" in " ".join(states) and "loop_stats" in kinds
    assert cmd[0].data == {"who": "ana", "command": "start", "preset": "rough"}
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["state"] == "parked" and "motion_t0_s" in metrics


def test_measurements_from_the_recorded_laser(run_dir):
    metrics = json.loads((run_dir / "metrics.json").read_text())
    with RunReader(run_dir) as run:
        meas = measure_run(run_dir, run.manifest["sea_state"], metrics)
    assert 3.0 < meas["lifting_end_deformation_mm"] < 5.0
    assert meas["max_tensile_stress_mpa"] == pytest.approx(5.6, rel=0.05)
    assert meas["prototype_max_tensile_stress_mpa"] == pytest.approx(
        meas["max_tensile_stress_mpa"] * 206 / 3.2)
    rows = {r[0]: r for r in paper_rows("rough", meas)}
    assert rows["max_compressive_stress_mpa"][1] == 9.98
    assert rows["lifting_end_deformation_mm"][3] == pytest.approx(
        100 * (meas["lifting_end_deformation_mm"] / 4.15 - 1))


def test_report_is_self_contained_with_figures(run_dir, capsys):
    path = write_run_report(run_dir)
    html = path.read_text()
    assert path == run_dir / "report.html"
    for section in ("Tracking", "Stresses, model and prototype", "Events",
                    "Comparison with the paper", "Manifest", "fuzzy rule tables"):
        assert section in html
    images = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', html)
    # deck, lifting end, stresses, spectra, following error vs stroke phase, fidelity
    assert len(images) == 6
    for alt in ("following error vs phase", "fidelity"):
        assert f'alt="{alt}"' in html
    for b64 in images:
        assert base64.b64decode(b64)[:8] == b"\x89PNG\r\n\x1a\n"
    assert "src=\"http" not in html and "<script" not in html
    assert main_report([run_dir.name, "--dir", str(run_dir.parent)]) == 0
    assert capsys.readouterr().out.strip() == str(path)


def test_a_run_opened_from_another_thread_stamps_its_events_with_the_loop_clock(tmp_path):
    """The engine opens a run and records its start command from a worker thread: their
    events carry the runtime's time then, not 0.0 (which a report put 7e4 s before the
    motion)."""
    cfg = load_config()
    planned = plan_motion({"preset": "slight", "duration_s": 12.0}, default_taper_s=2.0)

    async def go():
        async with bench_session(cfg, sim=True) as rt:
            await enable_and_park(rt)
            await asyncio.sleep(3.0)
            t_open = rt.now()
            rec = await asyncio.to_thread(RunRecording.start, rt, planned,
                                          directory=str(tmp_path), operator="ana")
            await asyncio.to_thread(rec.command, "ana", "start")
            result = await play(rt, planned, who="ana")
            await asyncio.to_thread(rec.finish, "completed", result)
            return t_open, rec.path
    t_open, path = clock.run(go(), virtual=True)
    assert t_open > 3.0
    with RunReader(path) as run:
        events = run.events()
    started = next(e for e in events if e.text.startswith("recording started"))
    command = next(e for e in events if e.kind == "command")
    # the clock stands still while a thread works (virtual time): exactly the open's time
    assert started.t_s == pytest.approx(t_open) and command.t_s == pytest.approx(t_open)


def test_the_report_of_a_killed_run_says_crashed_with_its_samples(run_dir, tmp_path):
    """A recorder killed mid-run leaves its manifest saying running, no stop time and no
    count: the report says what ``bench runs show`` says (crashed, its real sample count)."""
    import shutil
    killed = tmp_path / run_dir.name
    shutil.copytree(run_dir, killed, ignore=shutil.ignore_patterns("report.html"))
    man = json.loads((killed / "manifest.json").read_text())
    man.update(outcome="running", stopped_utc=None, sample_count=None)
    (killed / "manifest.json").write_text(json.dumps(man))
    with RunReader(killed) as run:
        summary = run.summary()
    assert summary.outcome == "crashed" and summary.sample_count > 100
    html = write_run_report(killed).read_text()
    assert "outcome <b>crashed</b>" in html and f"{summary.sample_count} samples" in html
    assert "outcome <b>running</b>" not in html and "None samples" not in html


@pytest.fixture(scope="module")
def moderate_run(tmp_path_factory):
    """A 45 s moderate-sea play on the default simulated bench (the dynamic plant)."""
    runs = tmp_path_factory.mktemp("moderate")
    cfg = load_config()
    assert cfg.sim.plant == "dynamic"
    planned = plan_motion({"preset": "moderate", "duration_s": 45.0}, default_taper_s=5.0)

    async def go():
        async with bench_session(cfg, sim=True) as rt:
            await enable_and_park(rt)
            rec = RunRecording.start(rt, planned, directory=str(runs), operator="ana")
            return rec.finish("completed", await play(rt, planned, who="ana"))
    return runs / clock.run(go(), virtual=True)


def test_reversal_spikes_in_the_recorded_following_error(moderate_run):
    """The paper's "relatively large displacement change at the highest point and the lowest
    point": on the dynamic plant each leg's following error, against the phase of its stroke,
    is larger at the reversals (0°, 180°) than mid-stroke (90°, 270°); the report plots it."""
    from seabench.bench.analysis.metrics import stroke_phase_profile
    with RunReader(moderate_run) as run:
        a, sea = run.arrays(), run.manifest["sea_state"]
    t0 = json.loads((moderate_run / "metrics.json").read_text())["motion_t0_s"]
    keep = ((a["t_s"] >= t0 + sea["taper_s"])
            & (a["t_s"] <= t0 + sea["duration_s"] - sea["taper_s"]))
    for leg in range(1, 7):
        centres, mean, _ = stroke_phase_profile(a[f"leg{leg}_target_mm"][keep],
                                                a[f"leg{leg}_following_error_mm"][keep], 36)
        # degrees from the nearest reversal (0 or 180) of each 10-degree bin
        off = np.minimum(centres % 180, 180 - centres % 180)
        reversal = np.nanmax(mean[off <= 20])   # the peak near the top and the bottom
        mid = np.nanmean(mean[off >= 70])       # mid-stroke, where the leg runs fastest
        assert reversal > 2 * mid, (leg, reversal, mid)
    assert 'alt="following error vs phase"' in write_run_report(moderate_run).read_text()


def test_report_compares_in_and_out_of_sample_and_notes_yield(run_dir):
    """The paper comparison carries the twin's in-sample and held-out errors and says what was
    fitted to what; a prototype stress above the steel's 355 MPa yield carries a note."""
    html = unescape(write_run_report(run_dir).read_text())
    table = html[html.index("Comparison with the paper"):]
    for column in ("this run, full beat", "twin in-sample %", "twin out-of-sample %"):
        assert column in table
    assert "Fitted the contact stiffness, the contact preload, the telescopic-arm height to 5 " \
           "paper numbers" in table and "refits the twin without the row" in table
    metrics = json.loads((run_dir / "metrics.json").read_text())
    with RunReader(run_dir) as run:
        meas = measure_run(run_dir, run.manifest["sea_state"], metrics)
    c_e = 206 / 3.2
    proto = meas["max_compressive_stress_mpa"] * c_e
    assert proto > 355     # the rough sea's compression at B, about 9.9 MPa x 64.4
    assert f"{proto:.0f} MPa at prototype scale is above the prototype's 355 MPa yield" in html
    assert meas["lifting_end_deformation_beat_mm"] is not None


def test_yield_note_only_above_the_configured_yield():
    from seabench.bench.store.strain import load_material
    m = load_material()
    assert m.prototype_yield_pa == 355e6
    assert m.yield_note(354.9) is None and m.yield_note(None) is None
    assert "1.10×" in m.yield_note(-390.5) and "distorted" in m.yield_note(400.0)
