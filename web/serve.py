"""``bench serve``: the dashboard on uvicorn, over a bench service.

    bench serve --sim                      http://127.0.0.1:8000/ on the simulated bench
    bench serve --config bench.toml --host 0.0.0.0 --port 8080 --token-file ~/.seabench-token
    bench serve --hash-token < token.txt   the sha256 to put in [[security.operators]]

Operators: ``[[security.operators]]`` / ``security.token_file`` in the config (hashes only);
else ``--token-file FILE`` (mode 0600/0400) or ``--token T`` for one operator named
``cfg.operator``; else one random token, printed once. ``--token`` works but warns: a command
line is readable by every local user (/proc/PID/cmdline). ``$SEABENCH_TOKEN`` is no longer
read (a process's environment is readable in /proc/PID/environ and inherited by children);
when set, a warning says so. Binds the loopback interface unless ``--host`` says otherwise,
and warns when it does.
"""
from __future__ import annotations

import argparse
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
from pathlib import Path

import uvicorn

from seabench.bench.config import BenchConfig, load_config, parse_origin
from seabench.bench.engine.client import EngineClient, wait_for_engine
from seabench.bench.engine.protocol import EngineError, EngineInfo, read_runtime_file
from seabench.drivers.errors import ConfigError

from .app import create_app
from .security import (Credentials, configured_operators, new_token, read_token,
                       token_sha256)
from .telemetry import MAX_TELEMETRY_CLIENTS

log = logging.getLogger(__name__)
LOOPBACK = {"127.0.0.1", "localhost", "::1"}
#: on Ctrl-C, requests still being served (a download to a client that stopped reading) get
#: this long before they are cancelled: one Ctrl-C stops the dashboard
GRACEFUL_SHUTDOWN_S = 5
#: an engine's start: the simulated bench connects in about 2 s; hardware may need its
#: connect timeouts (a silent drive is reported after them)
ENGINE_START_S = 90.0
ENGINE_STOP_S = 30.0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="bench serve", description="serve the browser dashboard")
    p.add_argument("--sim", action="store_true", help="run on the simulated bench")
    p.add_argument("--config", help="bench TOML (default: config/bench.sim.toml)")
    p.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8000, help="port (default 8000; 0: any free)")
    p.add_argument("--token-file", metavar="FILE",
                   help="a file (mode 0600 or 0400) holding the one operator's token")
    p.add_argument("--token", help="the one operator's token (visible to every local user in "
                                   "the process list: prefer --token-file)")
    p.add_argument("--hash-token", action="store_true",
                   help="print the sha256 of a token read from stdin (for the config) and exit")
    p.add_argument("--allow-host", action="append", default=[], metavar="NAME",
                   help="another Host header to accept (e.g. the PC's name); repeatable")
    p.add_argument("--public-origin", action="append", default=[], metavar="URL",
                   type=_origin, help=(
                       "the dashboard's address as browsers see it behind a reverse proxy, e.g. "
                       "https://bench.lab: a page from exactly it may send commands, and its "
                       "host is accepted; repeatable (and [security] public_origins)"))
    p.add_argument("--runs-dir", help="where runs are recorded (default: from the config)")
    p.add_argument("--campaigns-dir", help="campaigns offered by name (default: from the "
                                           "config); used when this command starts the engine")
    p.add_argument("--keep-engine", action="store_true",
                   help="leave the engine (and any motion) running when the dashboard stops")
    p.add_argument("--telemetry-hz", type=float, default=20.0, help="WebSocket frame rate cap")
    p.add_argument("--max-telemetry-clients", type=_at_least_one, default=MAX_TELEMETRY_CLIENTS,
                   metavar="N", help="telemetry WebSockets served at once (default "
                                     f"{MAX_TELEMETRY_CLIENTS}); one more is closed with 1013, "
                                     "try again later")
    p.add_argument("--lease-timeout", type=float, default=None,
                   help="seconds of inactivity after which the control lease lapses "
                        "(default: security.lease_timeout_s of the config, 60)")
    return p


