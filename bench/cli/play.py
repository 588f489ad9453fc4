"""``bench play`` and ``bench check``: play one motion and print its tracking metrics, or
pre-flight it alone.

``bench play`` records the run like the dashboard and campaigns (``RunRecording``, in
``--runs-dir``, default ``[recording] directory``) and prints its ``run_id``; ``bench report
RUN`` reads it. It refuses, before anything moves, a motion whose steady window (between the
tapers) cannot hold one period of its longest regular component (``[limits] min_steady_s`` for
irregular seas and profiles), and a run that cannot be recorded. ``--json`` is strict JSON: a
metric that could not be computed is null, with a ``why`` beside it.

    bench play moderate --sim --fast --json
    bench play --profile deck.csv --duration 60
    bench play --jonswap 2.5,8,3.3,7 --prototype --sim --fast
    bench play --jonswap 0.04,4,3.3,7 --duration 200 --sim --fast --iterate 2
    bench play --drive RUN_ID --sim --fast
    bench check rough --duration 120
    bench check campaigns/table7.toml

``--iterate N`` (drive iteration, ``bench/identify.py``) plays N passes and then the corrected
drive as the run; every pass is pre-flighted and recorded, and the figures of each are judged
against the target motion, not the drive. ``--drive RUN_ID`` plays the drive stored with an
iterated run against that run's target.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import signal
import sys
from typing import Any

from seabench.controllers.seastate import MotionError, read_profile_text
from seabench.drivers import clock
from seabench.drivers.errors import ConfigError

from seabench.bench.config import load_config
from seabench.bench.engine.client import find_engine, local_user
from seabench.bench.engine.protocol import EngineLock
from seabench.bench.loop.motionspec import (MotionSpec, PlannedMotion, parse_deck_point, parse_jonswap, parse_spec, plan_motion,
                         preflight, steady_window_problem)
from seabench.bench.store.recording import RecordingError
from seabench.bench.store.run_record import RunRecording, json_clean
from seabench.bench.loop.safety import CommandRefused, State
from seabench.bench.loop.session import SessionError, bench_session, enable_and_park, play, reset_at_start


def _motion_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("preset", nargs="?", help="Table 7 preset: slight, moderate, rough")
    p.add_argument("--profile", help="CSV deck-motion time history (t_s, surge_mm, ..., yaw_deg)")
    p.add_argument("--jonswap", metavar="HS_M,TP_S,GAMMA,SEED", help="irregular sea")
    p.add_argument("--rao", metavar="TABLE[/BODY]@X,Y,Z[+DX,DY]",
                   help="play the --jonswap sea as the motion of this deck point of a bundled "
                        "RAO table (x forward, y port, z up, m; +DX,DY: the barge's place in "
                        "the sea); prototype scale, so it implies --prototype")
    p.add_argument("--relative-to", metavar="TABLE[/BODY]@X,Y,Z[+DX,DY]",
                   help="with --rao: relative to this point of a second barge (double ship)")
    p.add_argument("--heading", type=float, metavar="DEG",
                   help="with --rao: the direction the waves travel towards (180: head seas)")
    p.add_argument("--prototype", action="store_true", help="motion is prototype scale: convert by similitude")
    p.add_argument("--duration", type=float, help="seconds (default: the preset's, or 60 s)")
    p.add_argument("--cycles", type=float, help="whole cycles instead of a duration")
    p.add_argument("--taper", type=float, help="seconds of taper in and out (default: [loop] taper_s)")
    p.add_argument("--config", help="bench TOML (default: config/bench.sim.toml)")


def _motion_defaults() -> dict[str, Any]:
    p = argparse.ArgumentParser(add_help=False)
    _motion_args(p)
    defaults = vars(p.parse_args([]))
    del defaults["config"]
    return defaults


#: every motion, duration and taper option of ``_motion_args`` with its default
MOTION_DEFAULTS = _motion_defaults()


def motion_options_given(args: argparse.Namespace) -> list[str]:
    """The options of ``_motion_args`` (but ``--config``) that ``args`` sets."""
    return [k for k, default in MOTION_DEFAULTS.items() if getattr(args, k) != default]


#: the motion spec's fields that ``_motion_args`` sets from an option of its own
_FLAG_OF = {"duration_s": ("--duration", "duration"), "cycles": ("--cycles", "cycles"),
            "taper_s": ("--taper", "taper")}


def _as_option(err: ConfigError, args: argparse.Namespace) -> ConfigError:
    """``err`` about a spec field an option set, as that option with the value given
    (``--duration: Input should be greater than 0 (got -5)``); any other as it is."""
    flag, dest = _FLAG_OF.get(err.field, ("", ""))
    if getattr(args, dest, None) is None:      # not set by its option (a preset's own)
        return err
    message, got = str(err).removeprefix(f"{err.field}: "), f"{getattr(args, dest):g}"
    return ConfigError(message if got in message else f"{message} (got {got})", field=flag)


def spec_from_args(args: argparse.Namespace, cfg) -> MotionSpec:
    """The motion the arguments name. ``--profile FILE`` is the local user's own file: it is
    read here and passed as its text (``profile_csv``), within ``[limits] max_profile_bytes``,
    so the planner never opens a path it was given. Raises ConfigError (one line)."""
    data: dict[str, Any] = {"prototype": args.prototype}
    if args.duration is not None:
        data["duration_s"] = args.duration
    if args.cycles is not None:
        data["cycles"] = args.cycles
    if args.taper is not None:
        data["taper_s"] = args.taper
    given = [x for x in (args.preset, args.profile, args.jonswap) if x]
    if len(given) != 1:
        raise ConfigError("give one of PRESET, --profile FILE or --jonswap HS,TP,GAMMA,SEED")
    if args.preset:
        data["preset"] = args.preset
    elif args.profile:
        try:
            data["profile_csv"] = read_profile_text(args.profile, cfg.limits.max_profile_bytes)
        except MotionError as err:
            raise ConfigError(str(err)) from None
    elif args.rao:
        data["prototype"] = True                # RAO tables are prototype scale
        data["rao"] = {**parse_jonswap(args.jonswap), **parse_deck_point(args.rao, "--rao")}
        if args.relative_to:
            data["rao"]["relative_to"] = parse_deck_point(args.relative_to, "--relative-to")
        if args.heading is not None:
            data["rao"]["heading_deg"] = args.heading
    else:
        data["irregular"] = parse_jonswap(args.jonswap)
    if not args.rao and (args.relative_to or args.heading is not None):
        raise ConfigError("--relative-to and --heading go with --rao TABLE@X,Y,Z and --jonswap")
    try:
        return parse_spec(data)
    except ConfigError as err:
        raise _as_option(err, args) from None


def plan_from_args(args: argparse.Namespace, cfg, spec: MotionSpec | None = None
                   ) -> tuple[PlannedMotion, object]:
    """(planned motion, pre-flight report) for the motion the arguments name (or ``spec``),
    within the configuration's ``[limits]``."""
    try:
        planned = plan_motion(spec or spec_from_args(args, cfg),
                              default_taper_s=cfg.loop.taper_s,
                              limits=cfg.limits, profile_source=getattr(args, "profile", "") or "")
    except MotionError as err:
        raise ConfigError(str(err)) from None
    except ConfigError as err:
        raise _as_option(err, args) from None
    return planned, preflight(planned, cfg.platform, cfg.limits, loop=cfg.loop)


