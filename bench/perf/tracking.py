"""Tracking, virtual-time and loop benchmarks of the motion stack.

    bench perf tracking [--cycles 6] [--states slight,moderate,rough] [--irregular
            0.04,4,3.3,7] [--irregular-duration 120] [--json]
        per Table 7 sea state and one model-scale irregular sea, on the configured plant
        (dynamic by default), simulated bench, wire timing on, virtual time, the columns
        pid_ff (PID + feedforward), fuzzy_ff (fuzzy self-tuning PID + feedforward) and
        fuzzy_ff_comp (fuzzy + feedforward + reversal compensation + APC on periodic motions),
        side by side; and pid_ff_ideal, PID + feedforward on the ideal plant, for how much the
        plant counts.
    bench perf sim [--duration 60] [--compare-pty] [--json]
        the three Table 7 sea states through the full stack on the in-process link: virtual
        seconds per wall second, on the ideal and the dynamic plant ([sim] plant) one after
        the other, each plant's whole session (set-up and parking included) in the wall time,
        after an untimed 12 s warm-up play that takes the process's one-off costs (imports,
        first calls) off whichever plant runs first; the interpreter beside the figures
        (``loopstats.interpreter``); with --compare-pty, one state
        (configured plant) also in real time on the pseudo-terminal link, and the tracking
        figures of both side by side.
    bench perf loop [--duration 600] [--json]
        the control loop in real time on the pseudo-terminal link (pymodbus over pyserial to
        the twins, which run in a child process as the devices would): period p50/p99, p99
        period error, overruns, cycle and compute time, per-bus utilisation, beside the host's
        own sleep lateness measured by a sibling process over the same minutes.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import time
from typing import Any

import numpy as np

from seabench.drivers import clock

from seabench.bench.config import BenchConfig, load_config
from seabench.bench.loop.loopstats import (LOOP_TARGET_P99_ERROR_MS, HostProbe, host_floor_note,
                                            interpreter)
from seabench.bench.analysis.metrics import reversal_metrics
from seabench.bench.loop.motionspec import parse_jonswap, plan_motion
from seabench.bench.store.run_record import json_clean
from seabench.bench.loop.session import bench_session, enable_and_park, play, simulated_on_ptys

STATES = ("slight", "moderate", "rough")
#: ``[sim] plant`` values ``bench perf sim`` measures side by side
PLANTS = ("ideal", "dynamic")
#: ``bench perf sim``'s untimed warm-up play (s): the shortest the default tapers allow
WARMUP_S = 12.0
#: reply timeout on the pty link in these benchmarks: the simulated buses share the process
#: with the client, and this class of host stalls a thread for tens of ms (perf loop prints it)
PTY_TIMEOUT_MS = 100.0
TARGETS = {"amplitude_error_pct": 2.0, "phase_lag_deg": 2.0, "rms_following_error_pct": 2.0,
           "pitch_imu_deg": 0.1}


def summarise(result: dict[str, Any]) -> dict[str, Any]:
    """The acceptance figures of one play: heave and pitch amplitude error and phase lag, the
    worst leg's RMS following error in % of its motion amplitude, attitude agreement."""
    dof = result["dof"]
    legs = result["legs"]
    worst_leg = max(legs.values(), key=lambda m: m["rms_following_error_pct"] or 0.0)
    att = result.get("attitude", {})
    return {
        "heave_amplitude_error_pct": dof["heave"]["amplitude_error_pct"],
        "heave_phase_lag_deg": dof["heave"]["phase_lag_deg"],
        "pitch_amplitude_error_pct": dof["pitch"]["amplitude_error_pct"],
        "pitch_phase_lag_deg": dof["pitch"]["phase_lag_deg"],
        "cycles": min(dof["heave"]["cycles"] or 0, dof["pitch"]["cycles"] or 0),
        "worst_leg_rms_following_error_pct": worst_leg["rms_following_error_pct"],
        "pitch_imu_max_error_deg": att.get("pitch_max_abs_error_deg"),
        "loop_period_error_p99_ms": result["loop"]["period_error_p99_ms"],
        "overruns": result["loop"]["overruns"],
        "loop": result["loop"],
        "state": result["state"],
    }


