"""``bench engine``: the one process that owns the bench, serving its clients on a Unix socket.

    bench engine [--sim] [--config FILE] [--runs-dir DIR] [--campaigns-dir DIR]
    bench engine stop [--config FILE] [--runs-dir DIR] [--force]

The engine opens a ``BenchService`` (the devices, the control loop in its own thread, the
safety machine, the recorder, the campaign runner) and answers the protocol of
``bench.engine.protocol`` in its main thread's event loop. Client work never runs on the bench
loop: every command is a blocking ``BenchService`` call made from a worker thread (the
service marshals it into the loop as one callback), telemetry is read from the service's
latest-value slot, and status is built from the runtime's state outside the loop (and shared
between callers for 0.25 s). The e-stop has a thread of its own, so it never waits behind a
pre-flight or a reset in progress, and a slot of its own beyond ``MAX_CLIENTS``: a connection
over the limit is still read, and served if its request is an e-stop (see ``_over_limit``).

``bench serve`` and ``make run`` start an engine for you when none serves the bench (in its
own session: a crash or restart of the web process leaves it and any running motion alone)
and stop it when they exit cleanly; ``bench engine stop`` stops one started by hand (refused
while the platform moves, unless ``--force``, which stops the motion first).
"""
from __future__ import annotations

import argparse
import asyncio
import concurrent.futures
import contextlib
import datetime as dt
import logging
import logging.handlers
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any, Callable

from seabench.bench.config import BenchConfig, load_config
from seabench.bench.loop.safety import CommandRefused, State

from .protocol import (MAX_CLIENTS, MAX_MESSAGE_BYTES, EngineError, EngineInfo, EngineLock,
                       decode, encode, error_payload, read_runtime_file, socket_path,
                       write_runtime_file)
from .service import BenchService
from .service_views import EventLog, RefusalCount

log = logging.getLogger(__name__)

#: commands only the holder of control may give: while a dashboard operator holds the lease,
#: the CLI and scripts get "control is held by NAME"; stop and e-stop are always allowed
CONTROL = {"enable", "disable", "park", "start", "start_campaign", "reset"}
MOVING = (State.RUNNING, State.TAPERING_OUT)
#: what the dashboard logs in the engine's event log: the control lease, refused requests
#: (its token and lease checks), and who pressed the e-stop from where
DASHBOARD_EVENTS = {"control", "refused", "estop"}
#: connections beyond MAX_CLIENTS read at once, each for at most OVER_LIMIT_READ_S, to serve an
#: e-stop among them (the e-stop is always allowed, even when idle or slow clients hold every
#: slot); the cap and the deadline keep a flood of them from costing more than a few sockets
OVER_LIMIT_MAX = 8
OVER_LIMIT_READ_S = 2.0


def _client_of(hello_args: dict) -> dict[str, str]:
    """Who a connection says it is in its ``hello`` (kind and user, bounded in length)."""
    return {"kind": str(hello_args.get("client", "cli"))[:20],
            "user": str(hello_args.get("user", ""))[:64]}


