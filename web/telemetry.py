"""WebSocket fan-out of the bench's telemetry frames.

The bench thread overwrites one latest-value slot (``BenchService.telemetry``). One hub task
in the web event loop watches it, encodes each new frame to JSON once, and drops it into every
client's one-frame mailbox. Each client's sender awaits its mailbox and sends the newest
frame: a slow client simply skips frames, and never blocks the hub, other clients, or the
bench loop.

Telemetry needs no token, and every client is a task and a mailbox on the event loop that
also serves the e-stop: the hub serves at most ``max_clients`` at once (``bench serve
--max-telemetry-clients``, default ``MAX_TELEMETRY_CLIENTS``). One more is accepted and closed
at once with 1013 (try again later), the reason naming the limit; refusals are counted
(``/api/status`` ``web``) and logged rarely (``bench.engine.service_views.RefusalCount``). A client's slot
is given back however its connection ends: closed by the client, a client that stopped
reading (a frame not sent within ``send_timeout_s``), or an error.
"""
from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from typing import Any

from fastapi import WebSocket, WebSocketDisconnect

from seabench.bench.engine.service_views import RefusalCount

log = logging.getLogger(__name__)
#: telemetry WebSockets served at once: beyond them a flood of connections (no token needed)
#: would load the event loop that also serves the e-stop
MAX_TELEMETRY_CLIENTS = 32
#: a frame the socket does not take within this is a client that stopped reading (its TCP
#: buffers are full): it is closed, and its slot given back
SEND_TIMEOUT_S = 10.0
#: how long the close of a stalled client may wait for its socket (it may never drain)
CLOSE_TIMEOUT_S = 1.0
#: WebSocket close codes (RFC 6455 7.4.1; 1013 "try again later" as registered by IANA)
TRY_AGAIN_LATER = 1013
POLICY_VIOLATION = 1008
#: what ends a client's connection as a matter of course (it went away, or its socket did)
GONE = (WebSocketDisconnect, RuntimeError, ConnectionError)


class Mailbox:
    """The newest frame for one client (older ones are overwritten, i.e. dropped)."""

    def __init__(self) -> None:
        self.text: str | None = None
        self.dropped = 0
        self.ready = asyncio.Event()

    def offer(self, text: str) -> None:
        if self.ready.is_set():
            self.dropped += 1
        self.text = text
        self.ready.set()

    async def take(self) -> str:
        await self.ready.wait()
        self.ready.clear()
        return self.text or "{}"


class TelemetryHub:
    """Watches ``slot`` (``get() -> (seq, frame)``) every ``poll_s`` and fans frames out to at
    most ``max_clients`` WebSockets at once; ``send_timeout_s``: see ``SEND_TIMEOUT_S``."""

    def __init__(self, slot: Any, poll_s: float = 0.02, *,
                 max_clients: int = MAX_TELEMETRY_CLIENTS,
                 send_timeout_s: float = SEND_TIMEOUT_S):
        if max_clients < 1:
            raise ValueError(f"max_clients {max_clients}: want at least 1 telemetry client")
        self.slot = slot
        self.poll_s = poll_s
        self.max_clients = max_clients
        self.send_timeout_s = send_timeout_s
        self.clients: set[Mailbox] = set()
        self.frames = 0
        self.refusals = RefusalCount()  # refused as busy (closed with 1013), since the start
        self.stalled = 0   # clients closed because they stopped reading, since the start

    @property
    def refused(self) -> int:
        return self.refusals.count

    def counts(self) -> dict[str, int]:
        """Clients served now, the limit, and the refusals since the start (``/api/status``)."""
        return {"telemetry_clients": len(self.clients), "max_telemetry_clients": self.max_clients,
                "telemetry_refused": self.refused, "telemetry_stalled": self.stalled}

    async def run(self) -> None:
        last = 0
        while True:
            seq, frame = self.slot.get()
            if seq != last and frame is not None:
                last = seq
                self.frames += 1
                frame = {**frame, "seq": seq}
                text = json.dumps(frame, separators=(",", ":"), allow_nan=False, default=_plain)
                for box in self.clients:
                    box.offer(text)
            await asyncio.sleep(self.poll_s)

    async def serve(self, ws: WebSocket) -> None:
        """Accept one WebSocket (its Origin already checked) and send it frames until it
        closes; while ``max_clients`` are served, accept it and close it at once with 1013.
        The slot is taken before the first ``await`` (connections arriving together cannot
        all pass the check) and given back in ``finally``, however the connection ends."""
        if len(self.clients) >= self.max_clients:
            await self._refuse(ws)
            return
        box = Mailbox()
        self.clients.add(box)
        receiver: asyncio.Task | None = None
        take: asyncio.Task | None = None
        try:
            await ws.accept()
            receiver = asyncio.create_task(_drain(ws))
            while not receiver.done():
                take = asyncio.create_task(box.take())
                done, _ = await asyncio.wait({take, receiver}, return_when=asyncio.FIRST_COMPLETED)
                if take not in done:
                    break
                try:
                    async with asyncio.timeout(self.send_timeout_s):
                        await ws.send_text(take.result())
                except TimeoutError:
                    await self._stalled(ws)
                    break
        except GONE:
            pass
        finally:
            self.clients.discard(box)
            for task in (take, receiver):
                if task is not None:
                    task.cancel()

    async def _refuse(self, ws: WebSocket) -> None:
        """Accept and close at once with 1013 (try again later) naming the limit; counted, and
        logged rarely (``RefusalCount``). Holds no slot, no mailbox and no task."""
        served = len(self.clients)
        since = self.refusals.add()
        if since is not None:
            host = ws.client.host if ws.client else "?"
            log.warning("telemetry busy: refused a WebSocket from %s; %d refused since the last "
                        "such line, %d since start; %d clients connected, at most %d (bench "
                        "serve --max-telemetry-clients)", host, since, self.refused, served,
                        self.max_clients)
        try:
            await ws.accept()
            await ws.close(code=TRY_AGAIN_LATER, reason=f"busy: {served} telemetry clients "
                                                        f"connected (at most {self.max_clients})")
        except GONE:
            pass

    async def _stalled(self, ws: WebSocket) -> None:
        """A client whose socket took no frame for ``send_timeout_s``: closed (the close may
        never reach it, so it is not waited for beyond CLOSE_TIMEOUT_S), counted and logged
        (one line per client: each held its slot for that long first)."""
        self.stalled += 1
        host = ws.client.host if ws.client else "?"
        log.warning("telemetry client %s took no frame for %g s (not reading): closed, its "
                    "slot given back", host, self.send_timeout_s)
        with contextlib.suppress(*GONE, TimeoutError):
            async with asyncio.timeout(CLOSE_TIMEOUT_S):
                await ws.close(code=POLICY_VIOLATION,
                               reason=f"not reading: no frame taken for {self.send_timeout_s:g} s")


async def _drain(ws: WebSocket) -> None:
    """Read (and ignore) what the client sends, to notice when it goes away."""
    try:
        while True:
            msg = await ws.receive()
            if msg["type"] == "websocket.disconnect":
                return
    except GONE:
        return


def _plain(obj: Any) -> Any:
    try:
        return float(obj)
    except (TypeError, ValueError):
        return str(obj)
