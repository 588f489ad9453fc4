"""Clients of a running engine: the commands, status and telemetry of ``bench engine``.

    client = find_engine("runs")          # None when no engine serves that bench
    client.status()["state"]
    client.estop("alice")
    for frame in client.frames():         # telemetry until the engine goes away
        ...

``EngineClient`` offers the command methods of ``BenchService`` with the same arguments,
return values and exceptions (``CommandRefused``, ``PreflightError``, ``ConfigError``), so the
dashboard drives either one alike, plus what a web process needs of it (``events``,
``telemetry`` as a latest-value slot fed by a background subscription, ``open``/``close``).
Calls are thread-safe: each takes an idle connection from a bounded pool (``POOL_SIZE``; a
caller beyond it waits for one, within its call timeout), so one client can never fill the
engine's ``MAX_CLIENTS``; the e-stop has a connection of its own, outside the pool, so it never
waits behind another call's pre-flight or a pool that is all in use.
"""
from __future__ import annotations

import contextlib
import getpass
import itertools
import json
import socket
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterator

from seabench.bench.loop.safety import CommandRefused
from seabench.bench.store.runread import MANIFEST_FILE

from .protocol import (MAX_CLIENTS, MAX_MESSAGE_BYTES, EngineError, EngineInfo, decode, encode,
                       raise_error, read_runtime_file)
from .service_views import LatestValue

#: a command's reply (a start's pre-flight takes up to a few seconds, a reset waits for drives)
CALL_TIMEOUT_S = 30.0
#: how long past a motion's planned length a submitted play may take to be closed (taper out,
#: metrics, closing the recording): what the clients waiting for a run allow
FINISH_MARGIN_S = 120.0
#: connections one client keeps to the engine for its calls, in use or idle. Why a bound: the
#: dashboard calls from a thread per HTTP request, and a connection per concurrent call kept
#: idle forever once filled the engine's MAX_CLIENTS (32), which then refused the CLI's e-stop.
#: Eight serve the dashboard's concurrency (the engine runs four commands at once anyway) and
#: leave most of the engine's slots to the CLI, scripts and a second dashboard; a client holds
#: at most POOL_SIZE + 3 (the telemetry stream, the control lease's, the e-stop's).
POOL_SIZE = 8
assert POOL_SIZE <= MAX_CLIENTS // 4, "one client must leave most engine slots to the others"


def local_user() -> str:
    try:
        return getpass.getuser()
    except Exception:  # noqa: BLE001 - no passwd entry in a container
        return "user"


class _Connection:
    def __init__(self, path: str, timeout_s: float):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(timeout_s)
        try:
            self.sock.connect(path)
        except OSError:
            self.sock.close()
            raise
        self.file = self.sock.makefile("rb")
        self.ids = itertools.count(1)

    def request(self, cmd: str, args: dict, timeout_s: float) -> dict[str, Any]:
        """One request and its reply line; raises OSError/EngineError when the connection is
        no longer usable (then close it: a reply may still be on its way)."""
        mid = next(self.ids)
        self.sock.settimeout(timeout_s)
        self.sock.sendall(encode({"id": mid, "cmd": cmd, "args": args}))
        reply = self.read()
        if reply.get("id") not in (mid, None):
            raise EngineError(f"reply {reply.get('id')} to request {mid}")
        return reply

    def call(self, cmd: str, args: dict, timeout_s: float) -> Any:
        return _result(self.request(cmd, args, timeout_s))

    def read(self) -> dict[str, Any]:
        line = self.file.readline(MAX_MESSAGE_BYTES + 1)
        if not line:
            raise EngineError("the engine closed the connection")
        return decode(line)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.file.close()
            self.sock.close()


def _result(reply: dict[str, Any]) -> Any:
    if not reply.get("ok"):
        raise_error(reply.get("error") or {})
    return reply.get("result")


def _reusable(reply: dict[str, Any]) -> bool:
    """A reply to our request (its id) leaves the connection usable; one without an id is the
    engine refusing the connection or the line (busy, too long), and it closes after it."""
    return reply.get("id") is not None


