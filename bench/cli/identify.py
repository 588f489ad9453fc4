"""``bench identify`` and the drive iteration of ``bench play --iterate N`` / ``--drive RUN``.

``bench identify`` plays a low-amplitude broadband motion (each DOF an independent
random-phase multisine, flat over ``[iteration] identify_f_min_hz`` .. ``identify_f_max_hz``,
peak ``identify_amplitude_pct`` of the Table 6 displacement envelope, tapered, pre-flighted
and recorded like every play) and stores each DOF's H1 estimate of measured over commanded
pose (``controllers.drive_iteration``) as ``frf.json`` in the run's directory, found again by
its run id (``--frf RUN_ID``).

An iterated play (``iterate_and_play``) plays N passes, each a full recorded and
pre-flighted play of the current drive (the first: the target itself), and corrects the drive
after each from the pass's response error through the regularised inverse of the FRF; then
it plays the final drive as the run. Every pass is judged against the target: its recording
holds the target as ``*_cmd_*`` and the drive as ``*_drive_*``, its metrics compare the
measured pose with the target. Each run's directory holds the drive it played
(``drive.csv``, a profile CSV, and ``drive.json``: the target's spec, the FRF's run, the
pass), so ``bench play --drive RUN_ID`` plays it again against the same target.

    bench identify --sim --fast --json
    bench play --jonswap 0.04,4,3.3,7 --duration 200 --sim --fast --iterate 2 --json
    bench play --drive RUN_ID --sim --fast
"""
from __future__ import annotations

import argparse
import asyncio
import csv
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from seabench.controllers import seastate as ss
from seabench.controllers.drive_iteration import (FrequencyResponse, UpdateSettings,
                                         band_limited_random, estimate_frf, update_drive)
from seabench.drivers import clock
from seabench.drivers.errors import ConfigError

from seabench.bench.config import BenchConfig, load_config
from seabench.bench.analysis.metrics import fidelity
from seabench.bench.loop.motionspec import MotionSpec, PlannedMotion, parse_spec, preflight, steady_window_problem
from seabench.bench.cli.play import (IterationRefused, NotRecorded, motion_options_given,
                                     play_recorded, spec_from_args)
from seabench.bench.store.recording import RecordingError, write_json_atomic
from seabench.bench.store.run_record import json_clean, read_channels
from seabench.bench.store.runread import RunReader
from seabench.bench.loop.safety import CommandRefused
from seabench.bench.engine.client import find_engine
from seabench.bench.engine.protocol import EngineLock
from seabench.bench.loop.session import SessionError, bench_session, enable_and_park, reset_at_start

FRF_FILE = "frf.json"
DRIVE_FILE = "drive.csv"
DRIVE_META_FILE = "drive.json"
MAX_PASSES = 20
#: the figures an iteration pass lists per commanded DOF (bench.analysis.metrics.fidelity)
PASS_FIGURES = ("hs_error_pct", "coherence", "rms_error_pct")


# -- motions on the loop's grid -------------------------------------------------------------
def loop_grid(planned: PlannedMotion, rate_hz: float) -> np.ndarray:
    """Times (s) of a drive's samples: every loop period from 0 to the motion's end."""
    return np.arange(int(math.floor(planned.duration_s * rate_hz + 1e-9)) + 1) / rate_hz


class _Ones:
    """A motion at 1 in every DOF: tapered, it is the taper's envelope."""

    duration_s = math.inf

    def pose(self, t: Any) -> np.ndarray:
        return np.ones((np.atleast_1d(t).size, 6))


def taper_envelope(planned: PlannedMotion, t: np.ndarray) -> np.ndarray:
    """(n,) the planned motion's taper envelope (0 at both ends, 1 in the steady window)."""
    env = ss.Tapered(_Ones(), planned.taper_s, planned.taper_s, planned.duration_s)
    return env.pose(t)[:, 0]