class NotRecorded(Exception):
    """The run could not be created: the motion is refused."""


class IterationRefused(Exception):
    """A drive iteration cannot go on (a pass's drive fails pre-flight, a stored drive does
    not fit the motion): nothing more moves."""


def main_play(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="bench play", description=__doc__.split("\n\n")[0])
    _motion_args(p)
    p.add_argument("--sim", action="store_true", help="on the simulated bench")
    p.add_argument("--fast", action="store_true", help="virtual time on the in-process link")
    p.add_argument("--controller", choices=("fuzzy", "pid"))
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--runs-dir", help="where the run is recorded (default: [recording] directory)")
    p.add_argument("--reset", action="store_true",
                   help="clear drive alarms found at connect (AL020 after a crash) first")
    p.add_argument("--iterate", type=int, default=0, metavar="N",
                   help="drive iteration: N corrected passes before the recorded run")
    p.add_argument("--frf", metavar="RUN_ID", help="the FRF of a `bench identify` run "
                   "(default with --iterate: identify first, in this session)")
    p.add_argument("--drive", metavar="RUN_ID", help="play the drive stored with an iterated "
                   "run, judged against that run's target (no motion arguments)")
    args = p.parse_args(argv)
    cfg = load_config(args.config)
    iterated = bool(args.iterate or args.drive or args.frf)
    spec, stored = (None, None)
    if iterated:
        from seabench.bench.cli.identify import iteration_inputs
        spec, stored = iteration_inputs(args, cfg)
    planned, report = plan_from_args(args, cfg, spec)
    if not report.accepted:
        print(f"bench play: pre-flight {report.message}; nothing was moved", file=sys.stderr)
        return 3
    problem = steady_window_problem(planned, cfg.limits)
    if problem:
        print(f"bench play: {problem}; nothing was moved", file=sys.stderr)
        return 3
    if args.fast and not (args.sim or cfg.simulated):
        raise ConfigError("--fast needs the simulated bench (--sim)")
    runs_dir = args.runs_dir or cfg.recording.directory
    engine = find_engine(runs_dir, client="cli", user=f"cli:{local_user()}")
    if engine is not None:  # the engine owns the devices: submit, never open them twice
        own = [f for f, on in (("--fast", args.fast), ("--iterate/--drive/--frf", iterated),
                               ("--controller", args.controller), ("--reset", args.reset)) if on]
        if own:
            print(f"bench play: {engine.info.describe()} serves this bench; {', '.join(own)} "
                  "need(s) a bench of its own, so nothing was moved: play without it to submit "
                  "the motion to the engine, or stop the engine first (`bench engine stop`)",
                  file=sys.stderr)
            return 4
        from .attach import play_on_engine
        try:
            result = play_on_engine(engine, (spec or spec_from_args(args, cfg)).model_dump(
                exclude_none=True), planned.duration_s)
        except CommandRefused as err:
            print(f"bench play: {err}", file=sys.stderr)
            return 4
        return _print_result(result, args.json)
    lock = EngineLock(runs_dir, "bench play")  # no engine may start on these devices meanwhile
    try:
        lock.acquire()
    except OSError as err:
        print(f"bench play: the run cannot be recorded in {runs_dir}: {err.strerror or err}; "
              "nothing was moved", file=sys.stderr)
        return 4
    try:
        return _play_here(args, cfg, planned, spec, stored, iterated, runs_dir)
    finally:
        lock.release()


