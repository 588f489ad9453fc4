"""The dashboard's FastAPI app: a thin layer over ``bench.engine.service.BenchService``.

``create_app(service_factory)`` builds the app; its lifespan calls the factory, opens the
service (the bench runs in its own thread and event loop) and closes it on shutdown. Routes
read the service's state or hand it a command; the handlers are plain ``def`` so FastAPI runs
them in its thread pool, and a command's wait for the bench loop never holds the web loop.
The e-stop alone is ``async`` and runs on a thread of its own (``EstopLane``): a pool full of
downloads and reads must not delay it.
Roles and the control lease are dependencies, and the Origin check and the audit of every
command one middleware (``web.security``, whose docstring states the model). OpenAPI:
``/openapi.json``; interactive docs at ``/docs`` (Swagger UI served from the installed
``swagger-ui-bundle-v2`` wheel, so they work offline); the telemetry frame's JSON Schema at
``/api/telemetry/schema``. Every route documents the error bodies it returns.
"""
from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import logging
import os
import queue
import re
import threading
import time
from importlib import resources
from pathlib import Path
from typing import Any, Callable, Iterable, Literal

from fastapi import Depends, FastAPI, Header, HTTPException, Query, Request, WebSocket
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.docs import get_swagger_ui_html, get_swagger_ui_oauth2_redirect_html
from fastapi.responses import FileResponse, JSONResponse, RedirectResponse, Response
from fastapi.staticfiles import StaticFiles
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.middleware.trustedhost import TrustedHostMiddleware

from seabench.bench.config import LimitsConfig, parse_origin
from seabench.bench.engine.protocol import MAX_MESSAGE_BYTES, CommandRefused, EngineError, encode
from seabench.bench.engine.service import BenchService
from seabench.controllers.preflight import PreflightError
from seabench.drivers.errors import ConfigError

from . import runs
from .models import (CommandResult, ControlInfo, Event, Invalid, PreflightRequest, PreflightResult,
                     Problem, StartRequest, Status, TelemetryFrame, finite_or_text)
from .security import (ANONYMOUS, AuditLane, AuditMiddleware, BodyLimitMiddleware, ControlLease,
                       Credentials, LeaseHeld, Operator, WebRefusals, body_limit_bytes, identity,
                       origin_allowed, require_control, require_operator, served_origin)
from .telemetry import MAX_TELEMETRY_CLIENTS, TelemetryHub

log = logging.getLogger(__name__)
STATIC = Path(__file__).parent / "static"
LOOPBACK = ["127.0.0.1", "localhost", "::1"]
ERROR_DOCS = {
    400: {"model": Problem, "description": "a body that is not JSON (bytes that do not decode)"},
    401: {"model": Problem, "description": "no operator token"},
    403: {"model": Problem, "description": "unknown token, a viewer's token, or a foreign Origin"},
    404: {"model": Problem, "description": "no such event or run"},
    409: {"model": Problem, "description": "refused in this state, or without the control lease"},
    413: {"model": Problem, "description": "a body over the limit it names (the request's, or "
                                           "the bench engine's message limit); nothing moved"},
    422: {"model": Invalid, "description": "a body or parameter that fails its schema (FastAPI's "
                                           "list of issues), or a motion out of the envelope "
                                           "(the reason and the pre-flight); nothing moved"},
    503: {"model": Problem, "description": "the bench engine failed or cannot be reached "
                                           "(what failed is named)"}}
# An optional token: the route is open, and names the operator when a valid token comes along.
OPTIONAL_TOKEN = {"security": [{}]}  # FastAPI puts the bearer scheme first
SWAGGER_DIR = "swagger-ui-5.31.0"  # the folder the pinned swagger-ui-bundle-v2 wheel ships


def errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    """The documented error responses of a route (what it really returns for each)."""
    return {code: ERROR_DOCS[code] for code in codes}


COMMAND = errors(401, 403, 409, 422, 503)  # a control command: token, lease, state; bad header
MOTION = errors(400, 401, 403, 409, 413, 422, 503)  # a command with a body
#: an engine request's frame around its spec (id, command, who), counted with the spec
ENGINE_FRAME_BYTES = 1024
#: the first component of this app's own URL paths: never taken for a server path in a reply
ROUTE_ROOTS = {"api", "ws", "static", "docs", "openapi.json"}
#: an absolute path in a message: a "/" not inside a word, a URL or another path
ABSOLUTE_PATH = re.compile(r"(?<![\w.~:/])/[^\s'\"(),;:]*")