class Engine:
    """The protocol server around one open ``BenchService``."""

    def __init__(self, service: BenchService, *, socket: str | Path):
        self.service = service
        self.socket = str(socket)
        self.clients = 0
        self._control: dict[int, str] = {}  # connection id -> lease holder it reported
        self._next_conn = 0
        self.over_limit = 0          # connections beyond MAX_CLIENTS being read now
        self.refusals = RefusalCount()  # connections refused as busy, since the engine started
        self.over_limit_estops = 0   # e-stops served beyond MAX_CLIENTS
        self._pool = concurrent.futures.ThreadPoolExecutor(4, thread_name_prefix="engine-cmd")
        self._estop_pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="engine-estop")
        self._server: asyncio.AbstractServer | None = None
        self.quit = asyncio.Event()

    # -- serving ------------------------------------------------------------------------
    async def start(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.socket)
        old = os.umask(0o177)  # the socket is created 0600: the engine's user only
        try:
            self._server = await asyncio.start_unix_server(self._connection, path=self.socket,
                                                           limit=MAX_MESSAGE_BYTES)
        finally:
            os.umask(old)
        os.chmod(self.socket, 0o600)

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._server.wait_closed(), 2.0)
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.socket)
        self._pool.shutdown(wait=False, cancel_futures=True)
        self._estop_pool.shutdown(wait=False)

    def control_holder(self) -> str | None:
        """The dashboard operator holding the control lease, as the dashboard reported it."""
        return next(iter(self._control.values()), None) if self._control else None

    async def _connection(self, reader: asyncio.StreamReader,
                          writer: asyncio.StreamWriter) -> None:
        self._next_conn += 1
        conn, client = self._next_conn, {"kind": "cli", "user": ""}
        if self.clients >= MAX_CLIENTS:
            await self._over_limit(reader, writer, conn)
            return
        self.clients += 1
        try:
            while True:
                try:
                    line = await reader.readline()
                except (ValueError, asyncio.LimitOverrunError):
                    writer.write(encode({"id": None, "ok": False, "error": {
                        "type": "EngineError",
                        "message": f"message longer than {MAX_MESSAGE_BYTES} bytes"}}))
                    break
                if not line:
                    break
                try:
                    msg = decode(line)
                except EngineError as err:
                    writer.write(encode({"id": None, "ok": False, "error": error_payload(err)}))
                    await writer.drain()
                    continue
                cmd, args, mid = msg.get("cmd"), msg.get("args") or {}, msg.get("id")
                if cmd == "subscribe":
                    await self._stream(writer, float(args.get("rate_hz", 20.0)))
                    break
                if cmd == "hello":
                    client = _client_of(args)
                    reply = {"id": mid, "ok": True, "result": self.info()}
                else:
                    reply = await self._reply(mid, cmd, args, client, conn)
                writer.write(encode(reply))
                await writer.drain()
        except (ConnectionError, asyncio.IncompleteReadError):
            pass
        finally:
            self.clients -= 1
            if self._control.pop(conn, None) is not None:
                self.service.events.add("control", "dashboard disconnected from the engine: its "
                                        "control lease no longer binds the CLI", severity="warning")
            with contextlib.suppress(Exception):
                writer.close()

    async def _over_limit(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                          conn: int) -> None:
        """A connection while MAX_CLIENTS are open: the e-stop is always allowed, so read its
        first request (after an optional ``hello``, which the clients send first) within
        OVER_LIMIT_READ_S, serve it if it is ``estop`` and close; anything else (another
        command, nothing in time, more than OVER_LIMIT_MAX such connections at once) gets the
        busy error and is closed. Never counted in ``clients``: it holds no slot."""
        client = {"kind": "cli", "user": ""}
        try:
            if self.over_limit >= OVER_LIMIT_MAX:
                self._refuse(writer, f"and {OVER_LIMIT_MAX} more being read")
                return
            self.over_limit += 1
            try:
                deadline = asyncio.get_running_loop().time() + OVER_LIMIT_READ_S
                for first in (True, False):
                    left_s = deadline - asyncio.get_running_loop().time()
                    try:
                        line = await asyncio.wait_for(reader.readline(), max(left_s, 0.0))
                    except asyncio.TimeoutError:
                        self._refuse(writer, f"no e-stop within {OVER_LIMIT_READ_S:g} s")
                        return
                    except (ValueError, asyncio.LimitOverrunError):
                        self._refuse(writer, "request too long")
                        return
                    if not line:
                        return
                    try:
                        msg = decode(line)
                    except EngineError:
                        self._refuse(writer, "not a protocol message")
                        return
                    cmd, args, mid = msg.get("cmd"), msg.get("args") or {}, msg.get("id")
                    if cmd == "hello" and first:
                        client = _client_of(args)
                        writer.write(encode({"id": mid, "ok": True, "result": self.info()}))
                        await writer.drain()
                        continue
                    if cmd != "estop":
                        self._refuse(writer, f"{cmd!r} is not an e-stop")
                        return
                    self.over_limit_estops += 1
                    log.warning("engine: e-stop from %s beyond the %d-client limit, served",
                                client["kind"], MAX_CLIENTS)
                    writer.write(encode(await self._reply(mid, cmd, args, client, conn)))
                    await writer.drain()
                    return
                self._refuse(writer, "a second hello")
            finally:
                self.over_limit -= 1
        except (ConnectionError, asyncio.IncompleteReadError):
            pass
        finally:
            with contextlib.suppress(Exception):
                writer.close()

    def _refuse(self, writer: asyncio.StreamWriter, why: str) -> None:
        """The busy error (id null: the client closes after it), counted and logged."""
        writer.write(encode({"id": None, "ok": False, "error": {
            "type": "EngineError",
            "message": f"engine busy: {self.clients} clients connected (at most {MAX_CLIENTS}; "
                       f"beyond that only an e-stop is served)"}}))
        since = self.refusals.add()
        if since is not None:
            log.warning("engine busy: refused a connection (%s); %d refused since the last such "
                        "line, %d since start; %d clients connected, at most %d", why,
                        since, self.refusals.count, self.clients, MAX_CLIENTS)

    async def _reply(self, mid: Any, cmd: Any, args: dict, client: dict, conn: int) -> dict:
        try:
            fn = self._command(cmd, args, client, conn)
            pool = self._estop_pool if cmd == "estop" else self._pool
            result = await asyncio.get_running_loop().run_in_executor(pool, fn)
            return {"id": mid, "ok": True, "result": result}
        except Exception as err:  # noqa: BLE001 - every error goes back to the client
            if not isinstance(err, (CommandRefused, ValueError, KeyError, EngineError)):
                log.exception("engine command %s failed", cmd)
            return {"id": mid, "ok": False, "error": error_payload(err)}

    def _command(self, cmd: Any, args: dict, client: dict, conn: int) -> Callable[[], Any]:
        """The blocking call answering ``cmd`` (checked here, run in a worker thread)."""
        s = self.service
        who = str(args.get("who") or client["user"] or client["kind"])[:64]
        holder = self.control_holder()
        if cmd in CONTROL and client["kind"] != "dashboard" and holder:
            raise CommandRefused(f"{cmd} refused: control is held by {holder} on the dashboard "
                                 "(stop and e-stop are always allowed)")
        simple: dict[str, Callable[[str], Any]] = {
            "enable": s.enable, "disable": s.disable, "park": s.park, "stop": s.stop,
            "estop": s.estop, "reset": s.reset}
        if cmd in simple:
            def call() -> dict:
                report = simple[cmd](who)
                return {"state": s.state(), **({"report": report} if cmd == "reset" else {})}
            return call
        if cmd == "status":
            return lambda: {**s.status(), "engine": self.info()}
        if cmd == "state":
            return s.state
        if cmd == "start":
            return lambda: s.start(_spec(args), who)
        if cmd == "preflight":
            return lambda: s.preflight(_spec(args))
        if cmd == "start_campaign":
            name, text = args.get("name"), args.get("text")
            return lambda: s.start_campaign(str(name or ""), who,
                                            text=None if text is None else str(text))
        if cmd == "campaigns":
            return s.campaigns
        if cmd == "events":
            since, limit = int(args.get("since_id", 0)), max(1, min(int(args.get("limit", 500)), 2000))
            severity = args.get("severity")
            severity = None if severity is None else str(severity)
            return lambda: s.events.list(since, limit, severity=severity)
        if cmd == "unacknowledged":
            return s.events.unacknowledged
        if cmd == "acknowledge":
            return lambda: s.acknowledge(int(args["event_id"]), who)
        if cmd == "event":  # the dashboard's own events (control lease taken, released, lapsed)
            if client["kind"] != "dashboard":
                raise CommandRefused("only the dashboard adds events")
            kind = str(args.get("kind", "control"))
            if kind not in DASHBOARD_EVENTS:
                raise ValueError(f"event kind {kind!r}: the dashboard adds "
                                 f"{', '.join(sorted(DASHBOARD_EVENTS))}")
            return lambda: s.events.add(kind, str(args.get("text", ""))[:500], who=who,
                                        severity=str(args.get("severity", "info")))
        if cmd == "set_control":
            if client["kind"] != "dashboard":
                raise CommandRefused("only the dashboard reports the control lease")
            value = args.get("holder")
            if value:
                self._control[conn] = str(value)[:64]
            else:
                self._control.pop(conn, None)
            return lambda: {"holder": self.control_holder()}
        if cmd == "shutdown":
            return lambda: self._shutdown(bool(args.get("force")), who)
        if cmd == "ping":
            return lambda: {"pong": time.monotonic()}
        raise ValueError(f"unknown engine command {cmd!r}")

    def _shutdown(self, force: bool, who: str) -> dict:
        state = self.service.state()
        if State(state) in MOVING:
            if not force:
                raise CommandRefused(f"shutdown refused: the platform is moving ({state}); "
                                     "stop it first, or --force to stop it and shut down")
            self.service.stop(who)
        self.service.events.add("service", f"engine shutdown by {who}")
        # after this reply has gone out
        self._loop.call_soon_threadsafe(self._loop.call_later, 0.2, self.quit.set)
        return {"state": state, "shutdown": True}

    def info(self) -> dict[str, Any]:
        s = self.service
        return {"pid": os.getpid(), "socket": self.socket, "clients": self.clients,
                "max_clients": MAX_CLIENTS, "refused": self.refusals.count,
                "over_limit_estops": self.over_limit_estops,
                "control_holder": self.control_holder(), "runs_dir": str(s.runs_dir),
                "campaigns_dir": str(s.campaigns_dir), "simulated": bool(s.sim or s.cfg.simulated),
                "rate_hz": s.cfg.loop.rate_hz, "telemetry_rate_hz": s.telemetry_rate_hz,
                "config": str(getattr(s.cfg, "source", ""))}

    async def _stream(self, writer: asyncio.StreamWriter, rate_hz: float) -> None:
        """Telemetry frames to one subscriber until it goes away; a slow reader skips frames
        (nothing queues beyond one frame in the socket's buffer)."""
        slot, last = self.service.telemetry, 0
        poll_s = 1.0 / max(1.0, min(rate_hz, 50.0)) / 2
        writer.write(encode({"id": None, "ok": True, "result": {"subscribed": True}}))
        while not self.quit.is_set():
            seq, frame = slot.get()
            if seq != last and frame is not None:
                last = seq
                if writer.transport.get_write_buffer_size() < 256 * 1024:
                    writer.write(encode({"telemetry": frame, "seq": seq}))
            if writer.is_closing():
                return
            try:
                await asyncio.wait_for(writer.drain(), 5.0)
            except (ConnectionError, asyncio.TimeoutError):
                return
            await asyncio.sleep(poll_s)

    async def run(self) -> None:
        self._loop = asyncio.get_running_loop()
        await self.start()
        try:
            await self.quit.wait()
        finally:
            await self.close()