class _CtrlCStops:
    """While a play runs: the first Ctrl-C (or SIGTERM/SIGHUP, which the CLI hands on as one)
    is a controlled stop, tapering out to neutral as the engine's stop does, and the run
    closes ``stopped``; a second one stops at once (speeds zero, servos off). Not installed
    where the loop cannot take signals, nor when SIGINT is ignored (a script's background
    job: Ctrl-C at the terminal is not meant for it)."""

    def __init__(self, rt) -> None:
        self.rt, self.presses, self.by = rt, 0, None
        self._main = asyncio.current_task()
        self._loop = asyncio.get_running_loop()
        self.installed = False
        if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
            return
        try:
            self._loop.add_signal_handler(signal.SIGINT, self._pressed)
            self.installed = True
        except (ValueError, RuntimeError, NotImplementedError):   # not the main thread
            pass

    @property
    def stopped(self) -> bool:
        return self.by is not None

    def _pressed(self) -> None:
        from seabench.bench.cli import interrupted_by
        self.presses += 1
        what = interrupted_by().name
        if self.presses == 1 and self.rt.safety.state in (State.RUNNING, State.TAPERING_OUT):
            self.by = what
            self.rt.stop(f"cli: {what}")
            print(f"bench play: {what}: stopping, tapering out to neutral "
                  f"({self.rt.config.loop.taper_s:g} s; again to stop at once)", file=sys.stderr)
        elif self._main is not None:
            self._main.cancel()        # at once: the session's exit zeroes and switches off

    def undo(self) -> None:
        if self.installed:
            self._loop.remove_signal_handler(signal.SIGINT)
            self.installed = False


def _play_here(args, cfg, planned, spec, stored, iterated: bool, runs_dir: str) -> int:
    ctrl_c: list[_CtrlCStops] = []

    async def go() -> dict:
        async with bench_session(cfg, sim=args.sim, controller=args.controller) as rt:
            for line in await reset_at_start(rt, args.reset, who="cli"):
                print(f"bench play: {line}", file=sys.stderr)
            await enable_and_park(rt, who="cli")
            if iterated:
                from seabench.bench.cli.identify import iterate_and_play
                return await iterate_and_play(rt, planned, spec, runs_dir, passes=args.iterate,
                                              stored=stored)
            ctrl_c.append(_CtrlCStops(rt))
            try:
                return await play_recorded(rt, planned, runs_dir, cfg.operator,
                                           stop_asked=lambda: ctrl_c[0].stopped)
            finally:
                ctrl_c[0].undo()

    try:
        result = clock.run(go(), virtual=args.fast)
    except asyncio.CancelledError:          # the second Ctrl-C: stopped at once
        raise KeyboardInterrupt from None
    except (SessionError, CommandRefused) as err:
        print(f"bench play: {err}", file=sys.stderr)
        return 4
    except NotRecorded as err:
        print(f"bench play: {err}; nothing was moved", file=sys.stderr)
        return 4
    except IterationRefused as err:
        print(f"bench play: {err}; nothing more was moved", file=sys.stderr)
        return 3
    status = _print_result(result, args.json)
    if ctrl_c and ctrl_c[0].stopped and result.get("state") == "parked":
        sig = getattr(signal, ctrl_c[0].by)
        print(f"bench play: stopped by {ctrl_c[0].by}: tapered out to neutral, run "
              f"{result.get('run_id')} closed stopped", file=sys.stderr)
        return 128 + sig.value
    return status