def meets(s: dict[str, Any]) -> bool:
    return (s["state"] == "parked"
            and abs(s["heave_amplitude_error_pct"]) <= TARGETS["amplitude_error_pct"]
            and abs(s["pitch_amplitude_error_pct"]) <= TARGETS["amplitude_error_pct"]
            and abs(s["heave_phase_lag_deg"]) <= TARGETS["phase_lag_deg"]
            and abs(s["pitch_phase_lag_deg"]) <= TARGETS["phase_lag_deg"]
            and s["worst_leg_rms_following_error_pct"] <= TARGETS["rms_following_error_pct"]
            and (s["pitch_imu_max_error_deg"] or 0) <= TARGETS["pitch_imu_deg"])


async def _play_states(cfg, states, controller: str, spec_extra: dict, sim: bool = True,
                       pty_cfg=None, specs: dict[str, dict] | None = None) -> dict[str, dict]:
    """Play each preset of ``states`` (with ``spec_extra``), then each of ``specs`` (name ->
    motion spec), on one bench session; each play's ``summarise`` with its reversal figures,
    fidelity and APC's corrections, and its virtual and wall time."""
    out = {}
    plays = [(name, {"preset": name, **spec_extra}) for name in states]
    plays += list((specs or {}).items())
    async with bench_session(pty_cfg or cfg, sim=sim and pty_cfg is None,
                             controller=controller) as rt:
        await enable_and_park(rt, who="perf")
        for name, spec in plays:
            planned = plan_motion(spec, default_taper_s=cfg.loop.taper_s)
            loop = asyncio.get_running_loop()
            w0, t0 = time.perf_counter(), loop.time()
            result = await play(rt, planned, who="perf")
            s = summarise(result) if result["dof"] else {"state": result["state"],
                                                          "fault": result.get("fault")}
            s["virtual_s"], s["wall_s"] = loop.time() - t0, time.perf_counter() - w0
            if result["dof"]:
                h = rt.history
                rev = reversal_metrics(np.asarray(h.t_s) - rt.motion_t0,
                                       np.asarray(h.leg_target_mm), np.asarray(h.leg_meas_mm),
                                       rt.leg_names, planned.taper_s,
                                       planned.duration_s - planned.taper_s)
                s["reversal_peak_following_error_mm"] = rev["worst_peak_mm"]
                s["fidelity"] = {d: result["fidelity"].get(d, {}) for d in ("heave", "pitch")}
                s["apc"] = json_clean(rt.apc.summary()) if rt.apc is not None else None
            out[name] = s
    return out


#: the columns of ``bench perf tracking``: (controller, [compensation] and [apc] enabled, plant)
COLUMNS = {"pid_ff": ("pid", False, None), "fuzzy_ff": ("fuzzy", False, None),
           "fuzzy_ff_comp": ("fuzzy", True, None), "pid_ff_ideal": ("pid", False, "ideal")}
IRREGULAR = "0.04,4,3.3,7"


def column_config(cfg: BenchConfig, compensated: bool, plant: str | None) -> BenchConfig:
    """``cfg`` with reversal compensation and APC on or off, on ``plant`` (None: as is)."""
    update: dict[str, Any] = {
        "compensation": cfg.compensation.model_copy(update={"enabled": compensated}),
        "apc": cfg.apc.model_copy(update={"enabled": compensated})}
    if plant:
        update["sim"] = cfg.sim.model_copy(update={"plant": plant})
    return cfg.model_copy(update=update)


def column_figures(s: dict[str, Any], irregular: bool) -> dict[str, Any]:
    """The figures of one cell of the table: amplitude error % and phase lag ° (heave and
    pitch; for an irregular sea its fidelity instead: hs_error_pct, rms_error_pct,
    coherence), the worst leg's RMS following error % of amplitude, the peak following error
    at the reversals (mm)."""
    if "heave_amplitude_error_pct" not in s:
        return {"state": s["state"], "fault": s.get("fault")}
    out: dict[str, Any] = {"state": s["state"]}
    if irregular:
        for dof in ("heave", "pitch"):
            f = s["fidelity"][dof]
            for k in ("hs_error_pct", "rms_error_pct", "coherence"):
                out[f"{dof}_{k}"] = f.get(k)
    else:
        for k in ("heave_amplitude_error_pct", "heave_phase_lag_deg",
                  "pitch_amplitude_error_pct", "pitch_phase_lag_deg"):
            out[k] = s[k]
    out["worst_leg_rms_following_error_pct"] = s["worst_leg_rms_following_error_pct"]
    out["reversal_peak_following_error_mm"] = s["reversal_peak_following_error_mm"]
    if s.get("apc"):
        out["apc"] = {d: {k: v[k] for k in ("amplitude_pct", "phase_deg", "updates")}
                      for d, v in s["apc"]["dofs"].items()}
    return out


