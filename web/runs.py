"""Recorded runs: the catalog list, one run's manifest and events, CSV and report downloads."""
from __future__ import annotations

import dataclasses
import json
import re
import shutil
import tempfile
import threading
import weakref
from pathlib import Path
from typing import Any, Callable

import anyio
import anyio.to_thread
from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import FileResponse
from starlette.types import Receive, Scope, Send

from seabench.bench.store.catalog import Catalog
from seabench.bench.store.exports import export_csv
from seabench.bench.store.run_record import METRICS_FILE
from seabench.bench.store.runread import RecordingError, RunReader, resolve_run

from .models import Invalid, Problem, RunRow

router = APIRouter(tags=["runs"])
MISSING = {404: {"model": Problem, "description": "no such run (or it has no report yet)"},
           422: {"model": Invalid, "description": "a parameter that fails its schema"}}
CSV = {**MISSING, 200: {"description": "the samples as CSV", "content": {"text/csv": {}}},
       503: {"model": Problem, "description": "busy: as many CSV exports as allowed at once "
                                              "are running (try again shortly)"}}
HTML = {**MISSING, 200: {"description": "the HTML report", "content": {"text/html": {}}}}
RUN_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.:-]{0,127}$")
#: CSV exports converting at once: each holds a pool thread for seconds (an 18 MB file for a
#: 30-minute run); unbounded, 45 of them took the whole pool and the e-stop waited 80 s
MAX_EXPORTS = 4


def export_slots() -> threading.BoundedSemaphore:
    """The app's CSV export slots (``app.state.exports``, made by ``create_app``)."""
    return threading.BoundedSemaphore(MAX_EXPORTS)


class TempFileResponse(FileResponse):
    """A file in a temporary folder of its own, sent, then removed with that folder however
    the reply ends: sent in full, the client gone part-way, an error, or cancelled. Starlette
    runs a response's ``background`` only once ``__call__`` has returned: under uvicorn (ASGI
    2.3) it does after a client went away, but not after an error, a send that raises (a
    server on ASGI 2.4 for a gone client) or a cancellation (the server stopping with a
    download in flight: uvicorn waits for a client that stopped reading until a second
    Ctrl-C, then the task is cancelled), and the folder, with its possibly large file, stayed
    in the temp folder for good. A response never sent at all (dropped, or the process
    exiting first) is cleaned up by its ``weakref.finalize`` (at garbage collection or exit)."""

    def __init__(self, path: Path, folder: Path, **kwargs: Any):
        super().__init__(path, **kwargs)
        self.remove = weakref.finalize(self, shutil.rmtree, folder, ignore_errors=True)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        try:
            await super().__call__(scope, receive, send)
        finally:
            await _removed(self.remove)


async def _removed(remove: Callable[[], Any]) -> None:
    """``remove()`` in a worker thread (unlinking a large file must not hold the event loop
    that serves the e-stop), shielded from a cancellation; a cancellation that reaches it
    anyway (``Task.cancel``) gets it here and now. ``remove`` runs once however often it is
    called (a ``weakref.finalize``)."""
    try:
        with anyio.CancelScope(shield=True):
            await anyio.to_thread.run_sync(remove)
    except BaseException:
        remove()
        raise


def _runs_dir(request: Request) -> Path:
    return Path(request.app.state.service.runs_dir)


def _links(run_id: str, run_dir: Path | None) -> dict[str, str]:
    links = {"self": f"/api/runs/{run_id}", "csv": f"/api/runs/{run_id}/csv"}
    if run_dir is not None and (run_dir / "report.html").is_file():
        links["report"] = f"/api/runs/{run_id}/report"
    return links


def _run_dir(request: Request, run_id: str) -> Path:
    if not RUN_ID.match(run_id) or ".." in run_id:
        raise HTTPException(404, f"no run {run_id!r}")
    root = _runs_dir(request)
    try:
        path = resolve_run(run_id, root)
    except RecordingError as err:
        raise HTTPException(404, str(err)) from None
    if path.resolve().parent != root.resolve():
        raise HTTPException(404, f"no run {run_id!r}")
    return path


@router.get("/api/runs", response_model=list[RunRow])
def list_runs(request: Request, limit: int = 200):
    """Recorded runs from the catalog, newest first, with their download links."""
    rows = Catalog(_runs_dir(request)).runs()[::-1][:max(1, min(limit, 5000))]
    return [{**dataclasses.asdict(r), "links": _links(r.run_id, Path(r.path))} for r in rows]


@router.get("/api/runs/{run_id}", responses=MISSING)
def get_run(run_id: str, request: Request):
    """One run: its catalog summary, manifest (without the config text), channels, events,
    and its metrics (``metrics.json``: tracking and fidelity; null until the run completed)."""
    run_dir = _run_dir(request, run_id)
    try:
        with RunReader(run_dir) as run:
            summary, events = run.summary(), run.events()
            manifest, channels = dict(run.manifest), run.channels
    except RecordingError as err:
        raise HTTPException(404, str(err)) from None
    manifest.pop("config_text", None)
    try:
        metrics = json.loads((run_dir / METRICS_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        metrics = None
    return {"summary": dataclasses.asdict(summary), "manifest": manifest, "channels": channels,
            "events": [dataclasses.asdict(e) for e in events[-1000:]],
            "metrics": metrics, "links": _links(summary.run_id, run_dir)}


@router.get("/api/runs/{run_id}/csv", response_class=FileResponse, responses=CSV)
def run_csv(run_id: str, request: Request):
    """The run's samples as CSV (``seq,t_s,<channels>``, as ``bench runs export``); 503
    while ``MAX_EXPORTS`` exports are converting. The slot is held while the file is written,
    not while it is sent: a client that never reads the reply cannot keep one. The file is
    written to a ``seabench-csv-*`` temporary folder, removed however the reply ends
    (``TempFileResponse``)."""
    run_dir = _run_dir(request, run_id)
    slots = request.app.state.exports
    if not slots.acquire(blocking=False):
        refusals = request.app.state.refusals
        refusals.refused(refusals.csv_busy, f"CSV exports as busy (at most {MAX_EXPORTS} at "
                                            f"once, 503)", request.client.host
                         if request.client else "?")
        raise HTTPException(503, f"busy: {MAX_EXPORTS} CSV exports running (at most "
                                 f"{MAX_EXPORTS} at once); try again shortly",
                            headers={"Retry-After": "5"})
    tmp: Path | None = None
    try:
        tmp = Path(tempfile.mkdtemp(prefix="seabench-csv-"))
        out = tmp / f"{run_dir.name}.csv"
        with RunReader(run_dir) as run:
            export_csv(run, out)
        return TempFileResponse(out, tmp, media_type="text/csv", filename=out.name)
    except BaseException as err:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(err, RecordingError):
            raise HTTPException(404, str(err)) from None
        raise
    finally:
        slots.release()


@router.get("/api/runs/{run_id}/report", response_class=FileResponse, responses=HTML)
def run_report(run_id: str, request: Request):
    """The run's HTML report (``bench report RUN`` writes ``runs/<id>/report.html``)."""
    report = _run_dir(request, run_id) / "report.html"
    if not report.is_file():
        raise HTTPException(404, f"run {run_id} has no report yet (bench report {run_id})")
    return FileResponse(report, media_type="text/html")