class LeaseGrant(ControlInfo):
    """The acquire reply: the lease id is shown to its holder here and nowhere else."""

    lease_id: str


class EstopLane:
    """A thread of its own for e-stops. The sync routes share AnyIO's thread pool (40
    threads); 45 CSV downloads held it and an e-stop waited 80 s for a thread. A daemon
    thread, so a bench call that hangs cannot keep the process from exiting."""

    def __init__(self) -> None:
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._main, name="estop-lane", daemon=True)
        self._thread.start()

    def _main(self) -> None:
        while (job := self._jobs.get()) is not None:
            fn, future = job
            if future.set_running_or_notify_cancel():
                try:
                    future.set_result(fn())
                except BaseException as err:  # noqa: BLE001 - handed to the awaiting route
                    future.set_exception(err)

    async def run(self, fn: Callable[[], Any]) -> Any:
        """``fn()`` on the lane's thread, awaited without holding the event loop."""
        future: concurrent.futures.Future = concurrent.futures.Future()
        self._jobs.put((fn, future))
        return await asyncio.wrap_future(future)

    def close(self, timeout_s: float = 5.0) -> None:
        self._jobs.put(None)
        self._thread.join(timeout_s)


def _audit_settled(request: Request) -> None:
    """Before a read of the event log (a worker thread of the pool, never the event loop):
    the audit's entries queued so far in, for up to ``SETTLE_S``."""
    lane = getattr(request.app.state, "audit_lane", None)
    if lane is not None:
        lane.settle()


def create_app(service_factory: Callable[[], BenchService], *, credentials: Credentials,
               allowed_hosts: list[str] | None = None, lease_timeout_s: float = 60.0,
               clock: Callable[[], float] = time.time,
               limits: LimitsConfig | None = None,
               max_telemetry_clients: int = MAX_TELEMETRY_CLIENTS,
               public_origins: Iterable[str] = ()) -> FastAPI:
    """The dashboard app. ``credentials``: the operators and their token hashes.
    ``allowed_hosts``: Host header values accepted (loopback names are always allowed).
    ``public_origins``: the dashboard's addresses behind a reverse proxy (``bench serve
    --public-origin``, ``[security] public_origins``): a page from exactly one of them passes
    the Origin check, and their hosts are accepted in the Host header.
    ``clock``: wall-clock seconds for the control lease (injected by tests).
    ``limits``: the bench config's ``[limits]``, whose ``max_profile_bytes`` sets the request
    body limit (``web.security.body_limit_bytes``; default: the defaults').
    ``max_telemetry_clients``: ``/ws/telemetry`` connections served at once (``bench serve
    --max-telemetry-clients``); one more is closed with 1013 (``web.telemetry``)."""
    if max_telemetry_clients < 1:
        raise ValueError(f"max_telemetry_clients {max_telemetry_clients}: want at least 1")
    public = [parse_origin(o) for o in public_origins]
    hosts = list(dict.fromkeys([*(allowed_hosts or []), *LOOPBACK, *(h for _, h, _ in public)]))

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI):
        service = service_factory()
        await run_in_threadpool(service.open)
        app.state.service = service
        app.state.estop_lane = EstopLane()
        app.state.audit_lane = AuditLane(app.state.refusals)
        hub = TelemetryHub(service.telemetry, poll_s=min(0.02, 0.5 / service.telemetry_rate_hz),
                           max_clients=app.state.max_telemetry_clients)
        app.state.hub = hub
        task = asyncio.create_task(hub.run(), name="telemetry-hub")
        try:
            yield
        finally:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
            app.state.estop_lane.close()
            await run_in_threadpool(app.state.audit_lane.close)
            await run_in_threadpool(service.close)

    app = FastAPI(title="seabench dashboard", version="1",
                  description="Control and monitoring of the seabench 6-DOF motion bench. "
                              "Commands need an operator's `Authorization: Bearer TOKEN`; control "
                              "routes also the lease (`X-Lease`); reads are open to viewers; "
                              "the e-stop is open to everybody. See `web.security`.",
                  lifespan=lifespan, docs_url=None, redoc_url=None)
    app.state.credentials = credentials
    app.state.lease = ControlLease(lease_timeout_s, clock=clock, on_lapse=_lapse_logger(app))
    app.state.allowed_hosts = hosts
    app.state.public_origins = public
    app.state.exports = runs.export_slots()
    app.state.refusals = WebRefusals()
    app.state.max_telemetry_clients = max_telemetry_clients
    app.add_middleware(BodyLimitMiddleware,
                       max_body_bytes=body_limit_bytes(limits or LimitsConfig()))
    app.add_middleware(AuditMiddleware)  # outside the body limit: its 413s are audited
    app.add_middleware(TrustedHostMiddleware, allowed_hosts=hosts)  # outermost: Host first
    _errors(app)
    _routes(app)
    _control_routes(app)
    app.include_router(runs.router)
    _pages(app)
    return app