def _fmt(v: Any, digits: int = 3) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def main_tracking(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="bench perf tracking")
    p.add_argument("--config")
    p.add_argument("--states", default=",".join(STATES))
    p.add_argument("--cycles", type=float, default=6.0, help="cycles of the slowest DOF")
    p.add_argument("--irregular", default=IRREGULAR, metavar="HS_M,TP_S,GAMMA,SEED",
                   help="a model-scale JONSWAP ('' for none)")
    p.add_argument("--irregular-duration", type=float, default=120.0, metavar="S")
    p.add_argument("--columns", default=",".join(COLUMNS))
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    cfg = load_config(args.config)
    states = [s for s in args.states.split(",") if s]
    extra = {"cycles": args.cycles}
    specs = ({"irregular": {"irregular": parse_jonswap(args.irregular),
                            "duration_s": args.irregular_duration}} if args.irregular else {})
    raw = {}
    for col in args.columns.split(","):
        controller, compensated, plant = COLUMNS[col]
        raw[col] = clock.run(_play_states(column_config(cfg, compensated, plant), states,
                                          controller, extra, specs=specs), virtual=True)
    motions = states + list(specs)
    table = {m: {col: column_figures(raw[col][m], m in specs) for col in raw} for m in motions}
    out = {"plant": cfg.sim.plant, "cycles": args.cycles, "irregular": args.irregular,
           "irregular_duration_s": args.irregular_duration, "table": table,
           "meets_1pct_1deg": {m: _within(table[m].get("fuzzy_ff_comp", {})) for m in states},
           "runs": raw}
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"tracking on the simulated bench, plant {cfg.sim.plant!r} (pid_ff_ideal: the ideal "
          f"plant), wire timing on, virtual time; presets {args.cycles:g} cycles after the "
          f"taper-in" + (f", irregular JONSWAP {args.irregular} (model scale) for "
                         f"{args.irregular_duration:g} s" if args.irregular else ""))
    print(markdown_table(table, list(raw)))
    for m, ok in out["meets_1pct_1deg"].items():
        print(f"{m}: fuzzy_ff_comp {'within' if ok else 'NOT within'} 1 % amplitude and 1 deg")
    return 0


def _within(f: dict[str, Any]) -> bool:
    keys = ("heave_amplitude_error_pct", "pitch_amplitude_error_pct")
    lags = ("heave_phase_lag_deg", "pitch_phase_lag_deg")
    return (f.get("state") == "parked" and all(abs(f[k]) <= 1.0 for k in keys)
            and all(abs(f[k]) <= 1.0 for k in lags))


def markdown_table(table: dict[str, dict[str, dict]], columns: list[str]) -> str:
    """The tracking table as markdown: one row per (motion, figure), one column per column."""
    rows = [("amplitude error heave / pitch (%)", "heave_amplitude_error_pct",
             "pitch_amplitude_error_pct", 3),
            ("phase lag heave / pitch (°)", "heave_phase_lag_deg", "pitch_phase_lag_deg", 3),
            ("Hs error heave / pitch (%)", "heave_hs_error_pct", "pitch_hs_error_pct", 2),
            ("RMS error heave / pitch (% of σ)", "heave_rms_error_pct", "pitch_rms_error_pct", 2),
            ("coherence heave / pitch", "heave_coherence", "pitch_coherence", 3),
            ("worst-leg RMS following error (% of amplitude)",
             "worst_leg_rms_following_error_pct", None, 3),
            ("peak following error at reversals (mm)", "reversal_peak_following_error_mm",
             None, 3)]
    lines = ["| motion | figure | " + " | ".join(f"`{c}`" for c in columns) + " |",
             "|---|---|" + "---:|" * len(columns)]
    for motion, cells in table.items():
        for label, k1, k2, digits in rows:
            if all(k1 not in cells[c] for c in columns):
                continue
            vals = []
            for c in columns:
                f = cells[c]
                v = _fmt(f.get(k1), digits) + ("" if k2 is None else f" / {_fmt(f.get(k2), digits)}")
                vals.append(v if f.get("state") == "parked" else f"{f.get('state')}")
            lines.append(f"| {motion} | {label} | " + " | ".join(vals) + " |")
    return "\n".join(lines)