def main_serve(argv: list[str]) -> int:
    """Run ``bench serve`` (blocks until interrupted); returns the exit status."""
    args = parser().parse_args(argv)
    if args.hash_token:
        return _hash_token()
    cfg = load_config(args.config)
    credentials, shown_token = _credentials(args, cfg)
    hosts = [args.host, *args.allow_host]
    if args.host not in LOOPBACK:
        hosts.append(socket.gethostname())
        print(f"WARNING: the dashboard is exposed beyond this PC on {args.host}: anyone who "
              "can reach it can watch the bench, and anyone with the token can move it. "
              "Use a trusted network only.", file=sys.stderr)
    runs_dir = args.runs_dir or cfg.recording.directory
    # a SIGTERM before uvicorn installs its handlers (or after it restores them) still runs
    # the clean-up below, so an engine this command started is not left behind
    signal.signal(signal.SIGTERM, _terminated)

    sock = socket.socket(socket.AF_INET6 if ":" in args.host else socket.AF_INET)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((args.host, args.port))  # a port in use stops before any drive is touched
    sock.listen(2048)
    port = sock.getsockname()[1]
    # the engine owns the bench: attach to the one serving it, or start one (connected
    # before the server starts: a bad arm.toml, a missing port or a silent drive stops here
    # with the CLI's one-line message, not inside uvicorn's startup)
    try:
        engine = EngineProcess.attach_or_start(cfg, sim=args.sim, runs_dir=runs_dir,
                                               campaigns_dir=args.campaigns_dir,
                                               telemetry_rate_hz=args.telemetry_hz)
    except BaseException:
        sock.close()
        raise
    service = EngineClient(engine.info, client="dashboard", user="dashboard")
    service.telemetry_rate_hz = args.telemetry_hz
    printer = EventPrinter(service)
    try:
        app = create_app(lambda: service, credentials=credentials, allowed_hosts=hosts,
                         lease_timeout_s=args.lease_timeout or cfg.security.lease_timeout_s,
                         limits=cfg.limits, max_telemetry_clients=args.max_telemetry_clients,
                         public_origins=[*cfg.security.public_origins, *args.public_origin])
        shown = "127.0.0.1" if args.host in ("0.0.0.0", "::") else args.host
        print(f"seabench dashboard: http://{shown}:{port}/  "
              f"({'simulated' if engine.info.simulated else 'hardware'} bench)")
        print(f"engine: {engine.describe()}")
        if shown_token:
            print(f"operator token for {cfg.operator} (shown once, only its hash is kept): "
                  f"{shown_token}")
        print(f"operators: {credentials.describe()}", flush=True)
        printer.start()
        config = uvicorn.Config(app, log_level="warning", ws_ping_interval=20, lifespan="on",
                                timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S)
        uvicorn.Server(config).run(sockets=[sock])
    finally:
        printer.stop()
        service.close()
        sock.close()
        if not args.keep_engine:
            engine.stop()  # only an engine this command started; servos off
    return 0