class RemoteEvents:
    """The engine's event log, as ``BenchService.events`` offers it."""

    def __init__(self, client: "EngineClient"):
        self._client = client

    def add(self, kind: str, text: str, *, who: str = "", severity: str = "info", **_: Any) -> None:
        self._client.call("event", kind=kind, text=text, who=who, severity=severity)

    def list(self, since_id: int = 0, limit: int = 500,
             severity: str | None = None) -> list[dict[str, Any]]:
        return self._client.call("events", since_id=since_id, limit=limit, severity=severity)

    def unacknowledged(self) -> int:
        return self._client.call("unacknowledged")


class EngineClient:
    """A running engine, by its runtime file."""

    def __init__(self, info: EngineInfo, *, client: str = "cli", user: str | None = None,
                 timeout_s: float = CALL_TIMEOUT_S):
        self.info = info
        self.kind = client
        self.user = user if user is not None else local_user()
        self.timeout_s = timeout_s
        self.runs_dir = info.runs_dir
        self.campaigns_dir = info.campaigns_dir
        self.sim = info.simulated
        self.telemetry = LatestValue()
        self.telemetry_rate_hz = 20.0
        self.events = RemoteEvents(self)
        self._idle: list[_Connection] = []
        self._open = 0  # pool connections open (idle or in use, or being opened)
        self._lock = threading.Lock()
        self._freed = threading.Condition(self._lock)
        self._control_conn: _Connection | None = None
        self._control_lock = threading.Lock()  # its requests one at a time, apart from the pool
        self._estop_conn: _Connection | None = None
        self._estop_lock = threading.Lock()  # one e-stop in flight per client
        self._feed: threading.Thread | None = None
        self._closing = threading.Event()
        self.connected = threading.Event()

    # -- connections ----------------------------------------------------------------------
    def _connect(self) -> _Connection:
        try:
            conn = _Connection(self.info.socket, self.timeout_s)
        except OSError as err:
            raise EngineError(f"cannot reach the engine at {self.info.socket}: "
                              f"{err.strerror or err} (is `bench engine` running?)") from None
        try:
            conn.call("hello", {"client": self.kind, "user": self.user}, self.timeout_s)
        except BaseException:
            conn.close()  # refused (engine busy) or broken: never kept
            raise
        return conn

    def _take(self, cmd: str, timeout_s: float) -> _Connection:
        """An idle pool connection, else a new one while fewer than POOL_SIZE are open, else
        wait for one to come back (at most ``timeout_s``: then EngineError)."""
        deadline = time.monotonic() + timeout_s
        with self._freed:
            while not self._idle and self._open >= POOL_SIZE:
                left_s = deadline - time.monotonic()
                if left_s <= 0:
                    raise EngineError(
                        f"engine client busy: {cmd} waited {timeout_s:g} s for a connection, "
                        f"all {POOL_SIZE} of this client's connections are in use (at most "
                        f"{POOL_SIZE} per client, of the engine's {MAX_CLIENTS})")
                self._freed.wait(left_s)
            if self._idle:
                return self._idle.pop()
            self._open += 1
        try:
            return self._connect()
        except BaseException:
            self._give_back(None)
            raise

    def _give_back(self, conn: _Connection | None, usable: bool = False) -> None:
        """Return a connection to the pool, or close it (broken, refused, or the client
        closing); either way a waiting caller may go on."""
        with self._freed:
            if conn is not None and usable and not self._closing.is_set():
                self._idle.append(conn)
                conn = None
            else:
                self._open -= 1
            self._freed.notify()
        if conn is not None:
            conn.close()

    def call(self, cmd: str, timeout_s: float | None = None, **args: Any) -> Any:
        """One command; raises what the engine raised, or EngineError if it is gone or
        this client's connections stay busy for the whole timeout."""
        timeout_s = timeout_s or self.timeout_s
        t0 = time.monotonic()
        conn = self._take(cmd, timeout_s)
        # the wait for a connection counts against the call's timeout (small floor: a
        # connection just taken gets a chance to answer)
        reply_s = max(timeout_s - (time.monotonic() - t0), min(timeout_s, 1.0))
        try:
            reply = conn.request(cmd, args, reply_s)
        except (OSError, EngineError) as err:
            self._give_back(conn)
            if isinstance(err, EngineError):
                raise
            raise EngineError(f"engine connection lost during {cmd}: {err}") from None
        except BaseException:
            self._give_back(conn)  # interrupted mid-request: its reply may still come
            raise
        self._give_back(conn, usable=_reusable(reply))  # a refused command leaves it usable
        return _result(reply)

    # -- what a BenchService offers -------------------------------------------------------
    def open(self, timeout_s: float = 10.0) -> "EngineClient":
        """Check the engine answers, and start the telemetry feed into ``telemetry``."""
        info = self.call("ping")
        del info
        if self._feed is None:
            self._closing.clear()
            self._feed = threading.Thread(target=self._feed_main, name="engine-telemetry",
                                          daemon=True)
            self._feed.start()
        self.connected.wait(timeout_s)
        return self

    def close(self) -> None:
        self._closing.set()
        with self._freed:
            idle, self._idle = self._idle, []
            self._open -= len(idle)
            self._freed.notify_all()
        for conn in idle:
            conn.close()
        with self._control_lock:
            control, self._control_conn = self._control_conn, None
        if control is not None:
            control.close()
        with self._estop_lock:
            estop, self._estop_conn = self._estop_conn, None
        if estop is not None:
            estop.close()

    def __enter__(self) -> "EngineClient":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def status(self) -> dict[str, Any]:
        return self.call("status")

    def state(self) -> str:
        return self.call("state")

    def enable(self, who: str = "") -> None:
        self.call("enable", who=who)

    def disable(self, who: str = "") -> None:
        self.call("disable", who=who)

    def park(self, who: str = "") -> None:
        self.call("park", who=who)

    def stop(self, who: str = "") -> None:
        self.call("stop", who=who)

    def estop(self, who: str = "") -> None:
        """On this client's e-stop connection, never the pool: a pool whose connections are
        all in use (slow pre-flights, a burst of requests) cannot delay or refuse it. The
        connection is opened on first use and kept; a broken one (the engine restarted, or
        served this e-stop beyond its client limit and closed) is replaced and the e-stop
        sent again, which is harmless (a second e-stop only latches the fault again)."""
        if not self._estop_lock.acquire(timeout=self.timeout_s):
            raise EngineError(f"e-stop: another e-stop of this client is still unanswered "
                              f"after {self.timeout_s:g} s")
        try:
            for attempt in range(2):
                conn, fresh = self._estop_conn, self._estop_conn is None
                if conn is None:
                    conn = self._estop_conn = self._connect()
                try:
                    reply = conn.request("estop", {"who": who}, self.timeout_s)
                except (OSError, EngineError) as err:
                    conn.close()
                    self._estop_conn = None
                    if fresh or attempt:
                        raise EngineError(f"engine connection lost during estop: {err}") \
                            from None
                    continue  # a kept connection gone stale: once more on a new one
                if not _reusable(reply):
                    conn.close()
                    self._estop_conn = None
                _result(reply)
                return
        finally:
            self._estop_lock.release()

    def reset(self, who: str = "") -> list[str]:
        """The report: a line per drive alarm, cleared or persisting."""
        return list(self.call("reset", who=who).get("report") or [])

    def start(self, spec: dict, who: str = "") -> dict[str, Any]:
        return self.call("start", spec=_plain_spec(spec), who=who)

    def preflight(self, spec: dict) -> dict[str, Any]:
        return self.call("preflight", spec=_plain_spec(spec))

    def start_campaign(self, name: str, who: str = "", text: str | None = None) -> dict[str, Any]:
        return self.call("start_campaign", name=name, who=who, text=text)

    def campaigns(self) -> list[str]:
        return self.call("campaigns")

    def acknowledge(self, event_id: int, who: str) -> dict[str, Any]:
        return self.call("acknowledge", event_id=event_id, who=who)

    def set_control(self, holder: str | None) -> None:
        """(the dashboard) who holds the control lease now; None when nobody does."""
        self._control_conn_call("set_control", holder=holder)

    def shutdown(self, force: bool = False) -> dict:
        return self.call("shutdown", force=force)

    def _control_conn_call(self, cmd: str, **args: Any) -> Any:
        """On the one connection the engine ties the lease to (it drops with the dashboard)."""
        with self._control_lock:
            if self._control_conn is None:
                self._control_conn = self._connect()
            conn = self._control_conn
            try:
                reply = conn.request(cmd, args, self.timeout_s)
            except (OSError, EngineError):
                conn.close()
                self._control_conn = None
                raise
            if not _reusable(reply):
                conn.close()
                self._control_conn = None
        return _result(reply)

    # -- waiting for the bench ------------------------------------------------------------
    def wait_state(self, want: str, timeout_s: float, poll_s: float = 0.1,
                   cancelled: Callable[[], bool] = lambda: False) -> None:
        """Poll until the state is ``want``; CommandRefused on a fault, the timeout or
        ``cancelled()``."""
        deadline = time.monotonic() + timeout_s
        while (state := self.state()) != want:
            if state == "fault" or time.monotonic() > deadline or cancelled():
                raise CommandRefused(f"the bench is {state}, not {want}")
            time.sleep(poll_s)

    def wait_run_closed(self, run_id: str, timeout_s: float, poll_s: float = 0.25,
                        cancelled: Callable[[], bool] = lambda: False) -> dict[str, Any]:
        """Poll until the engine has closed run ``run_id``'s record: the status no longer
        records it, the platform stands, and its manifest has left ``running`` (the record
        closes in the engine's worker after the status lets go of the run; metrics.json is
        written before the outcome). Returns the last status; CommandRefused on the timeout
        or ``cancelled()``."""
        deadline = time.monotonic() + timeout_s
        manifest = Path(self.runs_dir) / run_id / MANIFEST_FILE
        while True:
            status = self.status()
            if (status.get("run_id") != run_id
                    and status.get("state") not in ("running", "tapering_out")
                    and _outcome(manifest) != "running"):
                return status
            if time.monotonic() > deadline or cancelled():
                raise CommandRefused(f"run {run_id} not finished after {timeout_s:.0f} s "
                                     f"(state {status.get('state')})")
            time.sleep(poll_s)

    # -- telemetry ------------------------------------------------------------------------
    def frames(self, rate_hz: float = 20.0) -> Iterator[dict[str, Any]]:
        """Telemetry frames until the engine closes the stream (raises EngineError then)."""
        conn = self._connect()
        try:
            conn.sock.settimeout(10.0)
            conn.sock.sendall(encode({"id": 0, "cmd": "subscribe", "args": {"rate_hz": rate_hz}}))
            conn.read()  # {"subscribed": true}
            while not self._closing.is_set():
                try:
                    msg = conn.read()
                except (OSError, socket.timeout) as err:
                    raise EngineError(f"telemetry stream lost: {err}") from None
                if "telemetry" in msg:
                    yield {**msg["telemetry"], "seq": msg.get("seq")}
        finally:
            conn.close()

    def _feed_main(self) -> None:
        """Keep ``telemetry`` fed, reconnecting while the engine restarts."""
        while not self._closing.is_set():
            try:
                for frame in self.frames(self.telemetry_rate_hz):
                    self.telemetry.put(frame)
                    self.connected.set()
            except (EngineError, OSError):
                self.connected.clear()
                self._closing.wait(0.5)


