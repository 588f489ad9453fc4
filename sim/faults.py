"""Faults injected into a simulated bench from outside, kept in one place.

The same ``FaultBoard`` serves the in-process bench (``SimulatedBench.fault``, for tests) and
``bench sim serve`` (its control socket, driven by ``bench sim fault``). Each action works
through a hook the twins and buses already have, so a fault looks on the wire exactly as the
real one would:

    silent [for_s]       the device stops answering (``Twin.silent``)
    crc-errors rate      that fraction of its replies has a bad CRC (``SimBus.manipulator``)
    delay ms             its replies come ``ms`` later (``Twin.response_delay_s``)
    exception code       it refuses every request with Modbus exception ``code``
    alarm ALnnn          an ASD-B2 raises that alarm (``AsdB2Twin.inject_alarm``)
    power-cycle          the device comes back in its power-on state (``power_cycle``)
    unplug [for_s]       (a bus) its port vanishes: every request is lost, the twins live on
    clear                remove every injected fault of a device, a bus, or ``all``

Timed faults end on the twins' clock (the world's time: simulated time in-process, monotonic
time in ``bench sim serve``). The RNG behind ``crc-errors`` is seeded, so a run repeats.
"""
from __future__ import annotations

import math
import random
from dataclasses import dataclass
from typing import Any, Callable

from .bus import SimBus
from .twin import Twin

DEVICE_ACTIONS = ("silent", "crc-errors", "delay", "exception", "alarm", "power-cycle", "clear")
BUS_ACTIONS = ("unplug", "clear")
#: every action, once (``status`` reports what is injected)
ACTIONS = tuple(dict.fromkeys(DEVICE_ACTIONS + BUS_ACTIONS + ("status",)))
#: ``(bus name, plugged)``: called outside the world's lock when a bus is unplugged or back
UnplugHook = Callable[[str, bool], None]


class FaultError(ValueError):
    """A fault request names an unknown device, action or value; the message says what exists."""


@dataclass
class Timed:
    """A fault that lasts ``for_s`` (inf: until cleared); ``until_s`` is set on the twins'
    clock, at the first moment that clock is known."""

    for_s: float
    until_s: float | None = None

    def remaining_s(self, now_s: float | None) -> float | None:
        if math.isinf(self.for_s):
            return None
        if self.until_s is None or now_s is None:
            return self.for_s
        return max(0.0, self.until_s - now_s)


@dataclass
class Injected:
    """Every fault injected into one device."""

    silent: Timed | None = None
    crc_rate: float = 0.0
    delay_s: float = 0.0
    exception: int | None = None

    def as_dict(self, now_s: float | None) -> dict[str, Any]:
        out: dict[str, Any] = {}
        if self.silent is not None:
            out["silent"] = {"remaining_s": self.silent.remaining_s(now_s)}
        if self.crc_rate:
            out["crc_errors"] = self.crc_rate
        if self.delay_s:
            out["delay_ms"] = self.delay_s * 1e3
        if self.exception is not None:
            out["exception"] = self.exception
        return out


