"""Campaigns: parsing and typo errors, the dry run, refusing before anything moves,
PASS / FAIL / ERROR, resuming after an interruption, and the Table 7 acceptance run."""
from __future__ import annotations

import asyncio
import json
import re
import time
from pathlib import Path

import numpy as np
import pytest

from seabench.bench.cli.run import main_run
from seabench.bench.campaigns.campaign import (CampaignRefused, Limit, judge, load_campaign, list_campaigns,
                            load_state, main_check_campaign, parse_campaign,
                            run_campaign)
from seabench.bench.config import load_config
from seabench.bench.campaigns.report import PAPER_DEFORMATION_MM
from seabench.bench.store.runread import RunReader
from seabench.bench.loop.session import bench_session, enable_and_park
from seabench.drivers import clock
from seabench.drivers.errors import ConfigError

ROOT = Path(__file__).resolve().parent.parent
TABLE7 = ROOT / "campaigns" / "table7.toml"

SHORT = """\
name = "short"
[limits]
heave_amplitude_error_pct = { max = 2.0 }
max_tensile_stress_mpa = { max = 50.53 }

[[steps]]
name = "a"
regular = { heave_mm = 8.0, heave_period_s = 4.0 }
duration_s = 10.0
taper_s = 2.0

[[steps]]
name = "b"
regular = { heave_mm = 8.0, heave_period_s = 4.0 }
duration_s = 10.0
taper_s = 2.0
[steps.limits]
max_tensile_stress_mpa = { max = LIMIT_B }

[[steps]]
name = "c"
regular = { heave_mm = 6.0, heave_period_s = 5.0 }
duration_s = 10.0
taper_s = 2.0
"""


def write(tmp_path: Path, text: str, name: str = "c.toml") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def line_of(text: str, needle: str) -> int:
    return next(i for i, ln in enumerate(text.splitlines(), 1) if needle in ln)


# -- parsing ---------------------------------------------------------------------------------
def test_table7_campaign_parses():
    camp = load_campaign(TABLE7)
    assert [s.name for s in camp.steps] == ["slight", "moderate", "rough"]
    assert camp.limits["max_tensile_stress_mpa"].max == pytest.approx(50.53)
    assert camp.limits_of(camp.steps[2])["lifting_end_deformation_mm"].min == \
        pytest.approx(0.8 * 4.15)
    assert str(TABLE7) in list_campaigns(ROOT / "campaigns")


B_LIMIT = "max_tensile_stress_mpa = { max = LIMIT_B }"


@pytest.mark.parametrize("old, new, needle, field", [
    ('name = "b"\n', 'name = "b"\npresett = "slight"\n', "presett", "steps[1].presett"),
    ('name = "b"\n', 'name = "b"\nrepeats = 0\n', "repeats = 0", "steps[1].repeats"),
    (B_LIMIT, "max_tensle_stress_mpa = { max = 50 }", "max_tensle",
     "steps[1].limits.max_tensle_stress_mpa"),
    (B_LIMIT, "heave_amplitude_error_pct = { maxx = 2 }", "maxx",
     "steps[1].limits.heave_amplitude_error_pct.maxx"),
])
def test_typo_names_file_line_and_field(tmp_path, old, new, needle, field):
    text = SHORT.replace(old, new, 1).replace("LIMIT_B", "50.0")
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_campaign(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}:{line_of(text, needle)}: {field}: "), msg
    assert err.value.line == line_of(text, needle)


def test_limit_judges_and_rejects_empty():
    lim = Limit(min=1.0, max=2.0)
    assert (lim.judge(1.5), lim.judge(2.5), lim.judge(None)) == ("PASS", "FAIL", "ERROR")
    with pytest.raises(ValueError):
        Limit()