def _outcome(manifest: Path) -> str:
    """A run's outcome from its manifest; ``running`` while it cannot be read."""
    try:
        return str(json.loads(manifest.read_text(encoding="utf-8")).get("outcome", "running"))
    except (OSError, ValueError):
        return "running"


def _plain_spec(spec: Any) -> dict:
    if hasattr(spec, "model_dump"):
        return spec.model_dump(exclude_none=True)
    return dict(spec)


def find_engine(runs_dir: str | Path, *, client: str = "cli",
                user: str | None = None) -> EngineClient | None:
    """The client of the engine serving ``runs_dir``, or None when none runs there."""
    info = read_runtime_file(runs_dir)
    return None if info is None else EngineClient(info, client=client, user=user)


def require_engine(runs_dir: str | Path, **kw: Any) -> EngineClient:
    client = find_engine(runs_dir, **kw)
    if client is None:
        raise CommandRefused(f"no engine serves the bench of {Path(runs_dir).resolve()} "
                             "(start one with `bench engine --sim` or `bench serve --sim`)")
    return client


def wait_for_engine(runs_dir: str | Path, timeout_s: float, alive: Any = None) -> EngineInfo:
    """Poll until an engine has written its runtime file for ``runs_dir``; ``alive()`` False
    (its process ended) or the timeout raise EngineError."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        info = read_runtime_file(runs_dir)
        if info is not None:
            return info
        if alive is not None and not alive():
            raise EngineError("the engine exited before it was ready")
        time.sleep(0.05)
    raise EngineError(f"no engine ready for {runs_dir} after {timeout_s:.0f} s")


__all__ = ["EngineClient", "EngineError", "find_engine", "require_engine", "wait_for_engine"]