def _print_result(result: dict, as_json: bool) -> int:
    shown = explain_nulls(json_clean(result))
    print(json.dumps(shown, allow_nan=False) if as_json else format_result(shown))
    if result.get("recording_error"):
        print(f"bench play: run {result['run_id']}: {result['recording_error']}", file=sys.stderr)
        return 4
    return 0 if result["state"] == "parked" else 4


async def play_recorded(rt, planned: PlannedMotion, runs_dir: str, operator: str, *,
                        reference=None, extra: dict | None = None, on_open=None,
                        stop_asked=None) -> dict:
    """Open a recording in ``runs_dir`` (parked), play ``planned`` and close the recording:
    ``completed`` with the metrics, ``fault`` when the bench did not end parked or the session
    failed, ``stopped`` when interrupted or when ``stop_asked()`` says a stop was asked for
    (it then tapered out and parked, its metrics kept). Returns ``play``'s result with
    ``run_id`` (and ``recording_error`` when the record could not be finalised). Raises NotRecorded, naming
    the directory, before anything moves when the run cannot be created.

    ``reference``: the target a drive aims at (recorded and judged as the commanded pose,
    see ``RunRecording``); ``extra``: manifest entries; ``on_open(run_dir)``: called once the
    run exists, before anything moves (to store files with it)."""
    try:
        rec = await RunRecording.start_async(rt, planned, directory=runs_dir, operator=operator,
                                             extra=extra, reference=reference)
    except RecordingError as err:
        where = "" if str(runs_dir) in str(err) else f" in {runs_dir}"
        raise NotRecorded(f"the run cannot be recorded{where}: {err}") from None
    rec.command("cli", "start")
    try:
        if on_open is not None:
            on_open(rec.path)
        result = await play(rt, planned, who="cli", run_dir=rec.path, reference=reference)
    except (asyncio.CancelledError, KeyboardInterrupt):
        rec.finish("stopped")
        raise
    except Exception:
        await rec.finish_async("fault")
        raise
    completed = result["state"] == "parked"
    stopped = completed and stop_asked is not None and stop_asked()
    result["run_id"] = rec.run_id
    try:
        await rec.finish_async("stopped" if stopped else "completed" if completed else "fault",
                               result if completed else None)
    except RecordingError as err:
        result["recording_error"] = f"record not finalised: {err}"
    return result


def explain_nulls(result: dict) -> dict:
    """``result`` (strict JSON data) with a ``why`` beside each metric that is null."""
    moved = result.get("state") == "parked"
    if not result.get("dof"):
        result["why"] = "fewer than 4 samples of the motion: no tracking metrics"
    for m in (result.get("dof") or {}).values():
        if m.get("amplitude_error_pct") is not None:
            continue
        if m.get("frequency_hz") is None:
            m["why"] = "not commanded: this degree of freedom stays still"
        elif not moved:
            m["why"] = f"the motion ended ({result.get('state')}) before a fit was possible"
        else:
            m["why"] = "the command is constant in the steady window: nothing to fit"
    for m in (result.get("legs") or {}).values():
        if m.get("rms_following_error_mm") is None:
            m["why"] = "no samples in the steady window"
        elif m.get("rms_following_error_pct") is None:
            m["why"] = "the leg does not move in the steady window: no % of its amplitude"
    att = result.get("attitude")
    if att and att.get("pitch_max_abs_error_deg") is None:
        att["why"] = "no attitude samples in the steady window"
    return result