class FaultBoard:
    """The faults injected into ``buses`` and their ``twins`` (device name -> twin)."""

    def __init__(self, buses: dict[str, SimBus], twins: dict[str, Twin], *,
                 clock: Callable[[], float | None], seed: int = 0):
        self.buses = buses
        self.twins = twins
        self.clock = clock
        self.on_unplug: UnplugHook | None = None
        self.rng = random.Random(seed)
        self.devices: dict[str, Injected] = {}
        self.unplugged: dict[str, Timed] = {}
        self._bus_of = {name: bus for bus in buses.values() for name, tw in twins.items()
                        if tw in bus.devices}
        self._base_delay_s = {name: tw.response_delay_s for name, tw in twins.items()}
        for world in {id(b.world): b.world for b in buses.values()}.values():
            world.on_advance(self.expire)

    # -- the actions --------------------------------------------------------------------
    def apply(self, target: str, action: str, *, for_s: float | None = None,
              rate: float | None = None, ms: float | None = None, code: int | None = None,
              alarm: str | int | None = None) -> dict[str, Any]:
        """Inject ``action`` into device (or bus) ``target``; returns ``status()``.

        Raises ``FaultError`` naming the target, the action and what is allowed."""
        if action == "status":
            return self.status()
        if action not in ACTIONS:
            raise FaultError(f"{target}: {action}: unknown action (allowed: {', '.join(ACTIONS)})")
        if action == "clear":
            self.clear(target)
            return self.status()
        if action == "unplug":
            self._unplug(self._bus(target, action), _duration(target, action, for_s))
            return self.status()
        twin = self._twin(target, action)
        with self._bus_of[target].world.lock:
            self._apply_device(target, twin, action, for_s, rate, ms, code, alarm)
        return self.status()

    def _apply_device(self, name: str, twin: Twin, action: str, for_s, rate, ms, code,
                      alarm) -> None:
        faults = self.devices.setdefault(name, Injected())
        if action == "silent":
            faults.silent = Timed(_duration(name, action, for_s))
            self._start(faults.silent)
            twin.silent = True
        elif action == "crc-errors":
            faults.crc_rate = _number(name, action, "rate", rate, 0.0, 1.0)
            self._install_crc_hook(self._bus_of[name])
        elif action == "delay":
            faults.delay_s = _number(name, action, "ms", ms, 0.0, 10_000.0) / 1e3
            twin.response_delay_s = self._base_delay_s[name] + faults.delay_s
        elif action == "exception":
            faults.exception = int(_number(name, action, "code", code, 1, 255, integer=True))
            twin.forced_exception = faults.exception
        elif action == "alarm":
            if not hasattr(twin, "inject_alarm"):
                raise FaultError(f"{name}: alarm: only an ASD-B2 drive has alarms "
                                 f"({name} is a {twin.kind})")
            twin.inject_alarm(_alarm_number(name, alarm))
        else:  # power-cycle
            twin.power_cycle()

    def clear(self, target: str = "all") -> None:
        """Remove every fault injected into device or bus ``target`` (``all``: everywhere)."""
        if target == "all":
            names, buses = list(self.devices), list(self.unplugged)
        elif target in self.twins:
            names, buses = [target], []
        elif target in self.buses:
            names, buses = [], [target]
        else:
            raise FaultError(f"{target}: clear: no such device or bus ({self._known()}, all)")
        for name in names:
            with self._bus_of[name].world.lock:
                self._restore(name)
        for bus in buses:
            self._plug(bus)

    def _restore(self, name: str) -> None:
        faults = self.devices.pop(name, None)
        if faults is None:
            return
        twin = self.twins[name]
        if faults.silent is not None:
            twin.silent = False
        twin.response_delay_s = self._base_delay_s[name]
        twin.forced_exception = None

    # -- time ---------------------------------------------------------------------------
    def expire(self, now_s: float) -> None:
        """End the timed faults that are due at ``now_s`` on the twins' clock (called after
        every advance of their world, and by ``bench sim serve``'s ticker)."""
        for name, faults in list(self.devices.items()):
            s = faults.silent
            if s is not None:
                if s.until_s is None:
                    s.until_s = now_s + s.for_s
                elif now_s >= s.until_s:
                    faults.silent = None
                    self.twins[name].silent = False
        for bus, t in list(self.unplugged.items()):
            if t.until_s is None:
                t.until_s = now_s + t.for_s
            elif now_s >= t.until_s:
                self._plug(bus)

    def _start(self, timed: Timed) -> None:
        now = self.clock()
        if now is not None:
            timed.until_s = now + timed.for_s

    # -- buses --------------------------------------------------------------------------
    def _unplug(self, bus: str, for_s: float) -> None:
        timed = Timed(for_s)
        self._start(timed)
        was = bus in self.unplugged
        self.unplugged[bus] = timed
        self.buses[bus].unplugged = True
        if not was and self.on_unplug is not None:
            self.on_unplug(bus, False)

    def _plug(self, bus: str) -> None:
        if self.unplugged.pop(bus, None) is None:
            return
        self.buses[bus].unplugged = False
        if self.on_unplug is not None:
            self.on_unplug(bus, True)

    def _install_crc_hook(self, bus: SimBus) -> None:
        """Put this board's CRC corrupter on ``bus``, after any manipulator already there."""
        if getattr(bus.manipulator, "fault_board", None) is self:
            return
        previous = bus.manipulator
        names = {id(tw): n for n, tw in self.twins.items()}

        def manipulate(unit: int, reply: bytes) -> bytes | None:
            if previous is not None:
                reply = previous(unit, reply)
                if reply is None:
                    return None
            twin = bus.find(unit)
            faults = self.devices.get(names.get(id(twin), ""))
            if faults is not None and faults.crc_rate and self.rng.random() < faults.crc_rate:
                return reply[:-2] + bytes([reply[-2] ^ 0xFF, reply[-1]])
            return reply

        manipulate.fault_board = self  # type: ignore[attr-defined]
        bus.manipulator = manipulate

    # -- what is there ------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        """Every bus and device: injected faults, alarm, servo, P2-30, position, counters."""
        now = self.clock()
        buses = {}
        for name, bus in self.buses.items():
            t = self.unplugged.get(name)
            buses[name] = {"unplugged": t is not None,
                           "unplugged_remaining_s": t.remaining_s(now) if t else None,
                           "counters": vars(bus.counters).copy()}
        devices = {}
        for name, twin in self.twins.items():
            with self._bus_of[name].world.lock:
                devices[name] = self._device_status(name, twin, now)
        return {"buses": buses, "devices": devices}

    def _device_status(self, name: str, twin: Twin, now: float | None) -> dict[str, Any]:
        faults = self.devices.get(name)
        out: dict[str, Any] = {"bus": self._bus_of[name].name, "unit": twin.unit,
                               "kind": twin.kind, "requests": twin.requests,
                               "faults": faults.as_dict(now) if faults else {}}
        if hasattr(twin, "inject_alarm"):   # an ASD-B2
            out.update(alarm=f"AL{twin.alarm:03d}" if twin.alarm else None,
                       servo_on=twin.servo_on, p2_30=twin.param("P2-30"),
                       position_mm=round(twin.position_mm, 4))
        return out

    def _known(self) -> str:
        return (f"devices: {', '.join(self.twins) or 'none'}; "
                f"buses: {', '.join(self.buses) or 'none'}")

    def _twin(self, name: str, action: str) -> Twin:
        if name in self.twins:
            return self.twins[name]
        hint = f" (a bus takes only {' or '.join(BUS_ACTIONS)})" if name in self.buses else ""
        raise FaultError(f"{name}: {action}: no such device{hint} ({self._known()})")

    def _bus(self, name: str, action: str) -> str:
        if name in self.buses:
            return name
        raise FaultError(f"{name}: {action}: no such bus (buses: {', '.join(self.buses)})")


def _duration(target: str, action: str, for_s: float | None) -> float:
    if for_s is None:
        return math.inf
    return _number(target, action, "--for", for_s, 1e-3, 86_400.0)


def _number(target: str, action: str, what: str, value: Any, lo: float, hi: float, *,
            integer: bool = False) -> float:
    """``value`` as a finite number in ``lo..hi``, else a FaultError naming it."""
    try:
        x = float(value)
        ok = math.isfinite(x) and lo <= x <= hi and (not integer or x == int(x))
    except (TypeError, ValueError):
        ok = False
    if not ok:
        kind = "an integer" if integer else "a number"
        raise FaultError(f"{target}: {action}: {what} {value!r} must be {kind} in {lo:g}..{hi:g}")
    return x


def _alarm_number(target: str, alarm: Any) -> int:
    """``AL006``, ``al6`` or ``6`` -> 6 (the AL number as the drive shows it)."""
    text = str(alarm).strip().upper().removeprefix("AL")
    if not text.isdigit() or not 1 <= int(text) <= 999:
        raise FaultError(f"{target}: alarm: {alarm!r} is not an alarm number: AL001..AL999 "
                         f"or 1..999 (e.g. AL006 or 6)")
    return int(text)

