"""Who may do what on the dashboard: operators, the control lease, the e-stop, the audit log.

Credentials
    Several named operators, each with their own token and a role: ``viewer`` (read-only) or
    ``operator``. Only the sha256 of a token is kept (``[[security.operators]]`` in the bench
    config, or a token file of ``NAME ROLE SHA256`` lines that only its owner may read);
    ``bench serve --hash-token`` prints the hash of a token read from stdin. With no operator
    configured, ``bench serve`` makes one random token for ``cfg.operator`` and prints it once.
    Hashes are compared with ``secrets.compare_digest``. A token is never logged, recorded or
    returned by any route.

Reads
    Status, events, runs, telemetry and the campaign list are open to every client that passes
    the Host check (``TrustedHostMiddleware``): a viewer needs no token.

Commands
    Everything else needs ``Authorization: Bearer TOKEN`` of an operator: no token -> 401, an
    unknown token -> 403, a viewer's token -> 403 naming the role. That includes pre-flight and
    acknowledging events.

The control lease
    One operator holds control at a time. ``POST /api/control/acquire`` returns a random
    ``lease_id``, shown only in that reply; every control route (enable, park, start, stop,
    reset, release, renew) needs the holder's token *and* ``X-Lease: <lease_id>``. Anyone else,
    including the same operator or the same token without the lease id, gets 409 "control held
    by NAME since ... (lease lapses in N s)". With nobody holding control a command gets 409
    "acquire control first": commands never take the lease silently. The lease lapses
    ``lease_timeout_s`` after the holder's last command or ``POST /api/control/renew``; the page
    renews only after the operator touched the keyboard or pointer, so an idle open tab lets it
    lapse. A command with a lease id that lapsed gets 409 "control lapsed ...". The holder's
    name is public in ``/api/status``; the lease id never is. ``X-Client`` is ignored.

The e-stop
    ``POST /api/estop`` needs no token and no lease: it must never wait for anybody. It is
    named after the operator when a valid token comes with it, else "anonymous".

Cross-site requests
    A state-changing request (any method but GET/HEAD/OPTIONS, the e-stop included) that carries
    an ``Origin`` header must come from an allowed host with the scheme and port this server
    serves, like the telemetry WebSocket: else 403 naming the origin (a page on another local
    port is another origin). Clients that send no Origin (curl, scripts) are not browsers and
    pass.

Request bodies
    ``BodyLimitMiddleware`` caps a body before anything reads it: an operator's at
    ``body_limit_bytes`` (a ``[limits] max_profile_bytes`` profile as JSON, never more than
    one engine message), anybody else's at ``ANONYMOUS_BODY_BYTES``; 413 names the limit.

Audit
    ``AuditMiddleware`` logs every command, accepted or refused, with who (operator name or
    "anonymous"), from where (client host:port) and the HTTP status. Refusals (401, 403, 404,
    409 lease or state, 422) and every e-stop also go to the service's event log
    (``/api/events``) with the reason; acquisitions, releases and lapses are logged as
    ``control`` events; renewals are not logged. Tokens and lease ids never are.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import queue
import secrets
import stat
import threading
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable, Iterable

from fastapi import Depends, Header, HTTPException, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import ValidationError

from seabench.bench.config import LimitsConfig, OperatorConfig, SecurityConfig, parse_origin
from seabench.bench.engine.protocol import MAX_MESSAGE_BYTES
from seabench.bench.engine.service_views import RefusalCount
from seabench.drivers.errors import ConfigError

log = logging.getLogger(__name__)
bearer = HTTPBearer(auto_error=False, description="an operator's token (see `bench serve`)")
ANONYMOUS = "anonymous"


# -- credentials ----------------------------------------------------------------------------
def new_token() -> str:
    """A random operator token (URL-safe, 128 bits)."""
    return secrets.token_urlsafe(16)


def token_sha256(token: str) -> str:
    """The hex sha256 of a token: what the configuration stores instead of the token."""
    return hashlib.sha256(token.encode()).hexdigest()


@dataclass(frozen=True)
class Operator:
    name: str
    role: str  # "viewer" | "operator"


class Credentials:
    """The known operators, by the sha256 of their tokens."""

    def __init__(self, operators: Iterable[OperatorConfig]):
        self._by_hash: list[tuple[str, Operator]] = []
        for op in operators:
            if any(o.name == op.name for _, o in self._by_hash):
                raise ConfigError(f"operator {op.name!r} is defined twice", field="security.operators")
            if any(h == op.token_sha256 for h, _ in self._by_hash):
                raise ConfigError(f"operator {op.name!r} has the same token as another operator",
                                  field="security.operators")
            self._by_hash.append((op.token_sha256, Operator(op.name, op.role)))

    @classmethod
    def single(cls, name: str, token: str) -> "Credentials":
        """One operator (role operator) with ``token``: ``bench serve --token/--token-file``."""
        creds = cls([])
        creds._by_hash.append((token_sha256(token), Operator(name, "operator")))
        return creds

    def identify(self, token: str) -> Operator | None:
        """The operator whose token this is, or None (every hash is compared)."""
        digest = token_sha256(token).encode()
        found = None
        for known, op in self._by_hash:
            if secrets.compare_digest(digest, known.encode()):
                found = op
        return found

    def __len__(self) -> int:
        return len(self._by_hash)

    def describe(self) -> str:
        """``alice (operator), bob (viewer)``: for the terminal, never the hashes."""
        return ", ".join(f"{op.name} ({op.role})" for _, op in self._by_hash)


def read_private(path: str | Path) -> str:
    """The text of a secret file that only its owner may read (mode 0600 or 0400).
    Raises ConfigError naming the file and its mode otherwise."""
    p = Path(path)
    try:
        mode = stat.S_IMODE(os.stat(p).st_mode)
        if mode & 0o077:
            raise ConfigError(f"mode {mode:04o} lets other users read it; "
                              f"`chmod 600 {p}` (0600 or 0400 allowed)", file=str(p))
        return p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"cannot read: {getattr(err, 'strerror', None) or err}",
                          file=str(p)) from None


def read_token(path: str | Path) -> str:
    """The one token in a private file (``bench serve --token-file``)."""
    token = read_private(path).strip()
    if not token or any(c.isspace() for c in token):
        raise ConfigError("must hold exactly one token (no spaces)", file=str(path))
    return token


def token_file_operators(path: str | Path) -> list[OperatorConfig]:
    """``NAME ROLE SHA256`` lines of a private file (blank lines and ``#`` comments skipped)."""
    ops = []
    for n, line in enumerate(read_private(path).splitlines(), 1):
        words = line.split("#", 1)[0].split()
        if not words:
            continue
        try:
            if len(words) != 3:
                raise ValueError("want NAME ROLE SHA256")
            ops.append(OperatorConfig(name=words[0], role=words[1], token_sha256=words[2]))
        except (ValueError, ValidationError) as err:
            msg = "; ".join(e["msg"] for e in err.errors()) if isinstance(err, ValidationError) else str(err)
            raise ConfigError(f"{msg} (roles: viewer, operator; sha256: 64 lowercase hex)",
                              file=str(path), line=n) from None
    return ops


def configured_operators(security: SecurityConfig, base_dir: Path) -> list[OperatorConfig]:
    """``[[security.operators]]`` plus the token file's (a relative path is taken from
    ``base_dir``, the config file's folder)."""
    ops = list(security.operators)
    if security.token_file:
        path = Path(security.token_file)
        ops += token_file_operators(path if path.is_absolute() else base_dir / path)
    return ops


# -- the control lease ------------------------------------------------------------------------
class LeaseRefused(Exception):
    """A control command without the lease; the message says why (HTTP 409)."""


class LeaseHeld(LeaseRefused):
    """Another client holds control: who, since when, when it lapses."""


class LeaseLapsed(LeaseRefused):
    """The lease id given lapsed or was released, and nobody holds control."""


class NoLease(LeaseRefused):
    """Nobody holds control: acquire it first."""


@dataclass
class Lease:
    holder: str
    lease_id: str
    since_s: float
    last_s: float

    def as_dict(self, timeout_s: float, now_s: float) -> dict:
        return {"client": self.holder, "since_utc": _utc(self.since_s),
                "idle_s": round(now_s - self.last_s, 1),
                "expires_in_s": round(max(0.0, timeout_s - (now_s - self.last_s)), 1)}


class ControlLease:
    """The single-holder control lease, bound to an operator and a lease id it issues, lapsing
    ``timeout_s`` after the holder's last activity. ``on_lapse(holder, idle_s)`` is called once
    per lapse, when it is noticed (any call here)."""

    def __init__(self, timeout_s: float = 60.0, clock: Callable[[], float] = time.time,
                 on_lapse: Callable[[str, float], None] | None = None):
        self.timeout_s = timeout_s
        self._clock = clock
        self.on_lapse = on_lapse
        self._lock = threading.Lock()
        self._lease: Lease | None = None

    def _locked(self, fn: Callable[[float], object]):
        """Run ``fn(now)`` under the lock after dropping a lapsed lease; report the lapse
        outside the lock."""
        now, lapsed = self._clock(), None
        try:
            with self._lock:
                if self._lease is not None and now - self._lease.last_s > self.timeout_s:
                    lapsed, self._lease = self._lease, None
                return fn(now)
        finally:
            if lapsed is not None and self.on_lapse is not None:
                self.on_lapse(lapsed.holder, now - lapsed.last_s)

    def _held(self, lease: Lease, now: float) -> LeaseHeld:
        left = max(0.0, self.timeout_s - (now - lease.last_s))
        return LeaseHeld(f"control held by {lease.holder} since {_utc(lease.since_s)} "
                         f"(lease lapses in {left:.0f} s)")

    def _mine(self, lease: Lease, holder: str, lease_id: str | None) -> bool:
        return lease.holder == holder and lease_id is not None and \
            secrets.compare_digest(lease.lease_id.encode(), lease_id.encode())

    def acquire(self, holder: str, lease_id: str | None = None) -> tuple[str, bool]:
        """Take the free lease, or renew it with its id; returns ``(lease_id, new)``.
        Raises LeaseHeld if anybody else (or this operator without the id) holds it."""
        def take(now: float) -> tuple[str, bool]:
            lease = self._lease
            if lease is None:
                self._lease = Lease(holder, secrets.token_urlsafe(18), now, now)
                return self._lease.lease_id, True
            if not self._mine(lease, holder, lease_id):
                raise self._held(lease, now)
            lease.last_s = now
            return lease.lease_id, False
        return self._locked(take)

    def check(self, holder: str, lease_id: str | None) -> None:
        """A control command (or renewal) by ``holder`` with ``lease_id``: counts as activity.
        Raises NoLease, LeaseLapsed or LeaseHeld."""
        def touch(now: float) -> None:
            lease = self._lease
            if lease is None:
                if lease_id:
                    raise LeaseLapsed("control lapsed (or was released): acquire control again")
                raise NoLease("acquire control first (POST /api/control/acquire)")
            if not self._mine(lease, holder, lease_id):
                raise self._held(lease, now)
            lease.last_s = now
        self._locked(touch)

    def release(self, holder: str, lease_id: str | None) -> bool:
        """Give the lease up (only its holder, with its id); True if it was released."""
        def drop(now: float) -> bool:
            if self._lease is not None and self._mine(self._lease, holder, lease_id):
                self._lease = None
                return True
            return False
        return self._locked(drop)

    def holder(self) -> dict | None:
        """Who holds control (public: no lease id), or None."""
        return self._locked(lambda now: None if self._lease is None
                            else self._lease.as_dict(self.timeout_s, now))


def _utc(unix_s: float) -> str:
    return datetime.fromtimestamp(unix_s, timezone.utc).isoformat(timespec="seconds")


# -- FastAPI dependencies -------------------------------------------------------------------
WHO_KEY = "seabench.who"  # request.state key the audit reads (a name, never a token)


async def identity(request: Request, creds: HTTPAuthorizationCredentials | None = Depends(bearer)
                   ) -> Operator | None:
    """The operator this request's token belongs to, or None (no token or an unknown one).
    ``async`` (a hash and a compare: no I/O) so that FastAPI runs it on the event loop, not
    in the shared thread pool: the e-stop depends on it and must not wait for a free thread."""
    op = None if creds is None else request.app.state.credentials.identify(creds.credentials)
    if op is not None:
        request.scope.setdefault("state", {})[WHO_KEY] = op.name
    return op


def require_operator(request: Request, op: Operator | None = Depends(identity),
                     creds: HTTPAuthorizationCredentials | None = Depends(bearer)) -> Operator:
    """The operator role: 401 without a bearer token, 403 with an unknown one or a viewer's."""
    if creds is None:
        raise HTTPException(401, "operator token required (Authorization: Bearer TOKEN); "
                                 "without it the dashboard is read-only",
                            headers={"WWW-Authenticate": "Bearer"})
    if op is None:
        raise HTTPException(403, "unknown operator token")
    if op.role != "operator":
        raise HTTPException(403, f"{op.name} has the role {op.role}: read-only; "
                                 "this command needs the role operator")
    return op


def require_control(request: Request, op: Operator = Depends(require_operator),
                    x_lease: str | None = Header(
                        None, description="the lease id from POST /api/control/acquire")) -> str:
    """An operator holding the control lease (token and ``X-Lease``); returns the name.
    409 when anybody else holds control, nobody does, or the lease lapsed."""
    try:
        request.app.state.lease.check(op.name, x_lease)
    except LeaseRefused as err:
        raise HTTPException(409, str(err)) from None
    return op.name


DEFAULT_PORTS = {"http": 80, "https": 443, "ws": 80, "wss": 443}


def served_origin(scope) -> tuple[str, int | None]:
    """(scheme, port) this request came in on: ``ws``/``wss`` as ``http``/``https`` (a
    browser's Origin names the page's scheme), the port of the socket that accepted it."""
    scheme = {"ws": "http", "wss": "https"}.get(scope.get("scheme", "http"),
                                                scope.get("scheme", "http"))
    server = scope.get("server")
    return scheme, (server[1] if server and server[1] is not None else DEFAULT_PORTS.get(scheme))


def origin_allowed(origin: str | None, allowed_hosts: list[str],
                   served: tuple[str, int | None],
                   public: Iterable[tuple[str, str, int]] = ()) -> bool:
    """An Origin header: absent (not a browser), one of the allowed hosts with the scheme
    and port this server serves (``served``, from ``served_origin``), or exactly one of the
    ``public`` origins (scheme, host, port: the dashboard's address behind a reverse proxy,
    ``bench serve --public-origin``); an Origin without a port has its scheme's default (80,
    443). A page from another port of the same host is another origin: it must not press the
    e-stop or read telemetry. ``"*"`` in ``allowed_hosts`` allows any origin."""
    if not origin:
        return True
    if "*" in allowed_hosts:
        return True
    try:
        scheme, host, port = parse_origin(origin)
    except ValueError:  # not an http(s) origin, or a port that is not a number
        return False
    return (host in allowed_hosts and (scheme, port) == served) or (scheme, host, port) in public


# -- the request body limit -----------------------------------------------------------------
#: no route takes a body from a client without an operator's token (the e-stop has none):
#: a stranger cannot make this process buffer more than this
ANONYMOUS_BODY_BYTES = 16 * 1024
#: the JSON around a profile's text: the motion's other fields
JSON_OVERHEAD_BYTES = 64 * 1024


def body_limit_bytes(limits: LimitsConfig) -> int:
    """The largest request body an operator may send: a profile of ``[limits]
    max_profile_bytes`` as JSON (one escape byte a row for its ``\\n``, plus the other
    fields), and never more than one engine message (``MAX_MESSAGE_BYTES``), which the
    motion is handed on in: a body the engine could not take is refused here, unread."""
    as_json = limits.max_profile_bytes + limits.max_profile_rows + JSON_OVERHEAD_BYTES
    return min(as_json, MAX_MESSAGE_BYTES)


class BodyTooLarge(Exception):
    """Raised from ``receive`` once a streamed body passes its limit (answered 413)."""


class WebRefusals:
    """What this web process refused by its own limits since the start (``/api/status``
    ``web``): CSV exports refused as busy (503), request bodies over their limit (413), and
    audit entries dropped because the audit's backlog was full (``AuditLane``).
    A CSV refusal is logged at most every ``REFUSAL_LOG_PERIOD_S`` with the count since the
    last line (``RefusalCount``); a 413 is only counted here, as the audit already logs each
    one. Thread-safe: CSV exports are answered from worker threads."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.csv_busy = RefusalCount()
        self.body_too_large = RefusalCount()
        self.audit_dropped = RefusalCount()

    def refused(self, kind: RefusalCount, what: str | None = None,
                client: str | None = None) -> None:
        """Count one refusal of ``kind``; log it (rarely) when ``what`` names it."""
        with self._lock:
            since = kind.add()
            total = kind.count
        if since is not None and what is not None:
            log.warning("refused %d %s since the last line (%s%d since the start)", since, what,
                        f"the last from {client}; " if client else "", total)

    def counts(self) -> dict[str, int]:
        return {"csv_exports_refused": self.csv_busy.count,
                "bodies_refused": self.body_too_large.count,
                "audit_dropped": self.audit_dropped.count}


class BodyLimitMiddleware:
    """Caps every request body before anything parses it (pure ASGI, so nothing upstream has
    buffered it): a ``Content-Length`` over the limit is refused at once, unread; a streamed
    (chunked) body is counted as it arrives and refused once over. The limit is
    ``max_body_bytes`` for an operator's token, ``ANONYMOUS_BODY_BYTES`` without one (or
    with a viewer's or an unknown token), so an unauthenticated client cannot make the
    process hold a large body while it waits to be told 401. 413 names the limit."""

    def __init__(self, app, max_body_bytes: int):
        self.app = app
        self.max_body_bytes = max_body_bytes

    def _limit(self, scope) -> tuple[int, str]:
        auth = _header(scope, b"authorization") or ""
        scheme, _, token = auth.partition(" ")
        op = scope["app"].state.credentials.identify(token.strip()) \
            if scheme.lower() == "bearer" and token.strip() else None
        if op is not None and op.role == "operator":
            return self.max_body_bytes, "the request body limit"
        return ANONYMOUS_BODY_BYTES, (f"the limit without an operator's token (with one: "
                                      f"{self.max_body_bytes} bytes)")

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit, which = self._limit(scope)
        try:
            length = int(_header(scope, b"content-length") or 0)
        except ValueError:
            length = 0  # h11 refuses a malformed length before we see it
        refusals: WebRefusals = scope["app"].state.refusals
        if length > limit:
            refusals.refused(refusals.body_too_large)  # (the audit logs each 413)
            await _send_json(send, 413, {"detail": f"request body of {length} bytes exceeds "
                                                   f"{which}: {limit} bytes",
                                         "limit_bytes": limit}, close=True)
            return
        seen = {"bytes": 0, "over": False, "started": False}

        async def counted():
            message = await receive()
            if message["type"] == "http.request":
                seen["bytes"] += len(message.get("body", b""))
                if seen["bytes"] > limit:
                    seen["over"] = True
                    raise BodyTooLarge(limit)
            return message

        async def guarded(message):
            if seen["over"]:
                return  # the app's answer to the cut-off body is replaced by the 413
            seen["started"] = True
            await send(message)
        try:
            await self.app(scope, counted, guarded)
        except BodyTooLarge:
            pass
        if seen["over"] and not seen["started"]:
            refusals.refused(refusals.body_too_large)
            await _send_json(send, 413, {"detail": f"request body exceeds {which}: {limit} "
                                                   f"bytes (stopped reading after "
                                                   f"{seen['bytes']})", "limit_bytes": limit},
                             close=True)


# -- the audit ------------------------------------------------------------------------------
SAFE_METHODS = {"GET", "HEAD", "OPTIONS"}
QUIET = {"/api/control/renew"}  # accepted renewals are not logged as events or at INFO


#: audit entries waiting for the event log at most; past it a flood is counted, not queued
AUDIT_BACKLOG = 1000
#: how long a read of the event log waits for the audit entries queued before it (s)
SETTLE_S = 1.0


class AuditLane:
    """The audit's entries reach the event log from a thread of its own. Behind a dashboard
    the log is the engine's, so an entry is a call to the engine, which waits up to the
    client's timeout (30 s) when the engine is busy or stopped; made on the event loop, that
    wait held every other request, the e-stop's too, and each refused request of a flood
    cost the loop a round trip. Bounded: past ``backlog`` waiting entries one more is
    dropped and counted (``WebRefusals.audit_dropped``, logged here at most every 5 s). A
    daemon thread, so a call that hangs cannot keep the process from exiting."""

    def __init__(self, refusals: WebRefusals, backlog: int = AUDIT_BACKLOG) -> None:
        self._refusals = refusals
        self._entries: queue.Queue = queue.Queue(maxsize=backlog)
        self._done = threading.Condition()
        self._queued = self._logged = 0   # entries queued, and those handed on (or failed)
        self._thread = threading.Thread(target=self._main, name="audit-lane", daemon=True)
        self._thread.start()

    def add(self, events, kind: str, text: str, **fields) -> None:
        """Queue ``events.add(kind, text, **fields)``; never waits."""
        try:
            with self._done:
                self._entries.put_nowait((events, kind, text, fields))
                self._queued += 1
        except queue.Full:
            self._refusals.refused(self._refusals.audit_dropped, "audit entries (the backlog "
                                   f"of {self._entries.maxsize} waiting for the event log was "
                                   f"full; the last: {kind} {text})")

    def _main(self) -> None:
        while (entry := self._entries.get()) is not None:
            events, kind, text, fields = entry
            try:
                events.add(kind, text, **fields)
            except Exception as err:  # noqa: BLE001 - the engine gone: the entry stays here
                log.warning("%s %s (not in the event log: %s)", kind, text, err)
            with self._done:
                self._logged += 1
                self._done.notify_all()

    def settle(self, timeout_s: float = SETTLE_S) -> bool:
        """Wait (up to ``timeout_s``) until every entry queued before this call is in the
        event log, so that a reader of the log sees the refusals of the requests answered
        before its own; False when they were not all in by then."""
        with self._done:
            queued = self._queued
            return self._done.wait_for(lambda: self._logged >= queued, timeout_s)

    def close(self, timeout_s: float = 5.0) -> None:
        """The entries queued so far go to the event log first, for up to ``timeout_s``."""
        try:
            self._entries.put(None, timeout=timeout_s)
        except queue.Full:
            return
        self._thread.join(timeout_s)


class AuditMiddleware:
    """Checks the Origin of every state-changing request, and logs each one (accepted or
    refused) with who, from where and why; see the module docstring. Pure ASGI: it sees the
    final status, whichever dependency or handler refused the request."""

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope["method"] in SAFE_METHODS:
            await self.app(scope, receive, send)
            return
        state = scope.setdefault("state", {})
        reply = {"status": 500, "body": b""}
        origin = _header(scope, b"origin")
        app_state = scope["app"].state
        if not origin_allowed(origin, app_state.allowed_hosts, served_origin(scope),
                              app_state.public_origins):
            scheme, port = served_origin(scope)
            detail = (f"origin {origin} not allowed (not one of this dashboard's hosts "
                      f"on {scheme} port {port})")
            await _send_json(send, 403, {"detail": detail})
            self._audit(scope, state, 403, detail)
            return

        async def capture(message):
            if message["type"] == "http.response.start":
                reply["status"] = message["status"]
            elif message["type"] == "http.response.body" and reply["status"] >= 400:
                reply["body"] += message.get("body", b"")
            await send(message)
        try:
            await self.app(scope, receive, capture)
        except Exception:
            self._audit(scope, state, 500, "internal error (see the server log)")
            raise
        self._audit(scope, state, reply["status"], _why(reply["body"]))

    @staticmethod
    def _audit(scope, state: dict, status: int, why: str) -> None:
        who = state.get(WHO_KEY, ANONYMOUS)
        host, port = scope.get("client") or ("?", 0)
        where = f"{host}:{port}"
        path = scope["path"]
        command = f"{scope['method']} {path}"
        app_state = scope["app"].state
        events = getattr(getattr(app_state, "service", None), "events", None)
        lane: AuditLane | None = getattr(app_state, "audit_lane", None)
        add = (events.add if lane is None else
               lambda *a, **kw: lane.add(events, *a, **kw)) if events is not None else None
        if status >= 400:
            text = f"{command} refused ({status}) for {who} from {where}: {why}"
            if add is not None:
                add("refused", text, who=who, severity="warning")
            else:
                log.warning(text)
        elif path == "/api/estop" and add is not None:
            # the host, not its port: a burst from one client (a connection per request,
            # each on its own port) is one alarm counting them (``EventLog``), not hundreds
            add("estop", f"emergency stop by {who} from {host}", who=who, severity="alarm")
        else:
            log.log(logging.DEBUG if path in QUIET else logging.INFO,
                    "%s accepted (%d) for %s from %s", command, status, who, where)


def _header(scope, name: bytes) -> str | None:
    for key, value in scope.get("headers", []):
        if key == name:
            return value.decode("latin-1")
    return None


def _why(body: bytes, limit: int = 300) -> str:
    """The refusal's reason from its JSON ``detail`` (a validation error's fields and
    messages, never the input echoed back)."""
    try:
        detail = json.loads(body or b"null").get("detail")
    except (ValueError, AttributeError):
        return "(no reason given)"
    if isinstance(detail, list):
        detail = "; ".join(f"{'.'.join(str(p) for p in d.get('loc', [])[1:])}: {d.get('msg')}"
                           for d in detail if isinstance(d, dict))
    return str(detail)[:limit]


async def _send_json(send, status: int, body: dict, close: bool = False) -> None:
    """A JSON reply; ``close``: end the connection after it (a body left unread)."""
    data = json.dumps(body).encode()
    headers = [(b"content-type", b"application/json"),
               (b"content-length", str(len(data)).encode())]
    await send({"type": "http.response.start", "status": status,
                "headers": headers + ([(b"connection", b"close")] if close else [])})
    await send({"type": "http.response.body", "body": data})