def test_judge_keeps_fail_apart_from_error_and_info():
    limits = {"max_tensile_stress_mpa": Limit(max=50.53),
              "lifting_end_deformation_mm": Limit(min=3.3, max=5.0, informational=True)}
    assert judge({"max_tensile_stress_mpa": 5.6, "lifting_end_deformation_mm": 9.0},
                 limits)[0] == "PASS"                      # informational: reported only
    assert judge({"max_tensile_stress_mpa": 60.0}, limits)[0] == "FAIL"
    assert judge({"max_tensile_stress_mpa": None}, limits)[0] == "ERROR"


# -- the dry run and refusing before anything moves ------------------------------------------
OUTSIDE = SHORT.replace("LIMIT_B", "50.0").replace(
    "regular = { heave_mm = 6.0, heave_period_s = 5.0 }",
    "regular = { heave_mm = 150.0, heave_period_s = 5.0 }")


def test_check_refuses_a_step_outside_the_envelope(tmp_path, capsys):
    path = write(tmp_path, OUTSIDE)
    assert main_check_campaign([str(path)]) == 3
    out = capsys.readouterr().out
    assert re.search(r"REFUSED c .*heave", out), out
    assert main_check_campaign([str(TABLE7), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["accepted"] and report["estimated_duration_s"] >= 360


def test_run_refuses_before_any_speed_command(tmp_path, capsys):
    path = write(tmp_path, OUTSIDE)
    runs = tmp_path / "runs"
    assert main_run([str(path), "--sim", "--fast", "--runs-dir", str(runs)]) == 3
    assert "nothing was moved" in capsys.readouterr().err
    assert not runs.exists()                                 # no bench, no run started

    async def go():
        async with bench_session(load_config(), sim=True) as rt:
            with pytest.raises(CampaignRefused, match="step c"):
                await run_campaign(rt, load_campaign(path), runs_dir=str(runs), operator="t")
            await asyncio.sleep(1.0)
            legs = [rt.simbench.twins[n] for n in rt.leg_names]
            return [tw.servo_on for tw in legs], [tw.speed_rpm for tw in legs]
    servo, speed = clock.run(go(), virtual=True)
    assert not any(servo) and speed == [0.0] * 6
    assert not runs.exists()


LONG = """\
name = "long"
[[steps]]
name = "hour"
regular = { heave_mm = 8.0, heave_period_s = 4.0 }
duration_s = 7200.0
"""


@pytest.mark.timeout(120)
def test_a_long_steps_pre_flight_does_not_stall_the_loop(tmp_path):
    """A 2 h step's pre-flight (720 000 samples, seconds of work) runs off the loop's thread:
    on real time the loop keeps its period while the campaign is being planned."""
    camp = load_campaign(write(tmp_path, LONG))

    async def go():
        async with bench_session(load_config(), sim=True) as rt:
            await enable_and_park(rt)
            gaps = [0.0]

            async def ticker():       # the loop's thread as any task on it sees it
                last = time.monotonic()
                while True:
                    await asyncio.sleep(0.01)
                    now = time.monotonic()
                    gaps[0], last = max(gaps[0], now - last), now
            tick = asyncio.create_task(ticker())
            task = asyncio.create_task(run_campaign(rt, camp, runs_dir=str(tmp_path / "runs"),
                                                    operator="t"))
            t0 = time.monotonic()
            while rt.safety.state.value != "running" and time.monotonic() - t0 < 60:
                await asyncio.sleep(0.05)
            planned_s = time.monotonic() - t0
            for t in (task, tick):
                t.cancel()
            await asyncio.gather(task, tick, return_exceptions=True)
            return planned_s, gaps[0]
    planned_s, gap_s = asyncio.run(go())
    assert planned_s > 0.5, planned_s           # the pre-flight took time worth the test
    assert gap_s < 0.5, (gap_s, planned_s)      # the loop was never held for long


# -- PASS / FAIL / ERROR and resuming --------------------------------------------------------
def _run(path: Path, runs: Path, config: Path | None = None, *, fault_step: str | None = None,
         cancel_step: str | None = None):
    """Run a campaign on the simulated bench of ``config`` (default: config/bench.sim.toml);
    the steps judged on tracking run on ``mismatched_config``, a plant the controller does
    not assume (tests/conftest.py)."""
    camp = load_campaign(path)

    async def go():
        async with bench_session(load_config(config), sim=True) as rt:
            loop = asyncio.get_running_loop()
            main = asyncio.current_task()

            async def alarm():
                await asyncio.sleep(4.0)
                leg = rt.simbench.twins["leg2"]
                leg.inject_alarm(13)
                while rt.safety.state.value != "fault":
                    await asyncio.sleep(0.1)
                leg.alarm = 0                       # the technician clears it

            def progress(ev):
                if ev["event"] == "started" and ev["step"] == fault_step:
                    loop.create_task(alarm())
                if ev["event"] == "started" and ev["step"] == cancel_step:
                    loop.call_later(4.0, main.cancel)
            return await run_campaign(rt, camp, runs_dir=str(runs), operator="tester",
                                      progress=progress)
    return clock.run(go(), virtual=True)


def test_pass_fail_error_and_resume_from_first_unfinished(tmp_path, mismatched_config):
    path = write(tmp_path, SHORT.replace("LIMIT_B", "1.0"))     # b's stress limit cannot hold
    runs = tmp_path / "runs"
    first = _run(path, runs, mismatched_config, fault_step="c")
    got = {s["name"]: s for s in first["steps"]}
    assert [got[k]["outcome"] for k in "abc"] == ["PASS", "FAIL", "ERROR"]
    assert got["b"]["limits"]["max_tensile_stress_mpa"]["verdict"] == "FAIL"
    assert "AL013" in got["c"]["error"]
    with RunReader(runs / got["c"]["run_id"]) as run:
        assert run.outcome == "fault"
        assert any("AL013" in e.text for e in run.events("fault"))
    again = _run(path, runs, mismatched_config)                 # ERROR counts as unfinished
    by = {s["name"]: s for s in again["steps"]}
    assert by["a"]["skipped"] and by["b"]["skipped"] and not by["c"]["skipped"]
    assert by["a"]["run_id"] == got["a"]["run_id"]
    assert by["c"]["outcome"] == "PASS" and by["c"]["run_id"] != got["c"]["run_id"]


def test_interrupted_campaign_resumes_at_the_interrupted_step(tmp_path, mismatched_config):
    path = write(tmp_path, SHORT.replace("LIMIT_B", "50.0"))
    runs = tmp_path / "runs"
    with pytest.raises(asyncio.CancelledError):
        _run(path, runs, mismatched_config, cancel_step="b")
    state = load_state(runs, load_campaign(path))
    assert list(state["steps"]) == ["a"]
    stopped = [p for p in runs.iterdir() if (p / "manifest.json").is_file()
               and json.loads((p / "manifest.json").read_text())["step"] == "b"]
    assert len(stopped) == 1 and RunReader(stopped[0]).outcome == "stopped"
    again = _run(path, runs, mismatched_config)
    assert [(s["name"], s["skipped"], s["outcome"]) for s in again["steps"]] == [
        ("a", True, "PASS"), ("b", False, "PASS"), ("c", False, "PASS")]


# -- acceptance: the Table 7 campaign on the simulated bench ---------------------------------
@pytest.mark.slow   # three sea states through the full stack: 9 s idle, 25 s on a busy host
def test_table7_acceptance_run(tmp_path, capsys, mismatched_config):
    """The shipped campaign, shortened to 30 s per sea state for the test suite (the full
    one is ``bench run campaigns/table7.toml --sim --fast --json``, about 1 min), on drives
    slower than the controller assumes (``mismatched_config``)."""
    text = re.sub(r'(preset = "\w+")', r"\1\nduration_s = 30.0", TABLE7.read_text())
    path = write(tmp_path, text, "table7.toml")
    runs = tmp_path / "runs"
    assert main_run([str(path), "--config", str(mismatched_config), "--sim", "--fast", "--json",
                     "--runs-dir", str(runs)]) == 0
    result = json.loads(capsys.readouterr().out)
    assert [s["outcome"] for s in result["steps"]] == ["PASS"] * 3
    for s in result["steps"]:
        m = s["measurements"]
        assert m["lifting_end_deformation_mm"] == pytest.approx(PAPER_DEFORMATION_MM[s["name"]],
                                                                rel=0.20)
        assert m["max_tensile_stress_mpa"] < 50.53 and m["max_compressive_stress_mpa"] < 90.6
        assert m["heave_amplitude_error_pct"] <= 2.0
    rough = result["steps"][2]["measurements"]
    assert rough["max_tensile_stress_mpa"] == pytest.approx(5.63, rel=0.20)
    assert rough["max_compressive_stress_mpa"] == pytest.approx(9.98, rel=0.20)
    html = Path(result["report"]).read_text()
    table = html[html.index("Comparison with the paper"):html.index("</table>",
                                                                   html.index("Comparison"))]
    assert table.count("lifting_end_deformation_mm") == 3
    assert table.count("<td class=\"l\">yes</td>") == 5 and "no</td>" not in table


# -- the load-cylinder program ---------------------------------------------------------------
LIFT = """\
name = "lift"
[[steps]]
name = "lift"
regular = { heave_mm = 5.0, heave_period_s = 4.0 }
duration_s = 14.0
taper_s = 1.0
[steps.load_cylinder]
stages = [
  { name = "start", from_s = 0.0, to_s = 2.0, speed_mm_s = 10.0 },
  { name = "constant", from_s = 2.0, to_s = 8.0, speed_mm_s = 10.0 },
  { name = "braking", from_s = 8.0, to_s = 10.0, speed_mm_s = SPEED_END },
]
"""


def test_load_program_is_played_and_recorded(tmp_path):
    camp = parse_campaign(LIFT.replace("SPEED_END", "0.0"))
    prog = camp.steps[0].load_cylinder
    assert [prog.displacement_mm(t) for t in (0, 2, 8, 10, 12)] == pytest.approx(
        [0, 10, 70, 80, 80])                                   # start, constant, braking
    runs = tmp_path / "runs"
    path = write(tmp_path, LIFT.replace("SPEED_END", "0.0"))
    step = _run(path, runs)["steps"][0]
    with RunReader(runs / step["run_id"]) as run:
        a = run.arrays(["load_position_mm", "load_target_mm"])
        assert run.manifest["load_cylinder"]["applied"] is True
        assert any(e.data.get("command") == "load_program" for e in run.events("command"))
    pos, target = a["load_position_mm"], a["load_target_mm"]
    moving = np.isfinite(target)
    assert np.nanmax(target) - np.nanmin(target) == pytest.approx(80.0, abs=0.5)
    assert np.nanmax(pos[moving]) - pos[moving][0] == pytest.approx(80.0, abs=3.0)


def test_load_program_speed_beyond_the_runtime_limit_is_a_config_error():
    text = LIFT.replace("SPEED_END", "0.0").replace(
        'to_s = 8.0, speed_mm_s = 10.0', 'to_s = 8.0, speed_mm_s = 85.0')
    with pytest.raises(ConfigError, match=r":\d+: steps\[0\]\.load_cylinder\.stages\[1\]"
                                          r"\.speed_mm_s: Input should be less than or equal"):
        parse_campaign(text, "lift.toml")


# -- the DH5902N's record counts: import, judge again ------------------------------------------
LOGGER_ONLY = """\
name = "logger"
[[steps]]
name = "s"
regular = { heave_mm = 8.0, heave_period_s = 4.0 }
duration_s = 10.0
taper_s = 2.0
[steps.limits]
max_tensile_stress_mpa = { max = 50.53 }
max_compressive_stress_mpa = { max = 90.6 }
"""


def _without_strain_device(tmp_path: Path) -> Path:
    """config/bench.sim.toml without its Modbus strain transmitter: the paper's bench, whose
    DH5902N logger has no Modbus."""
    text = (ROOT / "config" / "bench.sim.toml").read_text(encoding="utf-8")
    block = re.search(r'\[\[devices\]\]\nname = "strain"\n(?:[^\[\n].*\n|\n)*', text)
    assert block, "config/bench.sim.toml has no strain device block"
    path = tmp_path / "bench.nostrain.toml"
    path.write_text(text.replace(block.group(0), ""), encoding="utf-8")
    assert all(d.kind != "strain" for d in load_config(path).devices)
    return path


def _dhdas_export(path: Path, t0_s: float, seconds: float) -> None:
    """A DH5902N export (tab-separated, time column, µε) of two gauges: A in tension
    1540 + 50 sin µε, B in compression -2700 - 90 sin µε, 20 Hz, 10 s period."""
    t = np.arange(0.0, seconds, 0.05)
    s = np.sin(2 * np.pi * t / 10.0)
    rows = "".join(f"{ti:.2f}\t{1540 + 50 * si:.3f}\t{-2700 - 90 * si:.3f}\n"
                   for ti, si in zip(t, s))
    path.write_text(f"仪器型号\tDH5902N\n采样频率\t20 Hz\n时间(s)\tCH1-1(με)\tCH1-2(με)\n{rows}",
                    encoding="gb18030")


def test_dhdas_import_turns_a_stress_error_into_pass(tmp_path, capsys):
    from seabench.bench.cli.runs import main_runs
    runs = tmp_path / "runs"
    first = _run(write(tmp_path, LOGGER_ONLY), runs, _without_strain_device(tmp_path))
    step = first["steps"][0]
    assert step["outcome"] == "ERROR"                          # no stress recorded
    assert step["limits"]["max_tensile_stress_mpa"]["verdict"] == "ERROR"
    rid = step["run_id"]
    with RunReader(runs / rid) as run:
        t = run.arrays()["t_s"]
    export = tmp_path / "dh5902n.txt"
    _dhdas_export(export, 0.0, float(t[-1] - t[0]) + 20.0)
    offset = float(t[0]) - 5.0                 # the logger started 5 s before the recording
    assert main_runs(["import", rid, str(export), "--offset", str(offset),
                      "--dir", str(runs)]) == 0
    capsys.readouterr()
    # a second import names the option, without a traceback
    assert main_runs(["import", rid, str(export), "--offset", str(offset),
                      "--dir", str(runs)]) == 1
    err = capsys.readouterr().err
    assert "--replace" in err and "Traceback" not in err and len(err.splitlines()) == 1
    assert main_runs(["import", rid, str(export), "--offset", str(offset), "--replace",
                      "--dir", str(runs)]) == 0
    assert main_runs(["judge", "logger", "--dir", str(runs), "--json"]) == 0
    out = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert out["steps"][0]["before"] == "ERROR" and out["steps"][0]["after"] == "PASS"
    state = json.loads((runs / "campaigns" / "logger" / "state.json").read_text())
    s = state["steps"]["s"]
    assert s["outcome"] == "PASS" and s["previous_outcome"] == "ERROR"
    # E·ε over the motion (the 10 s sine is sampled at the loop's times, so its crest is
    # within the cos(2π·0.05 s/10 s) of one sample)
    e_gpa = 3.2
    assert s["measurements"]["max_tensile_stress_mpa"] == pytest.approx(
        e_gpa * (1540 + 50) * 1e-3, rel=0.01)
    assert s["measurements"]["max_compressive_stress_mpa"] == pytest.approx(
        e_gpa * (2700 + 90) * 1e-3, rel=0.01)
    # judging a run of the campaign works too, and an unknown target is a message, exit 2
    assert main_runs(["judge", rid, "--dir", str(runs)]) == 0
    assert "logger s: PASS -> PASS" in capsys.readouterr().out
    assert main_runs(["judge", "nothing-like-this", "--dir", str(runs)]) == 2
    assert "no run matching" in capsys.readouterr().err
