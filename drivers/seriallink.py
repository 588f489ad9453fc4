"""The byte link: pymodbus 3.16.1's ``AsyncModbusSerialClient`` over pyserial.

    open_link("serial:///dev/ttyUSB0?baudrate=115200&parity=N&stopbits=2")
    open_link("serial:///dev/pts/7?stopbits=2&reconnect_delay=0.5")

The base ``Link`` owns the bus lock, the inter-frame silence, retries and statistics; this
class only moves one request and its reply. pymodbus quirks handled here (docs/devices.md,
"pymodbus 3.16.1"):

* its timeout is one client-wide value, so it is set per request from the device's
  ``timeout_s`` (plus the time the request itself takes on the wire); its own retries are off;
* it drops a reply whose CRC is wrong without a word and lets the request time out: a
  ``trace_packet`` hook checks the received bytes with our own ``rtu`` code, so such a reply
  counts as a bad frame and fails the try at once; a late reply of another unit ahead of the
  one awaited is skipped (by pymodbus too) and counted on the late device;
* it inserts no t3.5 and returns at once for ``no_response_expected`` (broadcast): the silence
  is the base ``Link``'s job, and a broadcast is waited out until it has left the wire;
* its serial transport defers every write to the next loop turn (``add_writer``: two
  ``epoll_ctl`` calls and an extra loop iteration, 0.05-0.1 ms per request on the bench PC);
  the transport of this link writes at once when its buffer is empty (``fast_write=0`` in the
  URL turns that off).

Nothing pymodbus returns or raises leaves this module.
"""
from __future__ import annotations

import asyncio
import logging
import os
import time
import types

import serial
from pymodbus import FramerType
from pymodbus.client import AsyncModbusSerialClient
from pymodbus.exceptions import ConnectionException, ModbusIOException
from pymodbus.transport.serialtransport import SerialTransport

from . import rtu
from .clock import sleep_until
from .errors import ConfigError, ConnectError
from .link import Link, NoReply, only_late_note
from .rtu import LineSettings, Request

log = logging.getLogger(__name__)

#: beyond the reply timeout, how long a pymodbus call may take before the link gives up on it
GUARD_S = 0.5


def _flag(value: str) -> bool:
    if value.lower() in ("1", "true", "yes", "on"):
        return True
    if value.lower() in ("0", "false", "no", "off"):
        return False
    raise ValueError(value)


#: URL options besides the line settings: name -> (parser, default).
_OPTIONS = {
    "reconnect_delay": (float, 0.5),      # s, first wait after the port vanished (USB unplug)
    "reconnect_delay_max": (float, 5.0),  # s, the wait doubles up to this
    "local_echo": (_flag, False),        # adapters that hear their own transmission
    "fast_write": (_flag, True),         # write at once instead of on the next loop turn
}


class _BadReply(Exception):
    """Internal: set on pymodbus' pending response when the trace hook rejects a reply."""


