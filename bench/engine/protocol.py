"""The engine's wire protocol and where a running engine is found.

One engine process owns a bench (its devices, loop, safety machine, recorder and campaign
runner); clients (the dashboard's web process, ``bench status|estop|...``, the Python API)
talk to it over a **Unix domain socket**, newline-delimited JSON, one request and one reply
at a time per connection:

    -> {"id": 7, "cmd": "start", "args": {"spec": {"preset": "moderate"}, "who": "alice"}}
    <- {"id": 7, "ok": true, "result": {"run_id": "...", ...}}
    <- {"id": 8, "ok": false, "error": {"type": "CommandRefused", "message": "..."}}

``{"cmd": "subscribe"}`` turns a connection into a telemetry stream: the engine then sends
``{"telemetry": FRAME, "seq": N}`` lines at the telemetry rate, newest only (a slow reader
skips frames, it never queues them), until the client closes.

A reply with ``"id": null`` answers no request: the engine could not read the line, or it
refuses the connection (``engine busy``: ``MAX_CLIENTS`` are connected, and beyond them only an
``estop`` is served, then closed); clients close a connection that got one.

Why a Unix socket, not loopback TCP with the operator token: its file permissions (0600 in a
0700 folder) admit exactly the local user who runs the engine, which is the trust the CLI
needs, with no token to hand to every shell and script; it is not reachable from the
network, from other users, or through a browser (no DNS-rebinding or cross-site request can
reach it); and it never collides with a port in use. The dashboard remains the door for
remote operators, with its tokens and lease.

The engine writes a **runtime file**, ``RUNS_DIR/engine.json`` (the bench folder's runs
directory: one engine per bench), holding its pid, socket path and what it serves, and holds
``RUNS_DIR/engine.lock`` (an exclusive ``flock``) for as long as it runs, so a second engine
on the same bench refuses to start and a runtime file left by a killed engine is recognised
as stale. The socket itself lives in ``$XDG_RUNTIME_DIR/seabench`` (else
``/tmp/seabench-UID``): a runs directory can be deeper than a socket path may be long (108
bytes).
"""
from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import math
import os
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from seabench.bench.loop.motionspec import MotionSpec  # the start command's motion (re-exported)
from seabench.bench.loop.safety import CommandRefused
from seabench.controllers.preflight import PreflightError
from seabench.drivers.errors import ConfigError

RUNTIME_FILE = "engine.json"
LOCK_FILE = "engine.lock"
#: one message (a request with a motion profile's or a campaign's content, or a reply)
MAX_MESSAGE_BYTES = 8 * 1024 * 1024
#: clients at once (a dashboard holds at most 11: its client's pool of 8, the telemetry stream,
#: the control lease's and the e-stop's; every CLI command one or two, briefly). Beyond it the
#: engine refuses every request but the e-stop, which is always allowed (bench/engine/server.py)
MAX_CLIENTS = 32


__all__ = ["CommandRefused", "ConfigError", "EngineError", "EngineInfo", "EngineLock",
           "MotionSpec", "PreflightError", "decode", "encode", "error_payload", "lock_holder",
           "raise_error", "read_runtime_file", "socket_path", "write_runtime_file"]


class EngineError(Exception):
    """No engine, a broken connection, or a reply that is not the protocol."""


@dataclass(frozen=True)
class EngineInfo:
    """What the runtime file says about a running engine."""
    pid: int
    socket: str
    runs_dir: str
    campaigns_dir: str
    config: str
    simulated: bool
    started_utc: str
    rate_hz: float

    def describe(self) -> str:
        kind = "simulated" if self.simulated else "hardware"
        return (f"engine pid {self.pid} ({kind} bench, {self.rate_hz:g} Hz loop, since "
                f"{self.started_utc}, socket {self.socket})")


def socket_dir() -> Path:
    """The engine sockets' folder (mode 0700): ``$XDG_RUNTIME_DIR/seabench`` or
    ``/tmp/seabench-UID``; refuses one that another user owns or others can enter."""
    base = os.environ.get("XDG_RUNTIME_DIR")
    path = Path(base) / "seabench" if base and Path(base).is_dir() else \
        Path(tempfile.gettempdir()) / f"seabench-{os.getuid()}"
    path.mkdir(mode=0o700, parents=True, exist_ok=True)
    st = path.lstat()
    if st.st_uid != os.getuid() or st.st_mode & 0o077:
        raise EngineError(f"{path}: the engine socket folder must belong to uid {os.getuid()} "
                          f"with mode 0700 (it is uid {st.st_uid}, mode "
                          f"{st.st_mode & 0o777:04o}): remove it or set XDG_RUNTIME_DIR")
    return path


def socket_path(runs_dir: str | Path) -> Path:
    """The socket of the engine serving ``runs_dir`` (one name per bench folder)."""
    key = hashlib.sha256(str(Path(runs_dir).resolve()).encode()).hexdigest()[:16]
    return socket_dir() / f"engine-{key}.sock"


class EngineLock:
    """``RUNS_DIR/engine.lock``, held exclusively by whatever owns the bench's devices now:
    the engine, or a ``bench play``/``run``/``live`` that opened its own bench because no
    engine was running. The kernel releases it when the process dies, however it dies; the
    file says who holds it (pid, command, since) for the refusal message."""

    def __init__(self, runs_dir: str | Path, holder: str = "bench engine"):
        self.path = Path(runs_dir) / LOCK_FILE
        self.holder = holder
        self._fd: int | None = None

    def acquire(self) -> "EngineLock":
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            os.close(fd)
            if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
                raise EngineError(f"{self.path.parent}: this bench is in use by "
                                  f"{lock_holder(self.path.parent)}") from None
            raise
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps({"pid": os.getpid(), "holder": self.holder,
                                 "since_utc": _now_utc()}).encode())
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> "EngineLock":
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