def _spec(args: dict) -> dict:
    spec = args.get("spec")
    if not isinstance(spec, dict):
        raise ValueError("start/preflight: args.spec must be a motion spec object")
    return spec


# -- the command ------------------------------------------------------------------------
def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="bench engine", description=__doc__.split("\n\n")[0])
    p.add_argument("action", nargs="?", choices=["run", "stop"], default="run",
                   help="run (default): serve the bench in the foreground; stop: ask the "
                        "running engine to shut down")
    p.add_argument("--sim", action="store_true", help="run on the simulated bench")
    p.add_argument("--config", help="bench TOML (default: the bench folder's, else "
                                    "config/bench.sim.toml)")
    p.add_argument("--runs-dir", help="where runs are recorded (default: from the config)")
    p.add_argument("--campaigns-dir", help="campaigns offered by name (default: from the config)")
    p.add_argument("--telemetry-hz", type=float, default=20.0, help="telemetry frame rate cap")
    p.add_argument("--force", action="store_true", help="stop: stop a moving platform first")
    p.add_argument("--ready-fd", type=int, default=None, help=argparse.SUPPRESS)
    return p


def main_engine(argv: list[str]) -> int:
    args = parser().parse_args(argv)
    cfg = load_config(args.config)
    runs_dir = args.runs_dir or cfg.recording.directory
    if args.action == "stop":
        from .client import require_engine
        client = require_engine(runs_dir)
        client.shutdown(force=args.force)
        print(f"engine pid {client.info.pid} shutting down")
        return 0
    return serve_engine(cfg, sim=args.sim, runs_dir=runs_dir, campaigns_dir=args.campaigns_dir,
                        telemetry_rate_hz=args.telemetry_hz)


