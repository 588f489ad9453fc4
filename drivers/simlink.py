"""The in-process link: Modbus RTU frames handed to a simulated bus without any OS port.

The simulated bus (in ``sim``) registers itself here as a ``FrameEndpoint`` under its name;
``sim://NAME`` finds it. Frames are real RTU bytes (CRC included), and the endpoint says when
the reply's last byte would arrive on the wire, so on a virtual-time loop the bus timing is the
same as on a byte link, only faster than real time.
"""
from __future__ import annotations

import asyncio
from typing import NamedTuple, Protocol

from . import rtu
from .clock import sleep_until
from .errors import ConfigError
from .link import Link, NoReply, only_late_note
from .rtu import LineSettings, Request


class FrameEndpoint(Protocol):
    """What a simulated bus offers the in-process link."""

    line: LineSettings

    def exchange(self, adu: bytes, t_start_s: float) -> "Exchange":
        """Handle one request ADU whose first byte goes on the wire at ``t_start_s``."""


class Exchange(NamedTuple):
    """What happened on the simulated wire: when the request ended, and the reply (None when
    no device answered) with the time its last byte arrives."""

    t_request_end_s: float
    reply: bytes | None = None
    t_reply_end_s: float | None = None


_ENDPOINTS: dict[str, FrameEndpoint] = {}


def register_endpoint(name: str, endpoint: FrameEndpoint) -> None:
    _ENDPOINTS[name] = endpoint


def unregister_endpoint(name: str, endpoint: FrameEndpoint | None = None) -> None:
    if endpoint is None or _ENDPOINTS.get(name) is endpoint:
        _ENDPOINTS.pop(name, None)


def endpoint_names() -> list[str]:
    return sorted(_ENDPOINTS)


class SimLink(Link):
    """``sim://NAME``: the in-process link to the simulated bus NAME."""

    def __init__(self, bus: str, line: LineSettings, *, name: str | None = None):
        super().__init__(name or bus, line)
        self.bus = bus
        self._endpoint: FrameEndpoint | None = None

    async def open(self) -> None:
        await super().open()
        try:
            self._endpoint = _ENDPOINTS[self.bus]
        except KeyError:
            raise ConfigError(f"no simulated bus {self.bus!r} (have: "
                              f"{', '.join(endpoint_names()) or 'none'})", field="port") from None

    async def close(self) -> None:
        self._endpoint = None

    async def _exchange(self, req: Request, timeout_s: float, expect_reply: bool) -> list[int]:
        if self._endpoint is None:
            raise RuntimeError(f"link {self.name} is not open")
        loop = asyncio.get_running_loop()
        adu = rtu.encode_request(req)
        t0 = loop.time()
        ex = self._endpoint.exchange(adu, t0)
        t_sent = ex.t_request_end_s
        if not expect_reply:
            await sleep_until(t_sent)
            return []
        if ex.reply is None or ex.t_reply_end_s is None or ex.t_reply_end_s > t_sent + timeout_s:
            await sleep_until(t_sent + timeout_s)
            raise NoReply()
        if ex.reply[0] != req.unit and rtu.check_crc(ex.reply):   # as on the serial link
            self._late_reply(ex.reply[0])
            await sleep_until(t_sent + timeout_s)
            raise NoReply(only_late_note([ex.reply[0]]))
        await sleep_until(ex.t_reply_end_s)
        return rtu.decode_response(req, ex.reply)
