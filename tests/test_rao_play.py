"""The RAO motions on the simulated bench: played, recorded, followed."""
from __future__ import annotations

import pytest


@pytest.mark.timeout(180)
def test_a_barge_deck_point_and_two_barges_relative_motion_play_on_the_simulated_bench(
        tmp_path):
    """Both RAO motions play Parked to Parked on the virtual-time simulated bench, recorded,
    and the platform follows them (heave tracked within a few per cent of its sigma)."""
    from seabench.api import Bench
    one = {"rao": {"table": "box_barge", "hs_m": 2.0, "tp_s": 8.0, "heading_deg": 180,
                   "point_m": [40, 10, 3], "seed": 1}, "prototype": True, "duration_s": 40}
    rel = {"rao": {"hs_m": 2.0, "tp_s": 8.0, "heading_deg": 150, "point_m": [0, -15, 3],
                   "seed": 1, "relative_to": {"table": "box_barge", "point_m": [0, 15, 3],
                                              "offset_m": [0, -70]}},
           "prototype": True, "duration_s": 40}
    # the multibody pair (the hulls' interaction in it), lifting points either side of the gap
    pair = {"rao": {"table": "barge_pair", "body": "a", "hs_m": 2.0, "tp_s": 10.0,
                    "heading_deg": 150, "point_m": [0, 5, 3], "seed": 1,
                    "relative_to": {"table": "barge_pair", "body": "b", "point_m": [0, -5, 3]}},
            "prototype": True, "duration_s": 40}
    with Bench.simulated(fast=True, runs_dir=tmp_path) as bench:
        bench.enable()
        for spec in (one, rel, pair):
            run = bench.play(spec=spec)
            assert run.completed, (run.state, run.outcome, run.metrics.get("fault"))
            assert run.manifest["sea_state"]["description"].startswith(
                f"rao {spec['rao'].get('table', 'box_barge')}")
            heave = run.metrics["fidelity"]["heave"]
            assert heave["rms_error_pct"] < 10.0, heave


@pytest.mark.timeout(180)
def test_bench_play_rao_plays_a_deck_point_relative_to_another_barge(tmp_path):
    """``bench play --jonswap ... --rao TABLE/BODY@X,Y,Z --relative-to ...`` (prototype scale
    implied) on the virtual-time simulated bench: parked again, the spec as given."""
    import json
    import subprocess
    import sys
    out = subprocess.run(
        [sys.executable, "-m", "seabench", "play", "--jonswap", "2.0,10,3.3,1",
         "--rao", "barge_pair/a@0,5,3", "--relative-to", "barge_pair/b@0,-5,3",
         "--heading", "150", "--duration", "40", "--sim", "--fast", "--json",
         "--runs-dir", str(tmp_path)], capture_output=True, text=True, timeout=170)
    assert out.returncode == 0, out.stderr[-2000:]
    result = json.loads(out.stdout)
    assert result["state"] == "parked"
    assert result["fidelity"]["heave"]["rms_error_pct"] < 10.0


@pytest.mark.parametrize("argv, words", [
    (["--jonswap", "2,8,3.3,1", "--rao", "../../etc/passwd@1,2,3"], ["--rao", "TABLE[/BODY]@X,Y,Z"]),
    (["--jonswap", "2,8,3.3,1", "--rao", "box_barge@1,2"], ["--rao", "X,Y,Z (m)"]),
    (["--jonswap", "2,8,3.3,1", "--rao", "box_barge@1,2,3e4"], ["point_m.2", "1000"]),
    (["--jonswap", "2,8,3.3,1", "--heading", "90"], ["go with --rao"]),
    (["--jonswap", "2,8,3.3,1", "--rao", "box_barge@1,2,3", "--heading", "500"],
     ["heading_deg", "360"]),
])
def test_bench_play_rao_arguments_are_checked_naming_the_option(argv, words):
    import argparse

    from seabench.bench.cli.play import _motion_args, spec_from_args
    from seabench.bench.config import load_config
    from seabench.drivers.errors import ConfigError
    p = argparse.ArgumentParser()
    _motion_args(p)
    args = p.parse_args(argv)
    with pytest.raises(ConfigError) as info:
        spec_from_args(args, load_config())
    for w in words:
        assert w in str(info.value), str(info.value)


def test_bench_play_drive_refuses_an_rao_point_as_it_refuses_every_motion_option():
    """``--drive RUN_ID`` plays the stored target: a stray ``--rao`` is refused, not ignored."""
    import argparse

    from seabench.bench.cli.identify import iteration_inputs
    from seabench.bench.cli.play import _motion_args
    from seabench.bench.config import load_config
    from seabench.drivers.errors import ConfigError
    p = argparse.ArgumentParser()
    _motion_args(p)
    p.add_argument("--iterate", type=int, default=0)
    p.add_argument("--drive")
    p.add_argument("--frf")
    p.add_argument("--runs-dir")
    args = p.parse_args(["--drive", "20261221-000000-x", "--rao", "box_barge@1,2,3"])
    with pytest.raises(ConfigError, match="give no motion"):
        iteration_inputs(args, load_config())
