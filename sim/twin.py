"""Base class of a simulated Modbus device.

A twin holds a register image built from the device's manual (``sim.manuals``, never from its
driver's map), answers requests the way the real device does (including its quirks), reacts
to writes in ``on_write`` and advances its physics in ``step(dt)``.
"""
from __future__ import annotations

import dataclasses
from collections import deque
from collections.abc import Mapping
from typing import Any, Callable, TypeVar

from seabench.drivers import rtu
from seabench.drivers.registers import Reg
from seabench.drivers.rtu import LineSettings, Request

#: requests a twin remembers (for tests and diagnosis); bounded so an hours-long simulated
#: session does not grow without end
LOG_REQUESTS = 1000

_Setup = TypeVar("_Setup")


def setup_of(cls: type[_Setup], options: Any) -> _Setup:
    """A twin's own setup dataclass ``cls`` from configured values: ``options`` may be an
    instance of ``cls``, None (the manual's defaults), a mapping, or any object with
    attributes of the field names (a device's ``[devices.options]`` as bench.config parsed
    it), so a twin never needs its driver's option classes. Fields ``options`` lacks keep
    their defaults."""
    if options is None:
        return cls()
    if isinstance(options, cls):
        return options
    names = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
    if isinstance(options, Mapping):
        values = {n: options[n] for n in names if n in options}
    else:
        values = {n: getattr(options, n) for n in names if hasattr(options, n)}
    return cls(**values)


#: per register, what ``Twin.set`` needs of it, looked up once: the twins set a dozen
#: registers at every poll (keyed by identity; the register itself is kept to check it)
_CODECS: dict[int, tuple] = {}


def _codec(reg: Reg) -> tuple:
    c = _CODECS.get(id(reg))
    if c is None or c[0] is not reg:
        if len(_CODECS) > 4096:         # registers made on the fly: stay bounded
            _CODECS.clear()
        lo, hi = reg.raw_range()
        c = _CODECS[id(reg)] = (reg, reg.function == rtu.READ_INPUT, reg.address, reg.offset,
                                reg.scale, reg.is_float, lo, hi, reg.words,
                                reg.word_order == "little")
    return c


ILLEGAL_FUNCTION = 1
ILLEGAL_ADDRESS = 2
ILLEGAL_VALUE = 3
DEVICE_FAILURE = 4