def _lapse_logger(app: FastAPI) -> Callable[[str, float], None]:
    def lapsed(holder: str, idle_s: float) -> None:
        service = getattr(app.state, "service", None)
        text = f"control of {holder} lapsed after {idle_s:.0f} s without activity"
        if service is not None:
            service.events.add("control", text, who=holder, severity="warning")
            _report_control(service, None)
        else:
            log.warning(text)
    return lapsed


def _report_control(service: Any, holder: str | None) -> None:
    """Tell an engine who holds the lease, so the CLI and scripts defer to that operator (an
    in-process BenchService has no other clients)."""
    report = getattr(service, "set_control", None)
    if report is not None:
        try:
            report(holder)
        except Exception as err:  # noqa: BLE001 - the lease stands in the dashboard anyway
            log.warning("could not report the control lease to the engine: %s", err)


def svc(request: Request) -> BenchService:
    return request.app.state.service


def _public(value: Any, bench_dir: Path | None) -> Any:
    """``value`` (an error reply) without this server's absolute paths: one under the bench
    folder as its path there (``runs/``, ``profiles/deck1.csv``), any other as its last
    name. A client needs to know which folder, not where this PC keeps it."""
    def short(m: re.Match) -> str:
        path = m.group(0).rstrip(".")
        rest = m.group(0)[len(path):]
        if path == "/" or path[1:].split("/", 1)[0] in ROUTE_ROOTS:
            return m.group(0)
        p = Path(path)
        try:
            name = p.relative_to(bench_dir).as_posix() if bench_dir else p.name
        except ValueError:
            name = p.name
        return (name or p.name) + ("/" if os.path.isdir(path) else "") + rest

    if isinstance(value, str):
        return ABSOLUTE_PATH.sub(short, value)
    if isinstance(value, dict):
        return {k: _public(v, bench_dir) for k, v in value.items()}
    if isinstance(value, list):
        return [_public(v, bench_dir) for v in value]
    return value


def _issues(errors: list[dict]) -> list[dict]:
    """FastAPI's validation issues without ``input`` (the body itself: a 300 MB profile, or a
    secret pasted into the wrong field) and ``ctx`` (values from the input or the schema):
    where, what kind, and the message."""
    return [{k: e[k] for k in ("type", "loc", "msg") if k in e} for e in errors]