def format_result(result: dict) -> str:
    """The text of ``bench play``: ``result`` as ``explain_nulls`` returns it."""
    lines = [f"state: {result['state']}" + (f" ({result['fault']})" if result.get("fault") else "")]
    if result.get("run_id"):
        lines.append(f"run: {result['run_id']}")
    lines.append(f"{'dof':6} {'amp cmd':>9} {'amp meas':>9} {'amp err %':>9} {'lag deg':>8} {'rms err':>8}")
    for dof, m in result.get("dof", {}).items():
        if m.get("amplitude_error_pct") is None:
            if m.get("frequency_hz") is not None:   # commanded, yet no fit: say why
                lines.append(f"{dof:6} no fit: {m['why']}")
            continue
        lines.append(f"{dof:6} {m['amplitude_cmd']:9.3f} {m['amplitude_meas']:9.3f} "
                     f"{m['amplitude_error_pct']:9.3f} {m['phase_lag_deg']:8.3f} {m['rms_error']:8.4f}  {m['unit']}")
    for leg, m in result.get("legs", {}).items():
        pct = m["rms_following_error_pct"]
        if m["rms_following_error_mm"] is None:
            lines.append(f"{leg}: {m['why']}")
            continue
        lines.append(f"{leg}: rms following error {m['rms_following_error_mm']:.4f} mm"
                     + (f" ({pct:.3f} % of {m['motion_amplitude_mm']:.2f} mm)" if pct is not None else ""))
    if "attitude" in result:
        a = result["attitude"]
        if a["samples"]:
            lines.append(f"attitude pitch vs command: max {a['pitch_max_abs_error_deg']:.4f} deg, "
                         f"rms {a['pitch_rms_error_deg']:.4f} deg ({a['samples']} samples)")
    lines += _iteration_lines(result)
    lp = result["loop"]
    lines.append(f"loop: {lp['rate_hz']:g} Hz, period p99 {lp['period_p99_ms']:.2f} ms, "
                 f"period error p99 {lp['period_error_p99_ms']:.3f} ms, overruns {lp['overruns']}")
    lines += _link_lines(lp.get("devices") or {})
    return "\n".join(lines)


#: the transaction counters of a device that mean its link was not clean
LINK_TROUBLE = ("timeouts", "bad_frames", "exceptions", "retries", "late_replies")


def _link_lines(devices: dict) -> list[str]:
    """A line per device whose transactions were not all clean (the play went on, the
    retries hid it): its counts and its last error, so a marginal link is seen."""
    lines = []
    for name, d in devices.items():
        trouble = [f"{d[k]} {k.replace('_', ' ')}" for k in LINK_TROUBLE if d.get(k)]
        if trouble:
            lines.append(f"link {name} ({d['bus']}): {d['ok']} of {d['transactions']} "
                         f"transactions ok; " + ", ".join(trouble)
                         + (f"; last: {d['last_error']}" if d.get("last_error") else ""))
    return lines


def _iteration_lines(result: dict) -> list[str]:
    """The text of an iterated play: each pass's figures against the target, then the run's."""
    if "iterations" not in result:
        return []
    lines = []
    if result.get("identify"):
        lines.append(f"identify: run {result['identify']['run_id']} "
                     f"({result['identify']['state']})")

    def figures(fid: dict) -> str:
        return "; ".join(f"{dof} hs err {m['hs_error_pct']:+.3f} %, coherence "
                         f"{m['coherence']:.5f}, rms err {m['rms_error_pct']:.3f} %"
                         for dof, m in fid.items() if m.get("hs_error_pct") is not None)
    for p in result["iterations"]:
        lines.append(f"pass {p['pass']} (run {p['run_id']}, {p['state']}): "
                     f"{figures(p['fidelity'])}")
    if result.get("iteration_stopped"):
        lines.append(f"iteration stopped: {result['iteration_stopped']}")
    else:
        lines.append(f"final drive (run {result['run_id']}, against the target): "
                     f"{figures(result.get('fidelity') or {})}")
        if result.get("drive"):
            lines.append(f"drive stored: {result['drive']['file']}")
    return lines


def main_check(argv: list[str]) -> int:
    if argv and argv[0].endswith(".toml"):
        from seabench.bench.campaigns.campaign import main_check_campaign
        return main_check_campaign(argv)
    p = argparse.ArgumentParser(prog="bench check", description="pre-flight a motion; nothing moves")
    _motion_args(p)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    cfg = load_config(args.config)
    planned, report = plan_from_args(args, cfg)
    if args.json:
        print(json.dumps({"accepted": report.accepted, "message": report.message,
                          "duration_s": planned.duration_s}, allow_nan=False))
    else:
        print(f"{planned.description}, {planned.duration_s:.1f} s: {report.message}")
    return 0 if report.accepted else 3