class Twin:
    """A simulated Modbus RTU server device on a ``SimBus``."""

    kind = "generic"

    def __init__(self, unit: int, *, name: str = "", line: LineSettings | None = None,
                 max_read_words: int = rtu.MAX_READ_WORDS,
                 max_write_words: int = rtu.MAX_WRITE_WORDS,
                 silence_s: float = 0.0, response_delay_s: float = 0.0,
                 writable_any: bool = False):
        self.unit = unit
        self.name = name or f"{self.kind}@{unit}"
        self.line = line                    # None: talks whatever the bus talks
        self.max_read_words = max_read_words
        self.max_write_words = max_write_words
        self.silence_s = silence_s          # idle the device needs before a request
        self.response_delay_s = response_delay_s
        self.writable_any = writable_any
        self.silent = False                 # powered off / unplugged: never answers
        self.forced_exception: int | None = None  # answer every request with this code
        self.holding: dict[int, int] = {}
        self.input: dict[int, int] = {}
        self.writable: set[int] = set()
        self.requests = 0
        self.log: deque[Request] = deque(maxlen=LOG_REQUESTS)  # what the bus delivered
        #: the time up to which the frames on this device's wire have reached it (its bus's
        #: ``heard_until_s``; None: at once)
        self.heard_until: Callable[[], float | None] = lambda: None

    # -- register image -----------------------------------------------------------------
    def bank(self, function: int) -> dict[int, int]:
        return self.input if function == rtu.READ_INPUT else self.holding

    def define(self, reg: Reg, value: float = 0) -> None:
        """Add ``reg`` to the image with an engineering value."""
        bank = self.bank(reg.function)
        for i in range(reg.words):
            bank.setdefault(reg.address + i, 0)
            if reg.writable:
                self.writable.add(reg.address + i)
        self.set(reg, value)

    def get(self, reg: Reg) -> float | int:
        bank = self.bank(reg.function)
        return reg.decode([bank[reg.address + i] for i in range(reg.words)])

    def set(self, reg: Reg, value: float) -> None:
        """Set an engineering value, bypassing write protection (the physics side)."""
        _, is_input, address, offset, scale, is_float, lo, hi, words, little = _codec(reg)
        raw = (value - offset) / scale
        bank = self.input if is_input else self.holding
        if is_float:
            for i, w in enumerate(reg.raw_to_words(raw)):
                bank[address + i] = w
            return
        raw = int(min(max(round(raw), lo), hi))
        # the integer types' words, as Reg.raw_to_words packs them (two's complement)
        if words == 1:
            bank[address] = raw & 0xFFFF
        elif little:
            bank[address], bank[address + 1] = raw & 0xFFFF, (raw >> 16) & 0xFFFF
        else:
            bank[address], bank[address + 1] = (raw >> 16) & 0xFFFF, raw & 0xFFFF

    # -- behaviour hooks ----------------------------------------------------------------
    def accepts(self, unit: int) -> bool:
        """Whether a request addressed to ``unit`` is for this device."""
        return unit == self.unit

    def on_read(self, function: int, address: int, count: int) -> int | None:
        """Called before a read is served; may return an exception code."""
        return None

    def on_write(self, address: int, values: tuple[int, ...]) -> int | None:
        """Called after words are stored; may return an exception code (the words are then
        restored). Override to react to commands."""
        return None

    def step(self, dt: float) -> None:
        """Advance the device's physics by ``dt`` seconds."""

    def power_cycle(self) -> None:
        """Power off and on. A device that keeps nothing in RAM comes back as it was."""

    # -- request handling ---------------------------------------------------------------
    def receive(self, req: Request) -> bytes | None:
        """A request from the bus: remembered in ``log``, then served by ``handle`` (or, with
        an injected ``forced_exception``, refused before the device acts on it)."""
        self.log.append(req)
        if self.forced_exception is not None:
            self.requests += 1
            return None if req.unit == 0 else rtu.encode_exception(
                self.unit, req.function, self.forced_exception)
        return self.handle(req)

    def handle(self, req: Request) -> bytes | None:
        """Serve one request; returns the reply ADU (None for a broadcast)."""
        self.requests += 1
        reply_unit = self.unit
        code = self._serve(req)
        if req.unit == 0:
            return None
        if isinstance(code, int):
            return rtu.encode_exception(reply_unit, req.function, code)
        return code

    def _serve(self, req: Request) -> bytes | int:
        fc = req.function
        if fc in (rtu.READ_HOLDING, rtu.READ_INPUT):
            if not 1 <= req.count <= self.max_read_words:
                return ILLEGAL_VALUE
            bank = self.bank(fc)
            addrs = range(req.address, req.address + req.count)
            if not all(map(bank.__contains__, addrs)):
                return ILLEGAL_ADDRESS
            err = self.on_read(fc, req.address, req.count)
            if err:
                return err
            return rtu.encode_read_response(self.unit, fc, list(map(bank.__getitem__, addrs)))
        if fc in (rtu.WRITE_SINGLE, rtu.WRITE_MULTIPLE):
            if fc == rtu.WRITE_MULTIPLE and not 1 <= req.count <= self.max_write_words:
                return ILLEGAL_VALUE
            addrs = range(req.address, req.address + req.count)
            if not all(map(self.holding.__contains__, addrs)):
                return ILLEGAL_ADDRESS
            if not self.writable_any and not all(map(self.writable.__contains__, addrs)):
                return ILLEGAL_ADDRESS
            before = {a: self.holding[a] for a in addrs}
            for a, v in zip(addrs, req.values):
                self.holding[a] = v
            err = self.on_write(req.address, req.values)
            if err:
                self.holding.update(before)
                return err
            echo = req.values[0] if fc == rtu.WRITE_SINGLE else req.count
            return rtu.encode_write_response(self.unit, fc, req.address, echo)
        return ILLEGAL_FUNCTION
