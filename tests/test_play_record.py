"""``bench play`` records its run like the dashboard and campaigns (issue 11, item 5): a run id
found by ``bench runs list`` and ``bench report``, strict JSON with a reason beside each null
metric, a too-short steady window refused before anything moves, and an unrecordable run
refused before the motion."""
from __future__ import annotations

import asyncio
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from seabench.bench.config import LimitsConfig, load_config
from seabench.bench.loop.motionspec import plan_motion, steady_window_problem
from seabench.bench.cli.play import NotRecorded, play_recorded
from seabench.bench.loop.safety import State
from seabench.bench.loop.session import bench_session, enable_and_park
from seabench.controllers.seastate import load_presets
from seabench.drivers import clock

ROOT = Path(__file__).resolve().parent.parent
BENCH = [sys.executable, "-m", "seabench.bench.cli.main"]


def bench(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([*BENCH, *args], capture_output=True, text=True, timeout=timeout,
                          cwd=ROOT)


def strict_json(text: str):
    """json.loads that refuses NaN / Infinity (Python's json accepts them by default)."""
    def refuse(token: str):
        raise ValueError(f"not strict JSON: {token}")
    return json.loads(text, parse_constant=refuse)


def runs_in(directory: Path) -> list[Path]:
    return sorted(p for p in directory.iterdir() if p.is_dir()) if directory.exists() else []


# -- a played motion is a recorded run ----------------------------------------------------------

@pytest.fixture(scope="module")
def played(tmp_path_factory):
    """``bench play moderate --sim --fast --json`` for 20 s (10 s steady: one pitch period)."""
    runs = tmp_path_factory.mktemp("runs")
    r = bench("play", "moderate", "--sim", "--fast", "--json", "--duration", "20",
              "--runs-dir", str(runs))
    assert r.returncode == 0, r.stderr
    return runs, strict_json(r.stdout)


def test_play_prints_a_run_id_that_runs_list_finds(played):
    runs, out = played
    assert out["state"] == "parked"
    listed = bench("runs", "list", "--dir", str(runs), "--json")
    assert listed.returncode == 0, listed.stderr
    rows = strict_json(listed.stdout)
    assert [row["run_id"] for row in rows] == [out["run_id"]]
    manifest = json.loads((runs / out["run_id"] / "manifest.json").read_text())
    assert manifest["outcome"] == "completed"
    assert manifest["sea_state"]["description"] == "preset moderate"
    metrics = strict_json((runs / out["run_id"] / "metrics.json").read_text())
    assert metrics["dof"]["heave"]["amplitude_cmd"] == pytest.approx(
        out["dof"]["heave"]["amplitude_cmd"])


def test_the_recorded_run_holds_the_whole_motion(played):
    from seabench.bench.store.runread import RunReader
    runs, out = played
    with RunReader(runs / out["run_id"]) as run:
        a = run.arrays()
    t0 = strict_json((runs / out["run_id"] / "metrics.json").read_text())["motion_t0_s"]
    moving = a["t_s"][(a["t_s"] >= t0) & (a["t_s"] <= t0 + 20.0)]
    rate_hz = out["loop"]["rate_hz"]
    assert moving.size >= int(20.0 * rate_hz) - 1       # every cycle of the 20 s motion
    # the commanded heave amplitude the recording holds is the preset's (presets.toml)
    heave_mm = load_presets()["moderate"].amplitude[2] * 1e3
    assert heave_mm == pytest.approx(18.0)
    assert out["dof"]["heave"]["amplitude_cmd"] == pytest.approx(heave_mm, abs=0.01)


def test_bench_report_reads_the_played_run(played):
    runs, out = played
    r = bench("report", "--dir", str(runs), out["run_id"])
    assert r.returncode == 0, r.stderr
    assert (runs / out["run_id"] / "report.html").is_file()


def test_null_metrics_say_why(played):
    _, out = played
    for dof in ("surge", "sway", "roll", "yaw"):   # moderate moves only heave and pitch
        m = out["dof"][dof]
        assert m["amplitude_error_pct"] is None and m["phase_lag_deg"] is None
        assert "stays still" in m["why"]
    for dof in ("heave", "pitch"):
        assert out["dof"][dof]["amplitude_error_pct"] is not None
        assert "why" not in out["dof"][dof]


def test_text_output_names_the_run(tmp_path):
    r = bench("play", "moderate", "--sim", "--fast", "--duration", "20", "--runs-dir",
              str(tmp_path))
    assert r.returncode == 0, r.stderr
    line = next(x for x in r.stdout.splitlines() if x.startswith("run: "))
    assert [p.name for p in runs_in(tmp_path)] == [line.split()[1]]
    assert not [x for x in r.stdout.splitlines() if x.startswith("link ")]   # all clean


def test_text_output_shows_a_link_that_needed_retries():
    """CRC errors on one drive's replies: the retries keep the play going, and the text says
    which device, how many of its transactions were clean and what went wrong."""
    from seabench.bench.cli.play import explain_nulls, format_result
    from seabench.bench.loop.session import play
    from seabench.bench.store.run_record import json_clean
    from seabench.sim.bus import corrupt_crc
    cfg = load_config()
    planned = plan_motion({"preset": "moderate", "duration_s": 22.0}, default_taper_s=1.0)

    async def go():
        async with bench_session(cfg, sim=True) as rt:
            await enable_and_park(rt)
            leg2, bus = rt.simbench.twins["leg2"], rt.simbench.buses[rt.devices.bus_of("leg2")]
            replies = [0]

            def every_twentieth(unit: int, reply: bytes) -> bytes:   # a marginal link
                if unit == leg2.unit:
                    replies[0] += 1
                    if replies[0] % 20 == 0 and replies[0] <= 160:
                        return corrupt_crc(1)(unit, reply)
                return reply
            bus.manipulator = every_twentieth
            return await play(rt, planned)
    result = clock.run(go(), virtual=True)
    assert result["state"] == "parked"
    text = format_result(explain_nulls(json_clean(result)))
    [line] = [x for x in text.splitlines() if x.startswith("link ")]
    assert line.startswith("link leg2 (legs-a): ") and "8 retries" in line, line
    assert "8 bad frames" in line and "transactions ok" in line, line


# -- a steady window too short to measure is refused --------------------------------------------

def test_a_play_shorter_than_one_period_is_refused_before_anything_moves(tmp_path):
    # moderate: pitch period 10 s (presets.toml); 10 s minus two 5 s tapers leaves 0 s
    r = bench("play", "moderate", "--sim", "--fast", "--json", "--duration", "10",
              "--runs-dir", str(tmp_path))
    assert r.returncode == 3
    assert r.stdout == "" and "Traceback" not in r.stderr
    assert r.stderr.strip() == (
        "bench play: steady window 0 s (duration 10 s minus 2 x 5 s taper) is shorter than "
        "the longest period 10 s: play at least 20 s; nothing was moved")
    assert runs_in(tmp_path) == []


def test_a_shorter_taper_makes_a_short_play_legal():
    # 14 s with 2 s tapers: 10 s steady, exactly the 10 s pitch period
    planned = plan_motion({"preset": "moderate", "duration_s": 14, "taper_s": 2})
    assert steady_window_problem(planned, LimitsConfig()) is None
    planned = plan_motion({"preset": "moderate", "duration_s": 13.9, "taper_s": 2})
    assert "steady window 9.9 s" in steady_window_problem(planned, LimitsConfig())


@pytest.mark.parametrize("spec, min_steady_s, problem", [
    ({"irregular": {"hs_m": 2, "tp_s": 8}, "duration_s": 39, "taper_s": 5}, 30.0,
     "steady window 29 s (duration 39 s minus 2 x 5 s taper) is shorter than the minimum "
     "steady window ([limits] min_steady_s) 30 s: play at least 40 s"),
    ({"irregular": {"hs_m": 2, "tp_s": 8}, "duration_s": 40, "taper_s": 5}, 30.0, None),
    ({"irregular": {"hs_m": 2, "tp_s": 8}, "duration_s": 39, "taper_s": 5}, 20.0, None),
    ({"preset": "rough", "duration_s": 12, "taper_s": 1}, 30.0,
     "steady window 10 s (duration 12 s minus 2 x 1 s taper) is shorter than the longest "
     "period 11.5 s: play at least 13.5 s"),
])
def test_steady_window_rule(spec, min_steady_s, problem):
    # rough: heave 10 s, pitch 11.5 s (presets.toml); an irregular sea has no regular period
    planned = plan_motion(spec)
    assert steady_window_problem(planned, LimitsConfig(min_steady_s=min_steady_s)) == problem


def test_an_irregular_play_under_the_minimum_is_refused(tmp_path):
    # a prototype-scale sea (Hs 2 m at 1:50) within the envelope, too short to measure
    r = bench("play", "--jonswap", "2,8,3.3,1", "--prototype", "--sim", "--fast",
              "--duration", "30", "--runs-dir", str(tmp_path))
    assert r.returncode == 3
    assert "steady window 20 s" in r.stderr and "[limits] min_steady_s" in r.stderr
    assert "play at least 40 s" in r.stderr and runs_in(tmp_path) == []


# -- a run that cannot be recorded does not move ------------------------------------------------

def test_a_run_that_cannot_be_created_refuses_the_motion(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory\n")
    runs_dir = str(blocker / "runs")           # cannot be created, even by root
    planned = plan_motion({"preset": "moderate", "duration_s": 20})

    async def go():
        async with bench_session(load_config(), sim=True) as rt:
            await enable_and_park(rt)
            t0, legs_mm = rt.motion_t0, list(rt.pos_mm)
            with pytest.raises(NotRecorded) as refused:
                await play_recorded(rt, planned, runs_dir, "ana")
            await asyncio.sleep(20 * rt.period_s)      # had it started, the legs would move
            return str(refused.value), rt.motion_t0 == t0, rt.safety.state, \
                list(rt.pos_mm), legs_mm
    err, same_t0, state, legs_after, legs_before = clock.run(go(), virtual=True)
    assert err.startswith("the run cannot be recorded") and runs_dir in err
    assert same_t0                               # no motion was started
    assert state is State.PARKED
    # parked, the legs hold within a few µm; 2 s into the motion they would be millimetres off
    assert legs_after == pytest.approx(legs_before, abs=0.05)


def test_the_cli_names_the_runs_directory_it_cannot_use(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory\n")
    r = bench("play", "moderate", "--sim", "--fast", "--duration", "20", "--runs-dir",
              str(blocker / "runs"))
    assert r.returncode == 4 and "Traceback" not in r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("bench play: the run cannot be recorded") and str(blocker) in last
    assert last.endswith("nothing was moved") and r.stdout == ""


# -- the HDF5 export, for pandas and for h5py ---------------------------------------------------

def test_hdf5_export_reads_in_pandas_and_h5py_with_time_and_units(played, tmp_path):
    pd = pytest.importorskip("pandas")
    pytest.importorskip("tables")
    h5py = pytest.importorskip("h5py")
    from seabench.bench.store.runread import RunReader
    runs, out = played
    h5 = tmp_path / "run.h5"
    r = bench("runs", "export", "--dir", str(runs), out["run_id"], "--format", "hdf5",
              "--out", str(h5))
    assert r.returncode == 0, r.stderr
    with RunReader(runs / out["run_id"]) as run:        # the recording, read from SQLite
        expected = run.arrays()
    frame = pd.read_hdf(h5)                              # no key: the file's only DataFrame
    assert list(frame.columns) == list(expected)
    np.testing.assert_array_equal(frame["t_s"].to_numpy(), expected["t_s"])
    np.testing.assert_array_equal(frame["heave_meas_mm"].to_numpy(), expected["heave_meas_mm"])
    # units as the channel names spell them (bench/run_record.py's list of channels)
    units = {"t_s": "s", "heave_meas_mm": "mm", "pitch_cmd_deg": "deg",
             "leg1_speed_mm_s": "mm/s", "leg1_load_pct": "%", "attitude_acc_z_g": "g",
             "pose_t_s": "s", "leg1_position_mm": "mm"}
    with h5py.File(h5, "r") as f:
        samples = f["samples"]
        assert set(samples) == set(expected)
        np.testing.assert_array_equal(samples["t_s"][()], expected["t_s"])
        for name, unit in units.items():
            assert samples[name].attrs["unit"] == unit, name
        assert all("unit" in samples[name].attrs for name in samples)
        # the time axis: t_s is a dimension scale attached to each channel
        heave = samples["heave_meas_mm"]
        assert heave.dims[0][0].name == "/samples/t_s"
        np.testing.assert_array_equal(heave.dims[0][0][()], expected["t_s"])
        assert json.loads(f.attrs["units_json"])["leg1_speed_mm_s"] == "mm/s"
        assert json.loads(f.attrs["manifest_json"])["run_id"] == out["run_id"]


def test_a_play_that_faults_is_recorded_as_a_fault(tmp_path):
    planned = plan_motion({"preset": "moderate", "duration_s": 20})

    async def go():
        async with bench_session(load_config(), sim=True) as rt:
            await enable_and_park(rt)

            async def alarm():
                await asyncio.sleep(4.0)
                rt.simbench.twins["leg2"].inject_alarm(13)   # AL013, emergency stop input
            injected = asyncio.get_running_loop().create_task(alarm())
            result = await play_recorded(rt, planned, str(tmp_path), "ana")
            await injected
            return result
    result = clock.run(go(), virtual=True)
    assert result["state"] == "fault"
    run = tmp_path / result["run_id"]
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["outcome"] == "fault"
    assert not (run / "metrics.json").exists()          # metrics only for a completed run
