"""Commands that attach to the running engine (``bench engine`` / ``bench serve``).

    bench status [--json]                    the engine's state, motion, run, legs and loop
    bench enable | park | stop | reset       the safety machine's commands
    bench estop                              always allowed: zero speed on every leg, servos off
    bench start PRESET | --motion FILE | --jonswap HS,TP,G,SEED | --campaign NAME|FILE
    bench watch [--rate-hz 4]                a live terminal view of the running engine

Each finds the engine through the runtime file of the bench's runs directory (``--runs-dir``,
else ``[recording] directory`` of ``--config``). A motion or campaign file named here travels
to the engine as its content, never as a path for the engine to open. While an operator holds
the dashboard's control lease, the control commands (enable, park, start, reset) are refused
with the holder's name; stop and e-stop are always accepted. Exit status: 0 done, 1 no engine,
2 bad input, 3 pre-flight rejected, 4 refused by the bench.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from seabench.bench.config import load_config
from seabench.bench.engine.client import FINISH_MARGIN_S, EngineClient, find_engine, local_user
from seabench.bench.engine.protocol import EngineError
from seabench.bench.loop.safety import CommandRefused
from seabench.bench.store.run_record import json_clean
from seabench.controllers.preflight import PreflightError


def _common(prog: str, doc: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description=doc)
    p.add_argument("--config", help="bench TOML (default: the bench folder's)")
    p.add_argument("--runs-dir", help="the bench's runs directory (default: from the config)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    return p


def engine_for(args: argparse.Namespace) -> EngineClient | None:
    cfg = load_config(args.config)
    return find_engine(args.runs_dir or cfg.recording.directory, client="cli",
                       user=f"cli:{local_user()}")


def _need(args: argparse.Namespace, prog: str) -> EngineClient | int:
    client = engine_for(args)
    if client is None:
        cfg = load_config(args.config)
        where = Path(args.runs_dir or cfg.recording.directory).resolve()
        print(f"{prog}: no engine serves the bench of {where} (start one with `bench serve "
              "--sim` or `bench engine --sim`)", file=sys.stderr)
        return 1
    return client


def _run(prog: str, fn) -> int:
    try:
        return fn()
    except PreflightError as err:
        print(f"{prog}: pre-flight {err}; nothing was moved", file=sys.stderr)
        return 3
    except CommandRefused as err:
        print(f"{prog}: {err}", file=sys.stderr)
        return 4
    except EngineError as err:
        print(f"{prog}: {err}", file=sys.stderr)
        return 1


# -- status -------------------------------------------------------------------------------
def main_status(argv: list[str]) -> int:
    args = _common("bench status", "the running engine's state").parse_args(argv)
    client = _need(args, "bench status")
    if isinstance(client, int):
        return client

    def go() -> int:
        status = client.status()
        print(json.dumps(json_clean(status), allow_nan=False) if args.json
              else format_status(status))
        return 0
    return _run("bench status", go)


def format_status(s: dict[str, Any]) -> str:
    eng = s.get("engine") or {}
    lines = [f"state     {s.get('state')}" + (f"  (fault: {s['fault']})" if s.get("fault") else ""),
             f"bench     {s.get('name', '')} ({'simulated' if s.get('simulated') else 'hardware'}), "
             f"engine pid {eng.get('pid')}, {eng.get('clients')} client(s)"
             + (f", control held by {eng['control_holder']}" if eng.get("control_holder") else "")]
    motion = s.get("motion") or {}
    if motion:
        lines.append(f"motion    {motion.get('description', motion)}"
                     + (f"  {s['progress_pct']:.0f} %" if s.get("progress_pct") is not None else ""))
    if s.get("run_id"):
        lines.append(f"recording run {s['run_id']}")
    loop = s.get("loop") or {}
    if loop:
        lines.append("loop      " + ", ".join(f"{k} {v}" for k, v in loop.items()
                                              if not isinstance(v, (dict, list)))[:200])
    legs = s.get("legs") or []
    if legs:
        lines.append("legs      " + "  ".join(
            f"{leg.get('name', i + 1)} {leg.get('position_mm', float('nan')):.1f} mm"
            if isinstance(leg.get("position_mm"), (int, float)) else f"{leg.get('name', i + 1)} -"
            for i, leg in enumerate(legs)))
    if s.get("last_estop"):
        e = s["last_estop"]
        if e.get("zeroed_monotonic_s") is not None:
            ms = (e["zeroed_monotonic_s"] - e["requested_monotonic_s"]) * 1e3
            lines.append(f"e-stop    by {e.get('who') or '?'}: {e.get('drives_zeroed')}/"
                         f"{e.get('drives')} drives at zero speed {ms:.1f} ms after it was taken")
    c = s.get("campaign")
    if c:
        lines.append(f"campaign  {c.get('name')} ({'running' if c.get('running') else 'done'})")
    return "\n".join(lines)


# -- the safety machine's commands ------------------------------------------------------------
def _simple(name: str, doc: str):
    def main(argv: list[str]) -> int:
        args = _common(f"bench {name}", doc).parse_args(argv)
        client = _need(args, f"bench {name}")
        if isinstance(client, int):
            return client

        def go() -> int:
            t0 = time.monotonic()
            result = getattr(client, name)(client.user)
            took_ms = (time.monotonic() - t0) * 1e3
            unread = ""
            try:
                state = client.state()
            except EngineError as err:
                if name != "estop":
                    raise
                # the e-stop was served (an engine full of clients serves only e-stops):
                # it is done even when the state cannot be read after it
                state, unread = None, str(err)
            out = {"command": name, "state": state, "reply_ms": round(took_ms, 2)}
            if name == "reset" and result:
                out["report"] = result
            if name == "estop":
                out["sent_monotonic_s"] = t0
                out["last_estop"] = None if unread else client.status().get("last_estop")
                if unread:
                    out["state_unread"] = unread
            if args.json:
                print(json.dumps(json_clean(out), allow_nan=False))
            elif unread:
                print(f"bench {name}: done (the engine took it); its state could not be read "
                      f"after it: {unread}")
            else:
                print(f"bench {name}: done, state {state}")
                for line in out.get("report") or []:
                    print(f"  {line}")
            return 0
        return _run(f"bench {name}", go)
    main.__doc__ = doc
    return main


main_enable = _simple("enable", "servo on and move to neutral (Disabled -> Parked)")
main_park = _simple("park", "move to neutral and hold")
main_stop = _simple("stop", "controlled stop: taper out to neutral (cancels a campaign)")
main_estop = _simple("estop", "software e-stop: zero speed on every leg, servos off, Fault")
main_reset = _simple("reset", "clear a latched fault (every drive alarm reset and re-read)")


# -- start ----------------------------------------------------------------------------------
def main_start(argv: list[str]) -> int:
    from .play import _motion_args, spec_from_args
    p = argparse.ArgumentParser(prog="bench start", description="start a motion or a campaign "
                                "on the running engine (returns once it is running)")
    _motion_args(p)
    p.add_argument("--motion", metavar="FILE", help="a motion CSV (sent as its content)")
    p.add_argument("--campaign", metavar="NAME|FILE", help="a campaign by name, or a campaign "
                   "file of yours (sent as its content)")
    p.add_argument("--runs-dir", help="the bench's runs directory (default: from the config)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    if args.motion:
        args.profile = args.motion
    client = _need(args, "bench start")
    if isinstance(client, int):
        return client

    def go() -> int:
        if args.campaign:
            result = submit_campaign(client, args.campaign)
        else:
            cfg = load_config(args.config)
            spec = spec_from_args(args, cfg)
            result = client.start(spec.model_dump(exclude_none=True), client.user)
        if args.json:
            print(json.dumps(json_clean(result), allow_nan=False))
        else:
            what = result.get("campaign") or (result.get("motion") or {}).get("description", "")
            print(f"bench start: {what} started" +
                  (f", recording run {result['run_id']}" if result.get("run_id") else ""))
        return 0
    return _run("bench start", go)


def submit_campaign(client: EngineClient, campaign: str) -> dict[str, Any]:
    """A campaign by name (installed in the engine's campaigns folder) or a file of the
    user's, read here and sent as its text."""
    path = Path(campaign)
    if path.suffix == ".toml" or path.exists():
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as err:
            raise CommandRefused(f"{path}: cannot read: {err.strerror}") from None
        return client.start_campaign(path.stem, client.user, text=text)
    return client.start_campaign(campaign, client.user)


# -- watch ----------------------------------------------------------------------------------
def main_watch(argv: list[str]) -> int:
    p = _common("bench watch", "a live terminal view of the running engine")
    p.add_argument("--rate-hz", type=float, default=4.0, help="screen refreshes per second")
    p.add_argument("--frames", type=int, default=0, help=argparse.SUPPRESS)  # tests: stop after N
    args = p.parse_args(argv)
    client = _need(args, "bench watch")
    if isinstance(client, int):
        return client
    from rich.console import Console
    from rich.live import Live

    def go() -> int:
        console = Console()
        shown = 0
        last = 0.0
        with Live(console=console, refresh_per_second=max(1.0, args.rate_hz),
                  transient=False) as live:
            for frame in client.frames(rate_hz=max(1.0, args.rate_hz)):
                now = time.monotonic()
                if now - last < 1.0 / args.rate_hz:
                    continue
                last = now
                live.update(watch_table(frame))
                shown += 1
                if args.frames and shown >= args.frames:
                    break
        return 0
    try:
        return _run("bench watch", go)
    except KeyboardInterrupt:
        return 0


def watch_table(frame: dict[str, Any]):
    from rich.table import Table
    t = Table(title=f"seabench: {frame.get('state')}  t {frame.get('t_s', 0):.1f} s  "
                    f"cycle {frame.get('cycle')}" + (f"  FAULT {frame['fault']}"
                                                     if frame.get("fault") else ""))
    t.add_column("leg")
    for col in ("position_mm", "target_mm", "following_error_mm", "speed_mm_s"):
        t.add_column(col, justify="right")
    legs = frame.get("legs") or {}
    n = len(legs.get("position_mm") or [])
    for i in range(n):
        t.add_row(f"leg{i + 1}", *(_num((legs.get(k) or [None] * n)[i])
                                   for k in ("position_mm", "target_mm", "following_error_mm",
                                             "speed_mm_s")))
    pose = frame.get("pose_meas")
    if pose:
        t.caption = f"pose (measured): {pose}   lifting end {frame.get('lifting_end_mm')} mm"
    return t


def _num(v: Any) -> str:
    return "-" if not isinstance(v, (int, float)) else f"{v:.2f}"


# -- bench play / bench run on a running engine -----------------------------------------------


def wait_for_run(client: EngineClient, run_id: str, timeout_s: float) -> dict[str, Any]:
    """Wait until the engine has closed run ``run_id``'s record; its metrics (``metrics.json``,
    absent for a run that did not complete) with ``run_id``, ``state`` and ``outcome``."""
    from seabench.bench.store.run_record import METRICS_FILE
    from seabench.bench.store.runread import MANIFEST_FILE
    status = client.wait_run_closed(run_id, timeout_s)
    run_dir = Path(client.runs_dir) / run_id
    manifest = _json_file(run_dir / MANIFEST_FILE)
    metrics = _json_file(run_dir / METRICS_FILE)
    metrics.pop("motion_t0_s", None)
    return {**metrics, "run_id": run_id, "state": status.get("state"),
            "outcome": manifest.get("outcome"), "engine_pid": client.info.pid}


def _json_file(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}


def play_on_engine(client: EngineClient, spec: dict, duration_s: float) -> dict[str, Any]:
    """``bench play`` while an engine serves the bench: enable and park it if it is disabled,
    start the motion, wait for its run and return its metrics. Ctrl-C stops the motion."""
    state = client.state()
    if state == "disabled":
        client.enable(client.user)
        client.wait_state("parked", 60.0)
    started = client.start(spec, client.user)
    run_id = started["run_id"]
    print(f"bench play: submitted to {client.info.describe()}: recording run {run_id}",
          file=sys.stderr)
    try:
        return wait_for_run(client, run_id, duration_s + FINISH_MARGIN_S)
    except KeyboardInterrupt:
        client.stop(client.user)
        print("bench play: interrupted: the motion was stopped (tapered out)", file=sys.stderr)
        raise


def run_on_engine(client: EngineClient, campaign: str, poll_s: float = 1.0) -> dict[str, Any]:
    """``bench run CAMPAIGN`` while an engine serves the bench: submit it (a file as its
    text), follow its progress on stderr until it ends; the campaign's result."""
    submit_campaign(client, campaign)
    print(f"bench run: submitted to {client.info.describe()}", file=sys.stderr)
    shown = 0
    try:
        while True:
            c = client.status().get("campaign") or {}
            progress, count = c.get("progress") or [], int(c.get("progress_count") or 0)
            for line in progress[len(progress) - min(len(progress), count - shown):]:
                print(f"bench run: {line}", file=sys.stderr)
            shown = max(shown, count)
            if c and not c.get("running"):
                return c.get("result") or {"steps": [], "error": "campaign ended without a result"}
            time.sleep(poll_s)
    except KeyboardInterrupt:
        client.stop(client.user)
        print("bench run: interrupted: the campaign was cancelled and the motion stopped",
              file=sys.stderr)
        raise