class SerialLink(Link):
    """``serial://PORT``: a real (or pseudo) serial port driven by pymodbus.

    ``port`` is anything pyserial's ``serial_for_url`` accepts (``/dev/ttyUSB0``, a pty, a
    ``/dev/serial/by-id/...`` path). Options: ``reconnect_delay`` and ``reconnect_delay_max``
    in seconds, ``local_echo`` for adapters that hear their own transmission, ``fast_write``
    (default on). Raises ``ConfigError`` for an unknown or malformed option.
    """

    def __init__(self, port: str, line: LineSettings, *, name: str | None = None,
                 **options: str | float | bool):
        super().__init__(name or port, line)
        self.port = port
        unknown = sorted(set(options) - set(_OPTIONS))
        if unknown:
            raise ConfigError(f"serial link {port}: unknown option(s) {', '.join(unknown)} "
                              f"(allowed: {', '.join(_OPTIONS)})", field="port")
        self.options: dict[str, float | bool] = {}
        for key, (parse, default) in _OPTIONS.items():
            raw = options.get(key, default)
            try:
                self.options[key] = parse(raw) if isinstance(raw, str) else raw
            except ValueError:
                raise ConfigError(f"serial link {port}: option {key}={raw!r} is not valid",
                                  field="port") from None
        self._client: AsyncModbusSerialClient | None = None
        self._pending: Request | None = None   # request whose reply the trace hook checks
        self._bad: str | None = None           # why the trace hook rejected the reply
        self._rx = b""                         # what pymodbus held when we last looked
        self._late_seen: set[bytes] = set()    # late frames of other units counted this try
        # Host-side timing of the last exchange (time.monotonic() s, the loop clock): call,
        # request handed to the OS, last reply bytes received, values returned. For bench perf.
        self.t_call_s = self.t_sent_s = self.t_reply_s = self.t_done_s = 0.0

    # -- lifecycle ----------------------------------------------------------------------
    async def open(self) -> None:
        """Open the port. Raises ``ConnectError`` naming the bus and the port if it cannot."""
        if self._client is not None:
            return
        await super().open()
        timeout_s = max((ch.settings.timeout_s for ch in self.channels.values()), default=0.05)
        client = AsyncModbusSerialClient(
            self.port, framer=FramerType.RTU, baudrate=self.line.baudrate,
            bytesize=self.line.bytesize, parity=self.line.parity, stopbits=self.line.stopbits,
            handle_local_echo=bool(self.options["local_echo"]), name=self.name,
            reconnect_delay=float(self.options["reconnect_delay"]),
            reconnect_delay_max=float(self.options["reconnect_delay_max"]),
            timeout=timeout_s,   # replaced per request, see _exchange
            retries=0,           # the base Link retries, and counts them
            trace_packet=self._trace_packet, trace_connect=self._on_connect)
        self._client = client
        if not await client.connect():
            self._client = None
            client.close()
            raise ConnectError(
                f"bus {self.name}: cannot open serial port {self.port}: {_why(self.port)}")
        self._on_connect(True)

    async def close(self) -> None:
        """Close the port (and stop pymodbus' reconnect task). Idempotent."""
        client, self._client = self._client, None
        if client is not None:
            client.close()

    # -- one request --------------------------------------------------------------------
    async def _exchange(self, req: Request, timeout_s: float, expect_reply: bool) -> list[int]:
        client = self._client
        if client is None:
            raise RuntimeError(f"link {self.name} is not open")
        t0 = asyncio.get_running_loop().time()
        self.t_call_s = time.monotonic()
        wire_s = self.line.frame_s(rtu.request_size(req.function, req.count))
        # pymodbus times out from when it queued the request; ours runs from its last byte.
        client.ctx.comm_params.timeout_connect = timeout_s + wire_s
        self._pending, self._bad, self._rx = (req if expect_reply else None), None, b""
        self._late_seen.clear()
        try:
            # pymodbus enforces the timeout itself; the guard only bounds a wedged client
            # (a reconnect loop, a lost future), so that no transaction outlives its bus.
            # asyncio.timeout, not wait_for: on Python 3.11 wait_for drops a cancellation
            # that arrives as the call completes, and a task that was told to stop polls on.
            async with asyncio.timeout(timeout_s + wire_s + GUARD_S):
                reply = await _call(client, req, not expect_reply)
            _cancel_if_swallowed()
        except asyncio.TimeoutError:
            raise NoReply(f"pymodbus did not return within "
                          f"{(timeout_s + wire_s + GUARD_S) * 1e3:.0f} ms") from None
        except _BadReply:
            raise rtu.FrameError(self._bad) from None
        except ConnectionException:   # the port vanished (USB unplug); pymodbus reconnects
            raise NoReply(f"serial port {self.port} not open, reconnecting") from None
        except ModbusIOException:
            if self._bad:   # rejected after pymodbus gave up waiting (fast path not taken)
                raise rtu.FrameError(self._bad) from None
            if self._rx:    # bytes came, but never a whole frame (e.g. a corrupted length)
                raise rtu.FrameError(f"incomplete reply {self._rx.hex(' ')}") from None
            raise NoReply(only_late_note(f[0] for f in self._late_seen)) from None
        finally:
            self._pending = None
        if not expect_reply:   # broadcast: pymodbus returned as soon as it queued the frame
            await sleep_until(t0 + wire_s)
            return []
        values = _translate(req, reply)
        self.t_done_s = time.monotonic()
        return values

    def _on_connect(self, connected: bool) -> None:
        """pymodbus hook, called when the port is lost and after every reconnect (a new
        transport each time). A reopen counts in ``reopens``: the devices behind it may
        have been power-cycled with it, and are re-commissioned before any cyclic write."""
        client = self._client
        if not connected:
            if client is not None:   # not our own close()
                log.warning("bus %s: serial port %s lost; pymodbus reconnects", self.name,
                            self.port)
                self._port_lost()
            return
        self._port_back()
        if client is None or not self.options["fast_write"]:
            return
        transport = client.ctx.transport
        if isinstance(transport, SerialTransport) and "write" not in vars(transport):
            transport.write = types.MethodType(_write_now, transport)  # type: ignore[method-assign]

    def _trace_packet(self, sending: bool, data: bytes) -> bytes:
        """pymodbus hook, called with the bytes sent and with its whole receive buffer.

        Rejects what pymodbus would drop silently (bad CRC) and fails the pending request at
        once instead of letting it run into the timeout. A whole frame from another unit
        ahead of the reply is a late reply to an earlier, timed-out request (RS-485 has no
        transaction id): it is counted on the late device and skipped, as pymodbus' framer
        skips it, and the wait goes on for the reply of the unit asked. Failing the try on
        it instead puts the bus out of step: the retry's reply then arrives late in turn, and
        one slow device takes its neighbours on the bus down with it.
        """
        if sending:
            self.t_sent_s = time.monotonic()
            return data
        self.t_reply_s = time.monotonic()
        req = self._pending
        if req is None or self._bad is not None:
            return data
        start = 0
        while True:
            self._rx = data[start:]
            n = rtu.expected_response_length(self._rx)
            if n is None or len(self._rx) < n:
                return data
            frame = data[start:start + n]
            if not rtu.check_crc(frame):
                self._bad = f"CRC mismatch in {frame.hex(' ')}"
                break
            if frame[0] == req.unit:
                if frame[1] & 0x7F != req.function:
                    self._bad = (f"reply with function 0x{frame[1]:02x} to a request with "
                                 f"function 0x{req.function:02x} (a late reply of unit "
                                 f"{req.unit}?)")
                    break
                return data
            if frame not in self._late_seen:   # the hook sees a buffer again as it grows
                self._late_seen.add(frame)
                self._late_reply(frame[0])
                log.debug("bus %s: late reply from unit %d skipped while waiting for unit %d",
                          self.name, frame[0], req.unit)
            start += n
        log.debug("bus %s: %s", self.name, self._bad)
        assert self._client is not None
        # pymodbus 3.16.1 awaits ctx.response_future; failing it ends the try now. Were the
        # attribute to move, the try would still end, as a timeout later reclassified.
        future = getattr(self._client.ctx, "response_future", None)
        if future is not None and not future.done():
            future.set_exception(_BadReply())
        return data