def _origin(text: str) -> str:
    """An argparse ``type``: a web origin, ``http(s)://HOST[:PORT]``."""
    try:
        parse_origin(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None
    return text


def _at_least_one(text: str) -> int:
    """An argparse ``type``: a whole number of at least 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value}: want at least 1")
    return value


def _terminated(signum: int, frame: object) -> None:
    raise SystemExit(128 + signum)


class EngineProcess:
    """The engine this dashboard works with: one that already serves the bench, or a
    ``bench engine`` child started in a session of its own (a crash or restart of this web
    process leaves it, and any motion, running), whose output goes to ``RUNS_DIR/engine.log``."""

    def __init__(self, info: EngineInfo, proc: subprocess.Popen | None):
        self.info, self.proc = info, proc

    def describe(self) -> str:
        how = "started by this dashboard, stops with it (--keep-engine keeps it)" \
            if self.proc is not None else "attached: it keeps running when this dashboard stops"
        return f"{self.info.describe()}; {how}"

    @classmethod
    def attach_or_start(cls, cfg: BenchConfig, *, sim: bool, runs_dir: str,
                        campaigns_dir: str | None, telemetry_rate_hz: float) -> "EngineProcess":
        info = read_runtime_file(runs_dir)
        if info is not None:
            if sim and not info.simulated:
                raise ConfigError(f"{info.describe()} drives the hardware bench: refusing to "
                                  "attach a --sim dashboard to it", field="bench serve")
            return cls(info, None)
        Path(runs_dir).mkdir(parents=True, exist_ok=True)
        log_path = rotated_log(Path(runs_dir) / "engine.log")
        cmd = [sys.executable, "-m", "seabench.bench.cli.main", "engine",
               "--runs-dir", str(runs_dir), "--telemetry-hz", f"{telemetry_rate_hz:g}"]
        cmd += ["--sim"] if sim else []
        cmd += ["--config", str(cfg.source)] if getattr(cfg, "source", "") else []
        cmd += ["--campaigns-dir", campaigns_dir] if campaigns_dir else []
        with open(log_path, "ab") as out:
            proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out,
                                    stderr=subprocess.STDOUT, start_new_session=True)
        try:
            info = wait_for_engine(runs_dir, ENGINE_START_S, alive=lambda: proc.poll() is None)
        except EngineError:
            if proc.poll() is None:
                proc.kill()
            raise ConfigError(_engine_failure(log_path), field="bench engine") from None
        except BaseException:  # interrupted while it starts: it must not be left behind
            proc.terminate()
            proc.wait(ENGINE_STOP_S)
            raise
        return cls(info, proc)

    def stop(self) -> None:
        if self.proc is None or self.proc.poll() is not None:
            return
        try:
            EngineClient(self.info, client="dashboard", user="dashboard").shutdown(force=True)
        except Exception:  # noqa: BLE001 - then by signal
            self.proc.terminate()
        try:
            self.proc.wait(ENGINE_STOP_S)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)


#: an engine's log (its stdout and stderr, appended across starts) is set aside at a start
#: once it has grown past this; one such earlier log is kept (``engine.log.1``)
ENGINE_LOG_MAX_BYTES = 10_000_000


def rotated_log(path: Path, max_bytes: int = ENGINE_LOG_MAX_BYTES) -> Path:
    """``path``, first moved to ``path.1`` (replacing it) when it holds more than
    ``max_bytes``: the engine writes its stdout and stderr there for as long as it runs, and
    starts append, so without this the log of a bench served for months had no bound."""
    try:
        if path.stat().st_size > max_bytes:
            path.replace(path.with_name(path.name + ".1"))
    except FileNotFoundError:
        pass
    return path


def _engine_failure(log_path: Path) -> str:
    """The engine's own one-line message (``bench: ...``) from its log, else its last line."""
    try:
        lines = log_path.read_text(encoding="utf-8", errors="replace").splitlines()[-40:]
    except OSError:
        lines = []
    said = [ln.removeprefix("bench: ") for ln in lines if ln.startswith("bench: ")]
    last = said[-1] if said else (lines[-1] if lines else "no output")
    return f"the engine did not start: {last} (log: {log_path})"


class EventPrinter:
    """The engine's events on this terminal as they happen (the engine writes them to
    ``RUNS_DIR/events.log`` too)."""

    def __init__(self, client: EngineClient, poll_s: float = 1.0):
        self.client, self.poll_s = client, poll_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._main, name="event-printer", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()

    def _main(self) -> None:
        since = None
        while not self._stop.is_set():
            try:
                events = self.client.events.list(since or 0, 500)
                if since is None:  # the history stays in the log; print what happens now
                    since = events[-1]["id"] if events else 0
                else:
                    for e in events:
                        since = max(since, e["id"])
                        who = f" ({e['who']})" if e.get("who") else ""
                        print(f"{e.get('utc', '')} {e['kind']}: {e['text']}{who}",
                              file=sys.stderr, flush=True)
            except Exception:  # noqa: BLE001 - the engine restarting: try again
                pass
            self._stop.wait(self.poll_s)


def _hash_token() -> int:
    """``--hash-token``: the sha256 of the token on stdin (one line, whitespace stripped)."""
    token = sys.stdin.readline().strip()
    if not token:
        print("bench serve --hash-token: no token on stdin", file=sys.stderr)
        return 2
    print(token_sha256(token))
    return 0


def _credentials(args: argparse.Namespace, cfg: BenchConfig) -> tuple[Credentials, str | None]:
    """The operators, and the token to print once when one was generated."""
    if os.environ.get("SEABENCH_TOKEN"):
        print("WARNING: $SEABENCH_TOKEN is no longer read (any process of this user can read "
              "it in /proc/PID/environ); use --token-file FILE (mode 0600).", file=sys.stderr)
    if args.token is not None:
        print("WARNING: a token on the command line is visible to every local user in the "
              "process list (/proc/PID/cmdline); use --token-file FILE (mode 0600).",
              file=sys.stderr)
    if args.token is not None and args.token_file:
        raise ConfigError("give --token or --token-file, not both", field="bench serve")
    configured = configured_operators(cfg.security, Path(cfg.source or ".").parent)
    if configured and (args.token is not None or args.token_file):
        raise ConfigError("operators are configured in [security]: --token/--token-file are "
                          "for a single operator without that configuration", file=cfg.source)
    if configured:
        return Credentials(configured), None
    if args.token is not None:
        if not args.token.strip():
            raise ConfigError("--token is empty", field="bench serve")
        return Credentials.single(cfg.operator, args.token.strip()), None
    if args.token_file:
        return Credentials.single(cfg.operator, read_token(args.token_file)), None
    token = new_token()
    return Credentials.single(cfg.operator, token), token
