"""The ``bench`` command line as a technician and a script use it: real subprocesses, the
simulated bench on real pseudo-terminals, JSON contracts, and errors that name what is wrong."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
BENCH = [sys.executable, "-m", "seabench.bench.cli.main"]


def bench(*args: str, timeout: float = 120, check: bool = False) -> subprocess.CompletedProcess:
    return subprocess.run([*BENCH, *args], capture_output=True, text=True, timeout=timeout,
                          cwd=ROOT, check=check)


@pytest.fixture(scope="module")
def served_bench():
    """``bench sim serve`` in a subprocess: {bus name: pty path}."""
    proc = subprocess.Popen([*BENCH, "sim", "serve"], stdout=subprocess.PIPE, text=True, cwd=ROOT)
    buses = {}
    deadline = time.monotonic() + 30
    while len(buses) < 4 and time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        word, name, path = line.split()
        assert word == "bus" and os.path.exists(path)
        buses[name] = path
    assert set(buses) == {"legs-a", "legs-b", "legs-c", "aux"}, buses
    yield buses
    proc.terminate()
    assert proc.wait(10) == 0


def port(path: str) -> str:
    return f"serial://{path}?baudrate=115200&stopbits=2"


@pytest.mark.pty
def test_scan_finds_the_drives_and_sensors(served_bench):
    r = bench("devices", "scan", "--port", port(served_bench["aux"]), "--ids", "7,16,32,80,99",
              "--json", "--timeout-ms", "150")
    assert r.returncode == 0, r.stderr
    found = {d["unit"]: d["kind"] for d in json.loads(r.stdout)["found"]}
    assert found == {7: "ASD-B2", 16: "modbus device", 32: "modbus device", 80: "WT901C485"}


@pytest.mark.pty
@pytest.mark.parametrize("kind, unit, bus, keys", [
    ("asd-b2", "1", "legs-a", {"alarm_code", "position_puu", "speed_rpm", "load_pct"}),
    ("wt901c485", "0x50", "aux", {"roll_deg", "pitch_deg", "yaw_deg", "acc_g", "gyro_dps",
                                  "temperature_c"}),
    ("laser", "16", "aux", {"distance_mm"}),
    ("strain", "32", "aux", {"channels"}),
])
def test_read_prints_one_json_object_with_the_documented_keys(served_bench, kind, unit, bus, keys):
    r = bench("devices", "read", "--port", port(served_bench[bus]), "--kind", kind, "--id", unit,
              "--json", "--timeout-ms", "300")
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert keys <= set(data)
    if kind == "wt901c485":
        assert len(data["acc_g"]) == 3 and len(data["gyro_dps"]) == 3
        assert abs(data["acc_g"][2] - 1.0) < 0.02  # level, at rest: gravity on z
    if kind == "asd-b2":
        assert data["alarm_code"] == 0 and isinstance(data["position_puu"], int)
        assert data["speed_rpm"] == 0.0  # at rest
    if kind == "strain":
        assert [c["name"] for c in data["channels"]] == ["A", "B"]


@pytest.mark.pty
def test_a_silent_unit_is_reported_with_bus_unit_and_register(served_bench):
    r = bench("devices", "read", "--port", port(served_bench["legs-a"]), "--kind", "asd-b2",
              "--id", "9", "--json", "--timeout-ms", "40")
    assert r.returncode == 2
    assert "unit 9 (0x09)" in r.stderr and "DeviceTimeout" in r.stderr and "0x023C" in r.stderr


@pytest.mark.pty
def test_commission_dry_run_lists_every_write_and_writes_nothing(served_bench):
    r = bench("devices", "commission", "--port", port(served_bench["legs-b"]), "--kind",
              "asd-b2", "--id", "3", "--new-id", "9", "--new-baud", "115200", "--dry-run",
              "--timeout-ms", "300")
    assert r.returncode == 0, r.stderr
    assert "dry run: 10 write(s)" in r.stdout
    assert "P3-00 (0x0300) <- 0x0009" in r.stdout and "P3-01 (0x0302) <- 0x0055" in r.stdout
    after = bench("devices", "read", "--port", port(served_bench["legs-b"]), "--kind", "asd-b2",
                  "--id", "3", "--json", "--timeout-ms", "300")
    assert after.returncode == 0  # still unit 3: nothing was written


def test_bad_config_names_file_line_field_and_range(tmp_path):
    text = (ROOT / "config" / "bench.sim.toml").read_text().replace("unit = 5\n", "unit = 500\n")
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    r = bench("check", "moderate", "--config", str(bad))
    assert r.returncode == 2
    line = next(i for i, ln in enumerate(text.splitlines(), 1) if ln == "unit = 500")
    assert f"{bad}:{line}: devices[4].unit: Input should be less than or equal to 127 (got 500)" \
        in r.stderr  # devices[4] is an ASD-B2: P3-00 takes 0x01..0x7F


def write_profile(path: Path, heave_mm: float = 0.0, pitch_deg: float = 0.0) -> Path:
    import numpy as np
    t = np.arange(0, 20.01, 0.05)
    rows = ["t_s,surge_mm,sway_mm,heave_mm,roll_deg,pitch_deg,yaw_deg"]
    for ti in t:
        w = np.sin(2 * np.pi * ti / 10) * np.sin(np.pi * ti / 20) ** 2
        rows.append(f"{ti:.3f},0,0,{heave_mm * w:.4f},0,{pitch_deg * w:.4f},0")
    path.write_text("\n".join(rows) + "\n")
    return path


@pytest.mark.parametrize("heave_mm, pitch_deg, dof, limit", [(150, 0, "heave", "±100 mm"),
                                                              (0, 12, "pitch", "±10")])
def test_play_refuses_an_over_envelope_motion_before_anything_moves(tmp_path, heave_mm, pitch_deg,
                                                                     dof, limit):
    csv = write_profile(tmp_path / "deck.csv", heave_mm, pitch_deg)
    r = bench("play", "--profile", str(csv), "--sim", "--fast", "--json")
    assert r.returncode == 3
    assert f"rejected: {dof} displacement" in r.stderr and limit in r.stderr
    assert "at t=" in r.stderr and "nothing was moved" in r.stderr
    assert r.stdout == ""


def test_play_json_has_the_documented_shape(mismatched_config, tmp_path):
    # on drives slower than the controller assumes (tests/conftest.py)
    r = bench("play", "moderate", "--config", str(mismatched_config), "--sim", "--fast", "--json",
              "--duration", "30", "--runs-dir", str(tmp_path), timeout=300)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert set(out["dof"]) == {"surge", "sway", "heave", "roll", "pitch", "yaw"}
    for m in out["dof"].values():
        assert {"amplitude_cmd", "amplitude_meas", "amplitude_error_pct", "phase_lag_deg",
                "rms_error"} <= set(m)
    assert set(out["legs"]) == {f"leg{i}" for i in range(1, 7)}
    for m in out["legs"].values():
        assert {"rms_following_error_mm", "rms_following_error_pct"} <= set(m)
    assert {"rate_hz", "period_p99_ms", "overruns"} <= set(out["loop"])
    assert out["state"] == "parked"
    assert abs(out["dof"]["heave"]["amplitude_cmd"] - 18.0) < 0.01
    assert abs(out["dof"]["heave"]["amplitude_error_pct"]) <= 2.0
    assert (tmp_path / out["run_id"] / "manifest.json").is_file()    # the play is a run


def test_costs_benchmark_reports_every_figure_beside_its_target():
    """``bench perf costs`` plumbing, shortened; its figures depend on the host, so only
    their presence is checked here (the exit status says whether the targets were met)."""
    r = bench("perf", "costs", "--samples", "500", "--locked-s", "0.2", "--json")
    assert r.returncode in (0, 1), r.stderr
    out = json.loads(r.stdout)
    assert set(out["targets_met"]) <= set(out["figures"])
    assert {"fuzzy_step_7_legs_us", "preflight_600s_regular_s", "record_60ch_median_us",
            "writer_rows_per_s", "record_locked_max_ms"} <= set(out["targets_met"])
    assert all(v > 0 for k, v in out["figures"].items() if k != "locked_failed_commits")
    assert r.returncode == (0 if all(out["targets_met"].values()) else 1)


def test_similitude_both_ways():
    r = bench("similitude", "--cl", "50", "--quantity", "displacement", "--prototype", "247.7mm")
    assert r.returncode == 0 and "4.954 mm" in r.stdout
    r = bench("similitude", "--cl", "50", "--quantity", "displacement", "--model", "4.954mm")
    assert r.returncode == 0 and "247.7 mm" in r.stdout


def test_live_once_shows_every_device():
    r = bench("live", "--sim", "--once", timeout=60)
    assert r.returncode == 0, r.stderr
    for name in ("leg1", "leg6", "load", "attitude", "laser", "strain"):
        assert name in r.stdout
    assert "position_mm=" in r.stdout and "distance_mm=" in r.stdout


@pytest.mark.pty
def test_sim_serve_stops_when_its_parent_goes():
    """``--until-stdin-closes``: when the parent's end of the pipe closes (as it does when the
    parent dies, even by SIGKILL), the simulated devices stop and their ptys go away."""
    proc = subprocess.Popen([*BENCH, "sim", "serve", "--until-stdin-closes"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        paths = []
        for line in proc.stdout:  # type: ignore[union-attr]
            if line.startswith("bus "):
                paths.append(line.split()[2])
            if len(paths) == 4:
                break
        assert all(os.path.exists(p) for p in paths)
        proc.stdin.close()  # type: ignore[union-attr]
        assert proc.wait(20) == 0
        assert not any(os.path.exists(p) for p in paths)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.pty
def test_benchmarks_run_the_bench_in_a_child_process_and_probe_the_host():
    """``bench perf loop`` / ``--compare-pty`` plumbing: the twins in ``bench sim serve`` as a
    child process, every bus reached through the serial link, the child gone afterwards; and
    the sibling host probe returns its sleep-lateness figures."""
    import asyncio

    from seabench.bench.config import load_config
    from seabench.bench.loop.devices import open_devices
    from seabench.bench.loop.loopstats import HostProbe
    from seabench.bench.loop.session import simulated_on_ptys

    async def read_all(cfg):
        async with open_devices(cfg) as devices:
            legs = [await leg.read_feedback() for leg in devices.legs]
            return legs, sorted(devices.links)

    with HostProbe() as probe:
        with simulated_on_ptys(load_config(), child=True) as (pty_cfg, simbench):
            assert simbench is None
            assert all(b.port.startswith("serial:///dev/") for b in pty_cfg.buses.values())
            legs, buses = asyncio.run(read_all(pty_cfg))
    assert buses == ["aux", "legs-a", "legs-b", "legs-c"] and len(legs) == 6
    # at rest at neutral: leg_min 398.2 mm puts the neutral legs at mid-stroke, to the 0.1 mm
    # leg_min is given in (controllers/kinematics.py: 94.98 of 190 mm)
    stroke = load_config().platform.leg_stroke_mm
    assert all(fb.position_mm == pytest.approx(stroke / 2, abs=0.1) for fb in legs), legs
    paths = [b.port.split("?")[0].removeprefix("serial://") for b in pty_cfg.buses.values()]
    assert not any(os.path.exists(p) for p in paths)           # the child closed its ptys
    assert probe.result is not None and probe.result["samples"] > 10
    assert probe.result["late_max_ms"] >= probe.result["late_p50_ms"] >= 0.0


@pytest.mark.timeout(180)
@pytest.mark.parametrize("sigint", ["default", "ignored"])
def test_sigterm_ends_a_play_as_ctrl_c_does(tmp_path: Path, sigint: str) -> None:
    """``kill`` (SIGTERM) during a play: the legs stop and the servos go off as on Ctrl-C,
    the run closes ``stopped`` (not ``crashed``, its drives left to trip their comm watchdog),
    the command says why and exits 128 + 15, no traceback; also when the process was started
    with SIGINT ignored, as a script's background job is."""
    import signal

    def start() -> None:
        signal.signal(signal.SIGINT, signal.SIG_DFL if sigint == "default" else signal.SIG_IGN)

    runs = tmp_path / "runs"
    proc = subprocess.Popen([*BENCH, "play", "slight", "--sim", "--fast", "--duration", "900",
                             "--runs-dir", str(runs)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=start)
    try:
        deadline = time.monotonic() + 120
        while not list(runs.glob("*/samples.sqlite")) and time.monotonic() < deadline:
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.2)
        time.sleep(2.0)                     # into the motion (virtual time runs ahead)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 128 + signal.SIGTERM, (proc.returncode, err)
    assert "Traceback" not in err, err
    [manifest] = runs.glob("*/manifest.json")
    assert json.loads(manifest.read_text())["outcome"] == "stopped"
    last = err.strip().splitlines()[-1]
    if sigint == "default":         # a controlled stop: tapered out, parked, metrics printed
        assert "bench play: SIGTERM: stopping, tapering out to neutral" in err, err
        assert last.startswith("bench play: stopped by SIGTERM: tapered out to neutral, run "), err
        assert out.startswith("state: parked"), out
    else:                           # SIGINT ignored: no handler of the play's, stopped at once
        assert last == "bench: interrupted by SIGTERM", err