def serve_engine(cfg: BenchConfig, *, sim: bool, runs_dir: str, campaigns_dir: str | None = None,
                 telemetry_rate_hz: float = 20.0) -> int:
    """Run an engine in this process until SIGINT/SIGTERM or a ``shutdown`` command."""
    lock = EngineLock(runs_dir, "bench engine")
    lock.acquire()  # a second engine (or an in-process bench) on this bench stops here
    try:
        _log_events(runs_dir)
        config_text = Path(cfg.source).read_text(encoding="utf-8") if getattr(cfg, "source", "") \
            and Path(cfg.source).is_file() else ""
        service = BenchService(cfg, sim=sim, runs_dir=runs_dir, config_text=config_text,
                               telemetry_rate_hz=telemetry_rate_hz,
                               campaigns_dir=campaigns_dir).open()
        try:
            return asyncio.run(_serve(service, runs_dir))
        finally:
            service.close()
            with contextlib.suppress(FileNotFoundError):
                os.unlink(Path(runs_dir) / "engine.json")
    finally:
        lock.release()


async def _serve(service: BenchService, runs_dir: str) -> int:
    engine = Engine(service, socket=socket_path(runs_dir))
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, engine.quit.set)
    engine._loop = loop
    await engine.start()
    info = EngineInfo(pid=os.getpid(), socket=engine.socket, runs_dir=str(Path(runs_dir).resolve()),
                      campaigns_dir=str(Path(service.campaigns_dir).resolve()),
                      config=str(getattr(service.cfg, "source", "")),
                      simulated=bool(service.sim or service.cfg.simulated),
                      started_utc=dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
                      rate_hz=service.cfg.loop.rate_hz)
    write_runtime_file(runs_dir, info)
    print(f"seabench engine: {info.describe()}", flush=True)
    try:
        await engine.quit.wait()
    finally:
        await engine.close()
    print("seabench engine: stopped", flush=True)
    return 0


def _log_events(runs_dir: str) -> None:
    """Every event (commands accepted and refused with who and why, e-stops, faults, state
    changes) to stderr and to ``RUNS_DIR/events.log``, which outlives the process (rotated at
    10 MB, five kept)."""
    events = logging.getLogger(EventLog.__module__)
    events.setLevel(logging.INFO)
    if any(getattr(h, "_seabench_events", False) for h in events.handlers):
        return
    form = logging.Formatter("%(asctime)s %(message)s")
    Path(runs_dir).mkdir(parents=True, exist_ok=True)
    for handler in (logging.StreamHandler(sys.stderr),
                    logging.handlers.RotatingFileHandler(Path(runs_dir) / "events.log",
                                                         maxBytes=10_000_000, backupCount=5,
                                                         encoding="utf-8")):
        handler.setFormatter(form)
        handler._seabench_events = True  # type: ignore[attr-defined]
        events.addHandler(handler)
    events.propagate = False  # not twice on the terminal


__all__ = ["Engine", "main_engine", "serve_engine", "read_runtime_file"]