def drive_motion(t: np.ndarray, samples: np.ndarray, target: PlannedMotion,
                 what: str) -> PlannedMotion:
    """The drive ``samples`` ((n, 6) SI at the times ``t``) as a planned motion with the
    target's duration, taper and frequencies, through ``ProfileMotion``'s spline."""
    return PlannedMotion(ss.ProfileMotion(t, samples), target.duration_s, target.freqs_hz,
                         target.taper_s, f"{target.description}, {what}", target.seed)


def identification_motion(cfg: BenchConfig, duration_s: float | None = None,
                          seed: int | None = None) -> tuple[PlannedMotion, np.ndarray]:
    """(planned motion, its samples (n, 6) SI on the loop grid) of ``bench identify``: every
    DOF an independent random-phase multisine over the identification band, peak
    ``identify_amplitude_pct`` of the displacement envelope, tapered by ``[loop] taper_s``."""
    it, rate = cfg.iteration, cfg.loop.rate_hz
    duration = float(duration_s or it.identify_duration_s)
    f_max = it.identify_f_max_hz or cfg.loop.follow_band_fraction * rate
    if not it.identify_f_min_hz < f_max < rate / 2:
        raise ConfigError(f"identification band {it.identify_f_min_hz:g}..{f_max:g} Hz must "
                          f"rise and stay below the loop's Nyquist frequency {rate / 2:g} Hz",
                          field="iteration.identify_f_max_hz")
    p = cfg.platform
    peak = np.array([p.translation_mm * 1e-3] * 3 + [math.radians(p.rotation_deg)] * 3)
    peak *= it.identify_amplitude_pct / 100
    rng = np.random.default_rng(it.identify_seed if seed is None else seed)
    draft = PlannedMotion(None, duration, [None] * 6, cfg.loop.taper_s, "", None)
    t = loop_grid(draft, rate)
    x = np.column_stack([peak[j] * band_limited_random(len(t), rate, (it.identify_f_min_hz,
                                                                      f_max), rng)
                         for j in range(6)])
    x *= taper_envelope(draft, t)[:, None]
    what = (f"identification: broadband {it.identify_f_min_hz:g}..{f_max:g} Hz, peak "
            f"{it.identify_amplitude_pct:g} % of the envelope, seed "
            f"{it.identify_seed if seed is None else seed}")
    planned = PlannedMotion(ss.ProfileMotion(t, x), duration, [None] * 6, cfg.loop.taper_s,
                            what, None)
    return planned, x


def recorded_pose(run_dir: str | Path, t0: float, t: np.ndarray, kind: str = "meas"
                  ) -> np.ndarray:
    """(len(t), 6) SI: the recorded ``{dof}_{kind}_{unit}`` channels of ``run_dir`` at motion
    times ``t`` (loop time − ``t0``), linearly interpolated (NaN rows left out). Raises
    RecordingError naming the run and channel."""
    names = [f"{d}_{kind}_{u}" for d, u in zip(ss.DOFS, ss.UNITS)]
    with RunReader(run_dir) as run:
        a = read_channels(run, names)
    ts = a["t_s"] - t0
    out = np.empty((len(t), 6))
    for j, name in enumerate(names):
        ok = np.isfinite(ts) & np.isfinite(a[name])
        if ok.sum() < 2:
            raise RecordingError(f"run {Path(run_dir).name}: channel {name} has fewer than "
                                 "2 samples")
        out[:, j] = np.interp(t, ts[ok], a[name][ok]) * ss.TO_SI[j]
    return out


# -- stored FRFs and drives -------------------------------------------------------------------
def _run_dir(run: str, runs_dir: str) -> Path:
    from seabench.bench.store.runread import resolve_run
    return resolve_run(run, runs_dir)