@pytest.mark.timeout(180)
def test_ctrl_c_tapers_a_play_out_and_a_second_one_stops_at_once(tmp_path: Path) -> None:
    """Ctrl-C during a play (no engine): a controlled stop as the engine's, tapering out to
    neutral, the run closed stopped with its metrics (exit 130); a second Ctrl-C during the
    taper stops at once (speeds zero, servos off), still closed stopped."""
    import signal

    def start() -> None:
        signal.signal(signal.SIGINT, signal.SIG_DFL)

    def play(runs: Path) -> subprocess.Popen:
        p = subprocess.Popen([*BENCH, "play", "moderate", "--sim", "--duration", "600",
                              "--runs-dir", str(runs)], cwd=ROOT, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, preexec_fn=start)
        deadline = time.monotonic() + 120
        while not list(runs.glob("*/samples.sqlite")) and time.monotonic() < deadline:
            assert p.poll() is None, p.communicate()
            time.sleep(0.2)
        time.sleep(7.0)                 # real time: past the 5 s taper in
        return p

    once = play(tmp_path / "once")
    once.send_signal(signal.SIGINT)
    out, err = once.communicate(timeout=60)
    assert once.returncode == 130, err
    assert "tapering out to neutral (5 s; again to stop at once)" in err, err
    assert out.startswith("state: parked") and "heave" in out, out
    [manifest] = (tmp_path / "once").glob("*/manifest.json")
    assert json.loads(manifest.read_text())["outcome"] == "stopped"

    twice = play(tmp_path / "twice")
    twice.send_signal(signal.SIGINT)
    time.sleep(1.0)                     # into the taper
    twice.send_signal(signal.SIGINT)
    out, err = twice.communicate(timeout=60)
    assert twice.returncode == 130 and err.strip().splitlines()[-1] == "bench: interrupted", err
    assert "Traceback" not in err and out == "", (out, err)
    [manifest] = (tmp_path / "twice").glob("*/manifest.json")
    assert json.loads(manifest.read_text())["outcome"] == "stopped"