def _median_round(rounds: list[dict[str, dict]], name: str) -> dict[str, Any]:
    """Plant ``name``'s figures of its median round by speed-up (the lower middle of an even
    count), with every round's speed-up beside them (``speedups``)."""
    ranked = sorted(rounds, key=lambda r: r[name]["speedup"])
    return {**ranked[(len(ranked) - 1) // 2][name],
            "speedups": [r[name]["speedup"] for r in rounds]}


def main_sim(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="bench perf sim")
    p.add_argument("--config")
    p.add_argument("--duration", type=float, default=60.0, help="seconds per sea state")
    p.add_argument("--compare-pty", metavar="STATE", nargs="?", const="moderate",
                   help="also play STATE in real time on the pty link and compare")
    p.add_argument("--rounds", type=int, default=3, help=(
        "rounds of both plants, their order alternating (default 3): this host's speed moves "
        "by up to 2x from one minute to the next, so each round's ratio is of the same minute"))
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    if args.rounds < 1:
        p.error(f"--rounds: wants at least 1 (got {args.rounds})")
    cfg = load_config(args.config)
    extra = {"duration_s": args.duration}
    host = interpreter()
    # The process's one-off costs (lazy imports, first calls) on an untimed short play first:
    # otherwise the plant timed first pays them and the other does not.
    w0 = time.perf_counter()
    clock.run(_play_states(cfg, [STATES[0]], cfg.loop.controller, {"duration_s": WARMUP_S}),
              virtual=True)
    warmup_wall_s = time.perf_counter() - w0
    # both plants in each round, one after the other on the same host minute: the configured
    # one first in the first round, the order alternating after it
    names = list(dict.fromkeys([cfg.sim.plant, *PLANTS]))
    rounds: list[dict[str, dict]] = []
    for k in range(args.rounds):
        one: dict[str, dict] = {}
        for name in (names if k % 2 == 0 else names[::-1]):
            plant_cfg = cfg.model_copy(update={"sim": cfg.sim.model_copy(update={"plant": name})})
            w0 = time.perf_counter()
            virtual = clock.run(_play_states(plant_cfg, STATES, cfg.loop.controller, extra),
                                virtual=True)
            wall = time.perf_counter() - w0
            played = sum(v["virtual_s"] for v in virtual.values())
            plays_wall = sum(v["wall_s"] for v in virtual.values())
            one[name] = {"virtual": virtual, "played_s": played, "wall_s": wall,
                         "speedup": played / wall, "plays_wall_s": plays_wall,
                         "plays_speedup": played / plays_wall}
        rounds.append(one)
    plants = {name: _median_round(rounds, name) for name in names}
    ratios = [r["dynamic"]["speedup"] / r["ideal"]["speedup"] for r in rounds]
    out: dict[str, Any] = {**plants[cfg.sim.plant], "plant": cfg.sim.plant, "plants": plants,
                           "rounds": [{name: r[name]["speedup"] for name in names}
                                      | {"dynamic_over_ideal": q} for r, q in zip(rounds, ratios)],
                           "dynamic_over_ideal": float(np.median(ratios)),
                           "warmup_s": WARMUP_S, "warmup_wall_s": warmup_wall_s, "host": host}
    virtual = out["virtual"]
    if args.compare_pty:
        with simulated_on_ptys(cfg, timeout_ms=PTY_TIMEOUT_MS, child=True) as (pty_cfg, _):
            real = asyncio.run(_play_states(cfg, [args.compare_pty], cfg.loop.controller, extra,
                                            pty_cfg=pty_cfg))
        v, r = virtual[args.compare_pty], real[args.compare_pty]
        out["pty"] = real
        out["agreement"] = {k: abs(v[k] - r[k]) if v[k] is not None and r[k] is not None
                            else None for k in
                            ("heave_amplitude_error_pct", "pitch_amplitude_error_pct",
                             "heave_phase_lag_deg", "pitch_phase_lag_deg",
                             "worst_leg_rms_following_error_pct")}
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"warm-up (untimed): {WARMUP_S:g} s of {STATES[0]} on plant {cfg.sim.plant!r} in "
          f"{warmup_wall_s:.2f} s wall, the process's imports and first calls included")
    for k, r in enumerate(out["rounds"], start=1):
        print(f"round {k}: " + ", ".join(f"{name} {r[name]:.1f}x" for name in names)
              + f"; dynamic / ideal {r['dynamic_over_ideal']:.2f}")
    for plant, res in plants.items():
        print(f"full stack, in-process link, wire timing on, plant {plant!r}, the median of "
              f"{args.rounds} round(s): {res['played_s']:.1f} s of sea states in "
              f"{res['wall_s']:.1f} s wall = {res['speedup']:.1f}x real time (target >= 20x; "
              f"the plays alone {res['plays_speedup']:.1f}x, without the session's set-up and "
              f"parking; the rounds {', '.join(f'{x:.1f}' for x in res['speedups'])})")
        for name, s in res["virtual"].items():
            print(f"  {name:9} {s['virtual_s']:6.1f} s in {s['wall_s']:5.2f} s "
                  f"({s['virtual_s'] / s['wall_s']:.1f}x)")
    print(f"dynamic / ideal, the median of the rounds' ratios: {out['dynamic_over_ideal']:.2f}")
    print(f"host: Python {host['python']} ({host['executable']}, libpython {host['libpython']})")
    if args.compare_pty:
        v, r = virtual[args.compare_pty], out["pty"][args.compare_pty]
        print(f"\n{args.compare_pty}: virtual time (in-process) vs real time (pty, pymodbus)")
        for k, d in out["agreement"].items():
            unit = "deg" if "lag" in k else "pp"
            print(f"  {k:36} {_fmt(v[k], 4):>9} {_fmt(r[k], 4):>9}  |diff| {_fmt(d, 4)} {unit} "
                  "(target <= 0.5)")
        if None in out["agreement"].values():
            print("  (- : too short to measure; play at least five cycles after the taper-in)")
    return 0