def _cancel_if_swallowed() -> None:
    """Re-raise a cancellation that pymodbus' own ``asyncio.wait_for`` swallowed (Python 3.11
    returns the reply when the cancellation and the reply arrive together, and only the task's
    ``cancelling()`` count remembers it)."""
    task = asyncio.current_task()
    if task is not None and task.cancelling():
        raise asyncio.CancelledError()


def _call(client: AsyncModbusSerialClient, req: Request, no_reply: bool):
    """The pymodbus call for ``req`` (a coroutine)."""
    fc, kw = req.function, {"device_id": req.unit, "no_response_expected": no_reply}
    if fc == rtu.READ_HOLDING:
        return client.read_holding_registers(req.address, count=req.count, **kw)
    if fc == rtu.READ_INPUT:
        return client.read_input_registers(req.address, count=req.count, **kw)
    if fc == rtu.WRITE_SINGLE:
        return client.write_register(req.address, req.values[0], **kw)
    if fc == rtu.WRITE_MULTIPLE:
        return client.write_registers(req.address, list(req.values), **kw)
    raise ValueError(f"function 0x{fc:02X} not supported by the serial link")


def _translate(req: Request, reply: object) -> list[int]:
    """pymodbus response -> register values. Raises ``rtu.ExceptionResponse`` for an
    exception reply and ``rtu.FrameError`` for a reply that does not answer ``req``."""
    fc = getattr(reply, "function_code", None)
    if fc == req.function | 0x80:
        raise rtu.ExceptionResponse(reply.exception_code, req.function)  # type: ignore[attr-defined]
    if fc != req.function:
        raise rtu.FrameError(f"reply {type(reply).__name__} to function 0x{req.function:02X}")
    registers = list(reply.registers)  # type: ignore[attr-defined]
    if req.function in (rtu.READ_HOLDING, rtu.READ_INPUT):
        if len(registers) != req.count:
            raise rtu.FrameError(f"read reply with {len(registers)} words, expected {req.count}")
        return registers
    address = reply.address  # type: ignore[attr-defined]
    echo = registers[0] if req.function == rtu.WRITE_SINGLE else reply.count  # type: ignore[attr-defined]
    expected = req.values[0] if req.function == rtu.WRITE_SINGLE else req.count
    if address != req.address or echo != expected:
        raise rtu.FrameError("write reply does not echo the request")
    return []