def lock_holder(runs_dir: str | Path) -> str:
    """Who holds the bench (from its lock file), for messages."""
    info = read_runtime_file(runs_dir)
    if info is not None:
        return info.describe()
    try:
        data = json.loads((Path(runs_dir) / LOCK_FILE).read_text(encoding="utf-8"))
        return f"`{data['holder']}` (pid {data['pid']}, since {data['since_utc']})"
    except (OSError, ValueError, KeyError):
        return "another process"


def _now_utc() -> str:
    import datetime as dt
    return dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")


def is_locked(runs_dir: str | Path) -> bool:
    """True while an engine holds ``RUNS_DIR/engine.lock``."""
    path = Path(runs_dir) / LOCK_FILE
    if not path.exists():
        return False
    fd = os.open(path, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return True
    finally:
        os.close(fd)
    return False


def write_runtime_file(runs_dir: str | Path, info: EngineInfo) -> Path:
    """``RUNS_DIR/engine.json`` (mode 0600), replaced atomically."""
    path = Path(runs_dir) / RUNTIME_FILE
    tmp = path.with_suffix(".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        json.dump(asdict(info), f, indent=2)
    os.replace(tmp, path)
    return path


def read_runtime_file(runs_dir: str | Path) -> EngineInfo | None:
    """The runtime file of ``runs_dir`` if an engine is running there (its lock held), else
    None (no file, or one left by an engine that died)."""
    path = Path(runs_dir) / RUNTIME_FILE
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        info = EngineInfo(**{k: data[k] for k in EngineInfo.__dataclass_fields__})
    except (OSError, ValueError, KeyError, TypeError):
        return None
    try:
        holder = json.loads((Path(runs_dir) / LOCK_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    # the lock is held by this engine, not by a bench play that came after a killed engine
    return info if holder.get("pid") == info.pid and is_locked(runs_dir) else None


# -- messages -----------------------------------------------------------------------------
def encode(message: dict[str, Any]) -> bytes:
    """One line of JSON (NaN and inf become null: JSON has neither)."""
    return json.dumps(_finite(message), separators=(",", ":"), allow_nan=False,
                      default=_plain).encode() + b"\n"


def decode(line: bytes) -> dict[str, Any]:
    if len(line) > MAX_MESSAGE_BYTES:
        raise EngineError(f"message of {len(line)} bytes (at most {MAX_MESSAGE_BYTES})")
    try:
        message = json.loads(line)
    except ValueError as err:
        raise EngineError(f"not a protocol message: {err}") from None
    if not isinstance(message, dict):
        raise EngineError("not a protocol message: a JSON object is expected")
    return message


def _finite(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def _plain(value: Any) -> Any:
    """numpy scalars and arrays, paths and dataclasses as plain JSON values."""
    if hasattr(value, "tolist"):
        return _finite(value.tolist())
    if hasattr(value, "as_dict"):
        return value.as_dict()
    if isinstance(value, Path):
        return str(value)
    if hasattr(value, "__dataclass_fields__"):
        return asdict(value)
    return str(value)


# -- errors across the socket -------------------------------------------------------------
class _RemoteReport:
    """A pre-flight report as the engine sent it: what ``PreflightError.report`` offers
    (``message``, ``as_dict()``, ``accepted``)."""

    def __init__(self, data: dict[str, Any]):
        self._data = data
        self.message = str(data.get("message", "rejected"))
        self.accepted = bool(data.get("accepted", False))

    def as_dict(self) -> dict[str, Any]:
        return dict(self._data)

    def raise_if_rejected(self) -> None:
        if not self.accepted:
            raise PreflightError(self)  # type: ignore[arg-type]


def error_payload(err: BaseException) -> dict[str, Any]:
    """The reply's ``error`` for an exception raised by a command."""
    out: dict[str, Any] = {"type": type(err).__name__, "message": str(err)}
    if isinstance(err, PreflightError):
        out["type"] = "PreflightError"
        out["report"] = err.report.as_dict()
    elif isinstance(err, ConfigError):
        out["type"] = "ConfigError"
        out.update(file=err.file, field=err.field, line=err.line)
    elif isinstance(err, CommandRefused):
        out["type"] = "CommandRefused"
    elif isinstance(err, KeyError):
        out["message"] = str(err.args[0]) if err.args else str(err)
    return out


def raise_error(error: dict[str, Any]) -> None:
    """Raise, in the client, what the engine raised: the same exception types, so callers
    (the dashboard's handlers, the CLI's one-line messages) treat both alike."""
    kind, message = error.get("type", ""), str(error.get("message", "engine error"))
    if kind == "PreflightError":
        raise PreflightError(_RemoteReport({"message": message, **(error.get("report") or {})}))  # type: ignore[arg-type]
    if kind == "ConfigError":
        err = ConfigError("x")
        err.file, err.field, err.line = error.get("file", ""), error.get("field", ""), error.get("line")
        err.args = (message,)
        raise err
    if kind == "CommandRefused":
        raise CommandRefused(message)
    if kind == "KeyError":
        raise KeyError(message)
    if kind in ("ValueError", "RecordingError"):
        raise ValueError(message)
    if kind == "TimeoutError":
        raise TimeoutError(message)
    raise EngineError(f"engine: {kind}: {message}")