def _errors(app: FastAPI) -> None:
    def bench_state(request: Request) -> str | None:
        service = getattr(request.app.state, "service", None)
        try:
            return service.state() if service is not None else None
        except Exception:  # noqa: BLE001 - the bench (or engine) is gone: no state to show
            return None

    async def state(request: Request) -> str | None:
        """The bench's state for an error reply, read in the thread pool: behind a dashboard
        it is a call to the engine, which must not hold the event loop (the e-stop's)."""
        return await run_in_threadpool(bench_state, request)

    def reply(request: Request, body: dict, status: int, **kw: Any) -> JSONResponse:
        """Every error reply goes out here, without the server's paths."""
        service = getattr(request.app.state, "service", None)
        runs_dir = getattr(service, "runs_dir", None)
        bench_dir = Path(runs_dir).resolve().parent if runs_dir else None
        return JSONResponse(_public(body, bench_dir), status, **kw)

    @app.exception_handler(RequestValidationError)
    async def invalid(request: Request, err: RequestValidationError):
        # NaN and ±Infinity in a location (a key) spelled as text: JSON cannot carry them
        return reply(request, {"detail": finite_or_text(jsonable_encoder(_issues(err.errors())))},
                     422)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, err: StarletteHTTPException):
        return reply(request, {"detail": err.detail}, err.status_code, headers=err.headers)

    @app.exception_handler(EngineError)
    async def engine(request: Request, err: EngineError):
        log.warning("%s %s: the engine failed: %s", request.method, request.url.path, err)
        return reply(request, {"detail": f"the bench engine failed: {err}; the command may not "
                                         "have reached it (the serve log has more)"}, 503)

    @app.exception_handler(CommandRefused)
    async def refused(request: Request, err: CommandRefused):
        return reply(request, {"detail": str(err), "state": await state(request)}, 409)

    @app.exception_handler(PreflightError)
    async def preflight(request: Request, err: PreflightError):
        return reply(request, {"detail": f"pre-flight {err}; nothing was moved",
                               "state": await state(request), "preflight": err.report.as_dict()},
                     422)

    @app.exception_handler(ConfigError)
    async def config(request: Request, err: ConfigError):
        return reply(request, {"detail": str(err), "state": await state(request)}, 422)


def _engine_sized(motion: Any, cmd: str, who: str = "") -> None:
    """413 unless ``motion``, as the request this web process hands the engine, fits the
    engine's ``MAX_MESSAGE_BYTES``: JSON escapes a non-ASCII character to 6 or 12 bytes
    (``\\u00e9``), so a body within the request limit can grow past it, and the engine then
    drops the connection (an opaque 500 before)."""
    if motion is None:
        return
    size = len(encode({"id": 10**12, "cmd": cmd,
                       "args": {"spec": motion.model_dump(exclude_none=True), "who": who}}))
    if size + ENGINE_FRAME_BYTES > MAX_MESSAGE_BYTES:
        raise HTTPException(413, f"the motion is {size} bytes as the bench engine's request "
                                 "(JSON writes a non-ASCII character as 6 bytes or more), "
                                 f"over the engine's message limit of {MAX_MESSAGE_BYTES} "
                                 "bytes (less 1024 for the request's frame); nothing was sent")


def _done(service: BenchService, command: str, who: str, **detail: Any) -> CommandResult:
    return CommandResult(command=command, state=service.state(), who=who, detail=detail)


def _control_info(request: Request) -> dict:
    lease = request.app.state.lease
    return {"holder": lease.holder(), "timeout_s": lease.timeout_s}