def test_throughput_figures_carry_the_interpreter():
    """``bench perf sim`` prints its figures beside the interpreter that made them (a static,
    PGO-built CPython ran the stack ~15 % faster than a shared-libpython one here)."""
    import sys

    from seabench.bench.loop.loopstats import interpreter

    info = interpreter()
    assert info["python"] == sys.version.split()[0] and info["executable"] == sys.executable
    lib = info["libpython"]
    assert lib in ("static", "unknown") or ("libpython" in lib and os.path.exists(lib)), lib


def test_perf_sim_measures_both_plants_in_each_round(capsys):
    """``bench perf sim --rounds 2``: both plants in each round, their order alternating; the
    figures are the median round's, every round's speed-up beside them (plumbing, not speed)."""
    from seabench.bench.perf.tracking import main_sim

    assert main_sim(["--rounds", "2", "--duration", "12", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [sorted(r) for r in out["rounds"]] == [["dynamic", "dynamic_over_ideal", "ideal"]] * 2
    for name in ("dynamic", "ideal"):
        speedups = out["plants"][name]["speedups"]
        assert speedups == [r[name] for r in out["rounds"]] and min(speedups) > 0
        assert out["plants"][name]["speedup"] == min(speedups)  # two: the lower middle
        assert set(out["plants"][name]["virtual"]) == {"slight", "moderate", "rough"}
    ratios = [r["dynamic"] / r["ideal"] for r in out["rounds"]]
    assert [r["dynamic_over_ideal"] for r in out["rounds"]] == pytest.approx(ratios)
    assert out["dynamic_over_ideal"] == pytest.approx(sum(ratios) / 2)
    assert out["speedup"] == out["plants"][out["plant"]]["speedup"]
    with pytest.raises(SystemExit) as exited:
        main_sim(["--rounds", "0"])
    assert exited.value.code == 2 and "--rounds: wants at least 1 (got 0)" in capsys.readouterr().err


# -- bad input: one line, exit 2, never a traceback ---------------------------------------------
SIM_TOML = (ROOT / "config" / "bench.sim.toml").read_text()


def one_line(r: subprocess.CompletedProcess) -> str:
    """The only line of stderr (a refusal is one line, not a traceback)."""
    assert "Traceback" not in r.stderr, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    return lines[0]


@pytest.mark.parametrize("old, new, expected", [
    ('role = "leg6"', 'role = "leg7"',
     "devices[5] (leg6): role 'leg7' is not one of leg1..leg6, load, attitude, laser, strain"),
    ('role = "leg2"', 'role = "leg1"', "devices[1] (leg2): role 'leg1' is already devices[0] (leg1)"),
    ('role = "load"', 'role = "laser"', "devices[6] (load): role 'laser' needs a laser device, not asd-b2"),
    ("following_error_limit_mm = 5.0", "following_error_limit_mm = 1e9",
     "loop.following_error_limit_mm 1e+09 must be at most platform.leg_stroke_mm 190"),
    ("stale_sensor_s = 0.5", "stale_sensor_s = inf",
     "loop.stale_sensor_s: Input should be a finite number (got inf)"),
    ("[recording]", "[platform]\nleg_min_mm = nan\n\n[recording]",
     "platform.leg_min_mm: Input should be a finite number (got nan)"),
])
def test_check_prints_a_config_refusal_as_one_line(tmp_path, old, new, expected):
    bad = tmp_path / "bad.toml"
    assert old in SIM_TOML
    bad.write_text(SIM_TOML.replace(old, new, 1))
    r = bench("check", "moderate", "--config", str(bad))
    assert r.returncode == 2
    line = one_line(r)
    assert line.startswith(f"bench: {bad}:") and expected in line, line


def test_a_config_that_is_not_utf8_is_named(tmp_path):
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(SIM_TOML.replace("seabench-sim", "banc d'essai \xe9").encode("latin-1"))
    r = bench("check", "moderate", "--config", str(bad))
    assert r.returncode == 2
    assert one_line(r).startswith(f"bench: {bad}: not UTF-8 text: byte 0xE9 at offset")


@pytest.mark.parametrize("args, field", [
    (["--jonswap=-1,8,3.3,1"], "hs_m"),
    (["--jonswap", "2,0,3.3,1"], "tp_s"),
    # an option the operator typed is named as typed, with the value given
    (["moderate", "--duration", "-5"], "--duration: Input should be greater than 0 (got -5)"),
    (["moderate", "--duration", "nan"], "--duration: "),
    (["moderate", "--taper", "-1"], "--taper: Input should be greater than or equal to 0 (got -1)"),
    (["moderate", "--duration", "90000"], "--duration: 90000 s exceeds the configured limit"),
])
def test_play_prints_a_bad_motion_as_one_line(args, field):
    r = bench("play", *args, "--sim", "--fast")
    assert r.returncode == 2
    assert one_line(r).startswith("bench: ") and field in r.stderr
    assert r.stdout == ""


def test_play_names_a_profile_that_is_not_utf8(tmp_path):
    csv = tmp_path / "deck.csv"
    csv.write_bytes(b"t_s,surge_mm,sway_mm,heave_mm,roll_deg,pitch_deg,yaw_deg\n0,\xff,0,0,0,0,0\n")
    r = bench("play", "--profile", str(csv), "--sim", "--fast")
    assert r.returncode == 2
    assert str(csv) in one_line(r)


def test_a_missing_run_is_one_line(tmp_path):
    for args in (["report", "nope", "--dir", str(tmp_path)], ["runs", "show", "nope", "--dir", str(tmp_path)]):
        r = bench(*args)
        assert r.returncode == 1
        assert one_line(r).endswith(f"no run matching 'nope' in {tmp_path}")


@pytest.mark.parametrize("option, value, expected", [
    ("--id", "zz", "argument --id: 'zz' is not a unit id"),
    ("--id", "0", "argument --id: unit id 0 outside 1..255"),
    ("--timeout-ms", "nan", "argument --timeout-ms: nan ms outside (0, 5000]"),
])
def test_devices_read_refuses_a_bad_option(option, value, expected):
    args = {"--id": "1", "--timeout-ms": "100", option: value}
    r = bench("devices", "read", "--port", "sim://legs-a", "--kind", "asd-b2",
              *[w for kv in args.items() for w in kv])
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert expected in r.stderr.strip().splitlines()[-1]


def test_an_unexpected_error_is_one_line_and_v_shows_the_traceback(capsys):
    from seabench.bench.cli.main import _guard

    def broken() -> int:
        raise RuntimeError("boom")

    assert _guard(broken, command="play") == 1
    assert capsys.readouterr().err == ("bench: internal error: RuntimeError: boom "
                                       "(run `bench -v play ...` for the traceback)\n")
    with pytest.raises(RuntimeError, match="boom"):
        _guard(broken, command="play", verbose=True)


# -- a closed pipe ends the output quietly ---------------------------------------------------
@pytest.fixture(scope="module")
def big_runs(tmp_path_factory) -> Path:
    """One run whose list, show and export outputs are each far larger than a pipe's 64 KiB,
    so the writer is still writing when ``head -1`` exits."""
    from seabench.bench.store.recording import Recorder
    root = tmp_path_factory.mktemp("runs")
    manifest = {"operator": "ada", "sea_state": {"name": "SS" + "x" * 200_000}, "config_text": ""}
    with Recorder.open(root, run_id="big", channels=["a_mm", "b_mm"], manifest=manifest) as rec:
        for i in range(20_000):
            rec.record(0.01 * i, [1.0 * i, -i])
        for i in range(1000):
            rec.event(0.0, "note", f"event {i} " + "y" * 200)
        rec.close("completed")
    return root


@pytest.mark.parametrize("args", [["list", "--json"], ["list"], ["show", "big", "--json"],
                                  ["show", "big"],
                                  ["export", "big", "--format", "csv", "--out", "/dev/stdout"]])
def test_runs_piped_into_head_end_without_a_traceback(big_runs, args):
    """``bench runs ... | head -1``: the first line arrives, and the bench says nothing."""
    writer = subprocess.Popen([*BENCH, "runs", *args, "--dir", str(big_runs)], cwd=ROOT,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    head = subprocess.run(["head", "-1"], stdin=writer.stdout, capture_output=True, timeout=60)
    writer.stdout.close()
    err = writer.stderr.read().decode()
    writer.wait(60)
    assert head.stdout.strip(), "head got no line"
    assert err == "", err