def _write_now(transport: SerialTransport, data: bytes) -> None:
    """``SerialTransport.write`` that writes at once when nothing is queued (non-blocking:
    pymodbus opens the port with ``write_timeout=0``); what is left is queued as before."""
    if transport.intern_write_buffer or transport.sync_serial is None:
        SerialTransport.write(transport, data)
        return
    try:
        n = transport.sync_serial.write(data) or 0
    except serial.SerialException as exc:
        transport.close(exc=exc)
        return
    if n < len(data):
        SerialTransport.write(transport, data[n:])


def _why(port: str) -> str:
    """pymodbus swallows the reason a port did not open; ask pyserial for it, asking for the
    exclusive lock pymodbus asks for (taken before the port's settings are touched: a port
    another session holds keeps its line settings)."""
    try:
        serial.serial_for_url(port, exclusive=True).close()
    except serial.SerialException as err:
        if "exclusively lock" in str(err):
            return (f"in use by another process{_holders(port)}: another bench session, or "
                    f"another program, has it open (one session per port)")
        return str(err)
    except (OSError, ValueError) as err:
        return str(err)
    return "it opens now, so the failure was transient"


def _holders(port: str, most: int = 3) -> str:
    """' (pid N: command, ...)' for the processes that have ``port`` open, from /proc
    ('' where that cannot be read)."""
    try:
        target = os.path.realpath(port)
        found = []
        for pid in sorted(p for p in os.listdir("/proc") if p.isdigit()):
            try:
                fds = os.listdir(f"/proc/{pid}/fd")
                if not any(os.path.realpath(f"/proc/{pid}/fd/{fd}") == target for fd in fds):
                    continue
                with open(f"/proc/{pid}/cmdline", "rb") as f:
                    cmd = f.read().replace(b"\0", b" ").decode(errors="replace").strip()
            except OSError:
                continue
            found.append(f"pid {pid}: {cmd[:60]}")
            if len(found) == most:
                break
    except OSError:
        return ""
    return f" ({'; '.join(found)})" if found else ""