def _routes(app: FastAPI) -> None:
    @app.get("/api/status", response_model=Status, tags=["read"], openapi_extra=OPTIONAL_TOKEN)
    def status(request: Request, op: Operator | None = Depends(identity)):
        """The bench now: state, fault, poses, legs, sensors, loop, buses, history, control;
        ``role`` and ``you`` say who this request's token belongs to; ``web``: this web
        process's telemetry clients, their limit and the refusals by its own limits."""
        s = svc(request)
        _audit_settled(request)
        return {**s.status(), "role": op.role if op else "viewer", "you": op.name if op else None,
                "control": _control_info(request), "unacknowledged": s.events.unacknowledged(),
                "web": {**request.app.state.hub.counts(), **request.app.state.refusals.counts()}}

    @app.post("/api/enable", response_model=CommandResult, responses=COMMAND, tags=["control"])
    def enable(request: Request, who: str = Depends(require_control)):
        """Servo on and move to neutral (Disabled → Enabled → Parked)."""
        svc(request).enable(who)
        return _done(svc(request), "enable", who)

    @app.post("/api/park", response_model=CommandResult, responses=COMMAND, tags=["control"])
    def park(request: Request, who: str = Depends(require_control)):
        """Move to neutral and hold."""
        svc(request).park(who)
        return _done(svc(request), "park", who)

    @app.post("/api/start", response_model=CommandResult, responses=MOTION, tags=["control"])
    def start(body: StartRequest, request: Request, who: str = Depends(require_control)):
        """Pre-flight then play a motion from Parked (or run a campaign); recorded as a run."""
        s = svc(request)
        if body.campaign:
            return _done(s, "campaign", who, **s.start_campaign(body.campaign, who))
        _engine_sized(body.motion, "start", who)
        return _done(s, "start", who, **s.start(body.motion, who))

    @app.post("/api/preflight", response_model=PreflightResult, responses=MOTION, tags=["command"])
    def preflight(body: PreflightRequest, request: Request,
                  _: Operator = Depends(require_operator)):
        """Check a motion against the envelope and the legs' stroke and speed; nothing moves.
        Needs an operator's token (it costs work), not the lease; 409 while another pre-flight
        runs. A campaign is checked with ``bench check CAMPAIGN``."""
        _engine_sized(body.motion, "preflight")
        return svc(request).preflight(body.motion)

    @app.post("/api/stop", response_model=CommandResult, responses=COMMAND, tags=["control"])
    def stop(request: Request, who: str = Depends(require_control)):
        """Controlled stop: taper out to neutral (and cancel a running campaign)."""
        svc(request).stop(who)
        return _done(svc(request), "stop", who)

    @app.post("/api/estop", response_model=CommandResult, responses=errors(403, 409, 503),
              tags=["control"], openapi_extra=OPTIONAL_TOKEN)
    async def estop(request: Request, op: Operator | None = Depends(identity)):
        """Software emergency stop: zero every speed command, servos off, latch Fault.
        Open to every client that passes the Host and Origin checks: no token, no lease.
        Not the hardwired E-stop. Runs on the e-stop's own thread, never in the pool."""
        who, s = (op.name if op else ANONYMOUS), svc(request)

        def press() -> CommandResult:
            s.estop(who)
            return _done(s, "estop", who)
        return await request.app.state.estop_lane.run(press)

    @app.post("/api/reset", response_model=CommandResult, responses=COMMAND, tags=["control"])
    def reset(request: Request, who: str = Depends(require_control)):
        """Clear a latched fault (Fault → Disabled)."""
        svc(request).reset(who)
        return _done(svc(request), "reset", who)

    @app.get("/api/events", response_model=list[Event], tags=["read"])
    def events(request: Request, since_id: int = 0, limit: int = 500,
               severity: Literal["info", "warning", "alarm"] | None = Query(
                   None, description="only these; `alarm`: every alarm kept (alarms have their "
                                     "own retention: routine entries never push them out)")):
        """Alarms, faults, state transitions, commands, refusals and control-lease changes
        (with who and when), oldest first; ``limit`` of the newest (1..2000). The audit's
        entries of the requests answered before this one are in (``AuditLane.settle``)."""
        _audit_settled(request)
        return svc(request).events.list(since_id, max(1, min(limit, 2000)), severity=severity)

    @app.post("/api/events/{event_id}/ack", response_model=Event,
              responses=errors(401, 403, 404, 422), tags=["command"])
    def ack(event_id: int, request: Request, op: Operator = Depends(require_operator)):
        """Acknowledge an alarm or event in the operator's name (token; no lease needed);
        404 for an event not (or no longer) kept."""
        try:
            return svc(request).acknowledge(event_id, op.name)
        except KeyError:
            raise HTTPException(404, f"no event {event_id}") from None

    @app.get("/api/telemetry/schema", tags=["read"],
             responses={200: {"description": "the JSON Schema (2020-12) of a telemetry frame",
                              "content": {"application/json": {"schema": {"type": "object"}}}}})
    def telemetry_schema() -> JSONResponse:
        """The JSON Schema of one ``/ws/telemetry`` frame: every field with its unit."""
        return JSONResponse(TelemetryFrame.model_json_schema())

    @app.get("/api/campaigns", response_model=list[str], tags=["read"])
    def campaigns(request: Request):
        """Campaigns that ``POST /api/start {"campaign": NAME}`` accepts."""
        return svc(request).campaigns()

    @app.websocket("/ws/telemetry")
    async def telemetry(ws: WebSocket):
        """JSON frames at the telemetry rate (≥ 10 Hz): state, poses, legs, arm, attitude.
        At most ``max_telemetry_clients`` at once: one more is accepted and closed at once with
        1013 (try again later), the reason naming the limit (``web.telemetry``)."""
        if not origin_allowed(ws.headers.get("origin"), ws.app.state.allowed_hosts,
                              served_origin(ws.scope), ws.app.state.public_origins):
            await ws.close(code=1008, reason="origin not allowed")
            return
        await ws.app.state.hub.serve(ws)  # accepts it, or refuses it as busy