def load_frf(run: str, runs_dir: str) -> tuple[str, FrequencyResponse]:
    """(run id, FRF) stored by ``bench identify`` with RUN. Raises RecordingError."""
    path = _run_dir(run, runs_dir) / FRF_FILE
    try:
        return path.parent.name, FrequencyResponse.from_dict(json.loads(path.read_text()))
    except FileNotFoundError:
        raise RecordingError(f"run {path.parent.name} has no {FRF_FILE} (not a `bench "
                             "identify` run)") from None
    except (OSError, ValueError) as err:
        raise RecordingError(f"{path}: {err}") from None


def write_drive(run_dir: Path, t: np.ndarray, samples: np.ndarray, meta: dict) -> None:
    """``drive.csv`` (a profile CSV: t_s, surge_mm, ..., yaw_deg) and ``drive.json``."""
    with open(run_dir / DRIVE_FILE, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(ss.PROFILE_HEADER)
        for ti, row in zip(t, samples / ss.TO_SI):
            w.writerow([f"{ti:.6f}", *(f"{v:.9g}" for v in row)])
    write_json_atomic(run_dir / DRIVE_META_FILE, json_clean(meta))


def load_drive(run: str, runs_dir: str) -> tuple[str, np.ndarray, np.ndarray, dict]:
    """(run id, times, samples (n, 6) SI, drive.json) of the drive stored with RUN. Raises
    RecordingError naming the run and file."""
    where = _run_dir(run, runs_dir)
    try:
        meta = json.loads((where / DRIVE_META_FILE).read_text())
        profile = np.loadtxt(where / DRIVE_FILE, delimiter=",", skiprows=1, ndmin=2)
    except FileNotFoundError as err:
        raise RecordingError(f"run {where.name} has no stored drive ({Path(err.filename).name}"
                             "): not an iterated run") from None
    except (OSError, ValueError) as err:
        raise RecordingError(f"run {where.name}: its stored drive cannot be read: {err}") from None
    if profile.shape[1] != 7 or "target" not in meta:
        raise RecordingError(f"run {where.name}: {DRIVE_FILE} or {DRIVE_META_FILE} is malformed")
    return where.name, profile[:, 0], profile[:, 1:] * ss.TO_SI, meta


def iteration_inputs(args: argparse.Namespace, cfg: BenchConfig) -> tuple[MotionSpec, dict]:
    """For ``bench play``'s iteration options: the target's spec (stored with the run
    ``--drive`` names, else the motion arguments') and the stored inputs: ``frf`` (run id,
    FRF) and ``drive`` (run id, times, samples, meta). Raises ConfigError or RecordingError
    (one line)."""
    if not 0 <= args.iterate <= MAX_PASSES:
        raise ConfigError(f"must be 0..{MAX_PASSES} (got {args.iterate})", field="--iterate")
    runs_dir = args.runs_dir or cfg.recording.directory
    stored: dict[str, Any] = {}
    spec = None if args.drive else spec_from_args(args, cfg)
    if args.drive:
        if motion_options_given(args):
            raise ConfigError("--drive RUN_ID plays against the target stored with the run: "
                              "give no motion, duration or taper", field="--drive")
        stored["drive"] = load_drive(args.drive, runs_dir)
        spec = parse_spec(stored["drive"][3]["target"])
        frf_run = stored["drive"][3].get("frf_run")
        if args.iterate and not args.frf and frf_run:
            stored["frf"] = load_frf(frf_run, runs_dir)
    if args.frf:
        stored["frf"] = load_frf(args.frf, runs_dir)
    if args.frf and not args.iterate:
        raise ConfigError("needs --iterate N (the FRF corrects a drive)", field="--frf")
    return spec, stored


# -- playing them ----------------------------------------------------------------------------
async def _checked(rt, planned: PlannedMotion, what: str) -> None:
    """Pre-flight ``planned`` (off the loop) and refuse it, naming ``what``, if rejected."""
    report = await asyncio.to_thread(preflight, planned, rt.config.platform, rt.config.limits,
                                     loop=rt.config.loop)
    if not report.accepted:
        raise IterationRefused(f"{what}: pre-flight {report.message}")


async def identify_recorded(rt, runs_dir: str, duration_s: float | None = None,
                            seed: int | None = None) -> tuple[dict, FrequencyResponse | None]:
    """Play the identification motion as a recorded run, estimate the FRF from its steady
    window and store it as ``frf.json`` with the run. Returns (``play``'s result with
    ``run_id`` and ``frf``: file and summary, FRF), the FRF None if the bench did not end
    parked. Raises IterationRefused (pre-flight), NotRecorded."""
    cfg = rt.config
    planned, x = identification_motion(cfg, duration_s, seed)
    problem = steady_window_problem(planned, cfg.limits)
    if problem:
        raise IterationRefused(f"identification: {problem}")
    await _checked(rt, planned, "identification")
    extra = {"drive_iteration": {"role": "identify"}}
    result = await play_recorded(rt, planned, runs_dir, cfg.operator, extra=extra)
    if result["state"] != "parked" or result.get("recording_error"):
        return result, None
    run_dir = Path(runs_dir) / result["run_id"]
    t = loop_grid(planned, rt.rate_hz)
    y = recorded_pose(run_dir, rt.motion_t0, t)
    steady = (t >= planned.taper_s) & (t <= planned.duration_s - planned.taper_s)
    frf = estimate_frf(x[steady], y[steady], rt.rate_hz)
    write_json_atomic(run_dir / FRF_FILE, json_clean(frf.as_dict()))
    band = (cfg.iteration.identify_f_min_hz,
            cfg.iteration.identify_f_max_hz or cfg.loop.follow_band_fraction * rt.rate_hz)
    result["frf"] = {"file": str(run_dir / FRF_FILE), "band_hz": list(band),
                     "segment_samples": frf.segment_samples, "dof": frf.summary(band)}
    return result, frf


def _pass_summary(k: int, result: dict, update: dict | None) -> dict:
    """One ``iterations[]`` entry: the pass's run, state and, per commanded DOF, the figures
    of ``PASS_FIGURES`` against the target; ``update``: what the correction after it did."""
    figures = {dof: {key: m.get(key) for key in PASS_FIGURES}
               for dof, m in (result.get("fidelity") or {}).items()
               if m.get("hs_error_pct") is not None}
    out = {"pass": k, "run_id": result.get("run_id"), "state": result.get("state"),
           "fidelity": figures}
    if update is not None:
        out["update"] = update
    return out


async def iterate_and_play(rt, target: PlannedMotion, spec: MotionSpec, runs_dir: str,
                           *, passes: int, stored: dict | None = None) -> dict:
    """N passes of drive iteration towards ``target``, then the final drive as the run.

    ``spec``: the target's spec (stored with every drive, so it can be replayed against it);
    ``stored``: ``frf`` (run id, FRF) to use instead of identifying first, ``drive`` (run id,
    times, samples, meta) to start from instead of the target. Returns the final play's
    result with ``iterations[]``, ``drive`` (where it is stored, from what), ``identify``
    (when measured here) and ``drive_fidelity`` (the measured pose against the drive the loop
    played, for comparison). A pass that does not end parked ends the iteration: its result is
    returned with ``iteration_stopped``. Raises IterationRefused (a pass's drive fails
    pre-flight; nothing more moves), NotRecorded."""
    cfg, stored = rt.config, dict(stored or {})
    # the duration and taper as played, so that a replay plans the very same target
    spec_data = {**spec.model_dump(exclude_none=True), "duration_s": target.duration_s,
                 "taper_s": target.taper_s}
    spec_data.pop("cycles", None)
    rate = rt.rate_hz
    t = loop_grid(target, rate)
    goal = target.motion.pose(t)
    weight = taper_envelope(target, t)
    it = cfg.iteration
    settings = UpdateSettings(it.gain, it.regularisation, it.band_share, it.min_coherence)
    out: dict[str, Any] = {"iterations": []}
    if passes and "frf" not in stored:
        ident, frf = await identify_recorded(rt, runs_dir)
        out["identify"] = {"run_id": ident["run_id"], "state": ident["state"],
                           **({"frf": ident["frf"]} if "frf" in ident else {})}
        if frf is None:
            return {**ident, **out, "iteration_stopped": "the identification did not end "
                    f"parked ({ident['state']}): no drive was iterated"}
        stored["frf"] = (ident["run_id"], frf)
    frf_run, frf = stored.get("frf", (None, None))
    from_drive = stored.get("drive")
    if frf_run is None and from_drive is not None:   # a replay: the FRF its drive came from
        frf_run = from_drive[3].get("frf_run")
    if from_drive is not None:
        if len(from_drive[1]) != len(t) or not np.allclose(from_drive[1], t, atol=1e-6):
            raise IterationRefused(f"the drive of run {from_drive[0]} is not on this motion's "
                                   f"grid ({len(from_drive[1])} samples, {len(t)} expected)")
        samples = from_drive[2]
    else:
        samples = goal.copy()
    meta = {"target": spec_data, "target_description": target.description,
            "duration_s": target.duration_s, "taper_s": target.taper_s, "rate_hz": rate,
            "frf_run": frf_run, "from_drive": from_drive[0] if from_drive else None,
            "settings": settings.__dict__}

    async def run(k: int | None, planned: PlannedMotion, drive: np.ndarray) -> dict:
        what = f"drive pass {k}" if k else "final drive"
        await _checked(rt, planned, what)
        role = {"role": "pass", "pass": k} if k else {"role": "final", "passes": passes}
        info = {**meta, **role, "iterations": out["iterations"]}
        return await play_recorded(
            rt, planned, runs_dir, cfg.operator, reference=target.motion,
            extra={"drive_iteration": {**role, "target": target.description,
                                       "frf_run": frf_run, "from_drive": meta["from_drive"]}},
            on_open=lambda path: write_drive(Path(path), t, drive, info))

    for k in range(1, passes + 1):
        planned = (target if from_drive is None and k == 1
                   else drive_motion(t, samples, target, f"drive pass {k}"))
        result = await run(k, planned, samples)
        if result["state"] != "parked" or result.get("recording_error"):
            out["iterations"].append(_pass_summary(k, result, None))
            return {**result, **out, "iteration_stopped": f"pass {k} ended {result['state']}"
                    f"{': ' + result['recording_error'] if result.get('recording_error') else ''}"
                    ": the final drive was not played"}
        response = recorded_pose(Path(runs_dir) / result["run_id"], rt.motion_t0, t)
        samples, update = update_drive(samples, goal, response, frf, rate, settings, weight)
        out["iterations"].append(_pass_summary(k, result, update))
    final = drive_motion(t, samples, target, "final drive")
    result = await run(None, final, samples)
    run_dir = Path(runs_dir) / result["run_id"]
    out["drive"] = {"run_id": result["run_id"], "file": str(run_dir / DRIVE_FILE),
                    "frf_run": frf_run, "from_drive": meta["from_drive"], "passes": passes}
    if result["state"] == "parked" and not result.get("recording_error"):
        out["drive_fidelity"] = _drive_fidelity(run_dir, rt.motion_t0, target, rate)
    return {**result, **out}


def _drive_fidelity(run_dir: Path, t0: float, target: PlannedMotion, rate_hz: float) -> dict:
    """``bench.analysis.metrics.fidelity`` of the measured pose against the drive the loop played
    (recorded ``*_drive_*``), in the steady window, from the recorded samples as the run's
    own figures are: what the loop achieved of its command."""
    names = [f"{d}_{kind}_{u}" for kind in ("drive", "meas") for d, u in zip(ss.DOFS, ss.UNITS)]
    with RunReader(run_dir) as run:
        a = read_channels(run, names)
    return fidelity(a["t_s"] - t0, np.column_stack([a[c] for c in names[:6]]),
                    np.column_stack([a[c] for c in names[6:]]), target.taper_s,
                    target.duration_s - target.taper_s, rate_hz)


# -- the command ---------------------------------------------------------------------------
def main_identify(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="bench identify", description=(
        "measure the platform's frequency response per DOF with a low-amplitude broadband "
        "motion and store it with the run (frf.json)"))
    p.add_argument("--sim", action="store_true", help="on the simulated bench")
    p.add_argument("--fast", action="store_true", help="virtual time on the in-process link")
    p.add_argument("--duration", type=float,
                   help="seconds (default: [iteration] identify_duration_s)")
    p.add_argument("--seed", type=int,
                   help="the multisine's phases (default: [iteration] identify_seed)")
    p.add_argument("--controller", choices=("fuzzy", "pid"))
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--runs-dir", help="where the run is recorded (default: [recording] directory)")
    p.add_argument("--reset", action="store_true",
                   help="clear drive alarms found at connect (AL020 after a crash) first")
    p.add_argument("--config", help="bench TOML (default: config/bench.sim.toml)")
    args = p.parse_args(argv)
    cfg = load_config(args.config)
    if args.fast and not (args.sim or cfg.simulated):
        raise ConfigError("--fast needs the simulated bench (--sim)")
    if args.duration is not None and not 30 <= args.duration <= cfg.limits.max_motion_s:
        raise ConfigError(f"must be 30..{cfg.limits.max_motion_s:g} s (got {args.duration:g})",
                          field="--duration")
    runs_dir = args.runs_dir or cfg.recording.directory

    async def go() -> dict:
        async with bench_session(cfg, sim=args.sim, controller=args.controller) as rt:
            for line in await reset_at_start(rt, args.reset, who="cli"):
                print(f"bench identify: {line}", file=sys.stderr)
            await enable_and_park(rt, who="cli")
            return (await identify_recorded(rt, runs_dir, args.duration, args.seed))[0]

    engine = find_engine(runs_dir)
    if engine is not None:
        print(f"bench identify: {engine.info.describe()} serves this bench: identification "
              "needs a bench of its own, so nothing was moved (stop the engine first: "
              "`bench engine stop`)", file=sys.stderr)
        return 4
    try:
        with EngineLock(runs_dir, "bench identify"):
            result = clock.run(go(), virtual=args.fast)
    except (SessionError, CommandRefused) as err:
        print(f"bench identify: {err}", file=sys.stderr)
        return 4
    except (NotRecorded, IterationRefused) as err:
        print(f"bench identify: {err}; nothing was moved", file=sys.stderr)
        return 3
    shown = json_clean({k: result.get(k) for k in ("run_id", "state", "fault", "frf",
                                                    "recording_error") if k in result})
    print(json.dumps(shown, allow_nan=False) if args.json else format_identify(shown))
    return 0 if result["state"] == "parked" and "frf" in result else 4


def format_identify(shown: dict) -> str:
    """The text of ``bench identify``."""
    lines = [f"state: {shown['state']}" + (f" ({shown['fault']})" if shown.get("fault") else ""),
             f"run: {shown.get('run_id')}"]
    frf = shown.get("frf")
    if frf:
        lo, hi = frf["band_hz"]
        lines.append(f"frf: {frf['file']} ({lo:g}..{hi:g} Hz, {frf['segment_samples']}-sample "
                     "Welch segments)")
        lines.append(f"{'dof':6} {'gain':>7} {'min':>7} {'max':>7} {'phase deg':>10} {'coh':>6}")
        for dof, m in frf["dof"].items():
            lines.append(f"{dof:6} {m['gain']:7.3f} {m['gain_min']:7.3f} {m['gain_max']:7.3f} "
                         f"{m['phase_deg']:10.2f} {m['coherence']:6.3f}")
    return "\n".join(lines)