def main_loop(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="bench perf loop")
    p.add_argument("--config")
    p.add_argument("--duration", type=float, default=600.0)
    p.add_argument("--state", default="moderate")
    p.add_argument("--realtime", type=int, default=None, metavar="PRIORITY",
                   help="run the loop under SCHED_FIFO at this priority (root)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    cfg = load_config(args.config)
    if args.realtime is not None:
        cfg = cfg.model_copy(update={"loop": cfg.loop.model_copy(
            update={"realtime_priority": args.realtime})})
    with simulated_on_ptys(cfg, timeout_ms=PTY_TIMEOUT_MS, child=True) as (pty_cfg, _):
        with HostProbe() as probe:
            res = asyncio.run(_play_states(cfg, [args.state], cfg.loop.controller,
                                           {"duration_s": args.duration}, pty_cfg=pty_cfg))
    s = res[args.state]
    s["host_sleep_jitter"] = jitter = probe.result or {}
    if args.json:
        print(json.dumps(s))
        return 0
    if jitter:
        print(f"host, measured by a sibling process during the run: a {jitter['sleep_ms']:.0f} ms "
              f"sleep wakes late by p50 {jitter['late_p50_ms']:.2f} ms, p99 "
              f"{jitter['late_p99_ms']:.2f} ms, p99.9 {jitter['late_p999_ms']:.1f} ms, max "
              f"{jitter['late_max_ms']:.1f} ms ({jitter['samples']} samples): the floor under "
              "the figures below")
    ended = "" if s["state"] == "parked" else f" (ended early: {s['state']}, see the log)"
    print(f"{s['virtual_s']:.0f} s of {args.duration:.0f} s of {args.state}{ended} in real time on the "
          f"pty link at {cfg.loop.rate_hz:g} Hz: p99 period error "
          f"{s['loop_period_error_p99_ms']:.3f} ms (target <= {LOOP_TARGET_P99_ERROR_MS:g} ms), "
          f"overruns {s['overruns']} (target 0)")
    lp = s["loop"]
    print(f"  period p50 {lp['period_p50_ms']:.2f} ms, max {lp['period_max_ms']:.1f} ms; cycle (read, "
          f"compute, write) p50 {lp['cycle_p50_ms']:.2f} ms, p99 {lp['cycle_p99_ms']:.2f} ms; "
          f"compute p99 {lp['compute_p99_ms']:.2f} ms; alarm polls put off "
          f"{lp['alarm_polls_deferred']}; bus use "
          + ", ".join(f"{k} {v:.0%}" for k, v in lp["bus_utilisation"].items()))
    print("  transaction round trips (request on the wire to reply decoded; the theory is in the "
          "README's bus arithmetic):")
    print(f"    {'bus':7} {'device':10} {'p50 ms':>7} {'p99 ms':>7} {'max ms':>7} {'timeouts':>8} "
          f"{'bad':>4}")
    for name, d in lp["devices"].items():
        print(f"    {d['bus']:7} {name:10} {_fmt(d['latency_p50_ms'], 2):>7} "
              f"{_fmt(d['latency_p99_ms'], 2):>7} {_fmt(d['latency_max_ms'], 1):>7} "
              f"{d['timeouts']:>8} {d['bad_frames']:>4}")
    if note := host_floor_note(jitter.get("late_p99_ms"), LOOP_TARGET_P99_ERROR_MS):
        print(note)
    return 0