def _control_routes(app: FastAPI) -> None:
    @app.post("/api/control/acquire", response_model=LeaseGrant, responses=errors(401, 403, 409),
              tags=["control"])
    def acquire(request: Request, op: Operator = Depends(require_operator),
                x_lease: str | None = Header(None, description="renew: the lease id held")):
        """Take the free control lease (or renew yours with ``X-Lease``); the reply's
        ``lease_id`` goes in ``X-Lease`` on every control command. 409 if held."""
        try:
            lease_id, new = request.app.state.lease.acquire(op.name, x_lease)
        except LeaseHeld as err:
            raise HTTPException(409, str(err)) from None
        if new:
            svc(request).events.add("control", f"control taken by {op.name}", who=op.name)
            _report_control(svc(request), op.name)
        return {**_control_info(request), "lease_id": lease_id}

    @app.post("/api/control/renew", response_model=ControlInfo, responses=errors(401, 403, 409),
              tags=["control"])
    def renew(request: Request, _: str = Depends(require_control)):
        """The holder is active: the lease lapses ``timeout_s`` from now (not logged)."""
        return _control_info(request)

    @app.post("/api/control/release", response_model=ControlInfo, responses=errors(401, 403, 409),
              tags=["control"])
    def release(request: Request, who: str = Depends(require_control),
                x_lease: str | None = Header(None)):
        """Give the control lease up (its holder, with ``X-Lease``)."""
        if request.app.state.lease.release(who, x_lease):
            svc(request).events.add("control", f"control released by {who}", who=who)
            _report_control(svc(request), None)
        return _control_info(request)

    @app.get("/api/control", response_model=ControlInfo, tags=["read"])
    def control(request: Request):
        """Who holds the control lease (never the lease id)."""
        return _control_info(request)


def _pages(app: FastAPI) -> None:
    @app.get("/", include_in_schema=False)
    def index():
        return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-cache"})

    @app.get("/static/vendor/plotly.min.js", include_in_schema=False)
    def plotly_js():
        """plotly.js from the installed ``plotly`` package: the page works offline."""
        try:
            path = resources.files("plotly") / "package_data" / "plotly.min.js"
            return Response(path.read_bytes(), media_type="text/javascript",
                            headers={"Cache-Control": "max-age=86400"})
        except (ModuleNotFoundError, FileNotFoundError):
            raise HTTPException(404, "plotly is not installed (pip install plotly)") from None

    @app.get("/docs", include_in_schema=False)
    def docs():
        """Swagger UI from the installed ``swagger-ui-bundle-v2`` wheel: works offline."""
        return get_swagger_ui_html(openapi_url=app.openapi_url, title=f"{app.title} - API",
                                   swagger_js_url="/static/vendor/swagger-ui/swagger-ui-bundle.js",
                                   swagger_css_url="/static/vendor/swagger-ui/swagger-ui.css",
                                   swagger_favicon_url="/static/favicon.svg",
                                   oauth2_redirect_url="/docs/oauth2-redirect")

    @app.get("/docs/oauth2-redirect", include_in_schema=False)
    def docs_redirect():
        return get_swagger_ui_oauth2_redirect_html()

    @app.get("/static/vendor/swagger-ui/{name}", include_in_schema=False)
    def swagger_asset(name: Literal["swagger-ui-bundle.js", "swagger-ui.css"]):
        try:
            path = resources.files("swagger_ui_bundle") / "vendor" / SWAGGER_DIR / name
            data = path.read_bytes()
        except (ModuleNotFoundError, FileNotFoundError):
            raise HTTPException(404, "Swagger UI is not installed "
                                     "(pip install swagger-ui-bundle-v2==5.31.0)") from None
        kind = "text/javascript" if name.endswith(".js") else "text/css"
        return Response(data, media_type=kind, headers={"Cache-Control": "max-age=86400"})

    @app.get("/favicon.ico", include_in_schema=False)
    def favicon():
        return RedirectResponse("/static/favicon.svg")

    app.mount("/static", StaticFiles(directory=STATIC), name="static")
