"""A simulated RS-485 bus: the twins on it, the wire timing, and fault injection.

One ``SimBus`` serves both links: the in-process link calls ``exchange`` directly (it is a
``drivers.simlink.FrameEndpoint``), and the pseudo-terminal server feeds it the frames it reads.
With ``wire_timing`` on, a reply arrives when it would on the wire (request frame at the bus
baud, t3.5 for the device to see the end of the request, its response delay, the reply frame),
and a request that breaks the silence a device needs after the previous frame is lost, as it
would be on the bench. The bus keeps what is on the wire: a device that answers after the
master gave up on it (a reply later than the timeout) still transmits then, and a request or a
reply that overlaps that transmission collides with it (half duplex: the request is lost, the
reply arrives garbled); a request after it must keep the silence from its end.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable

from seabench.drivers import rtu
from seabench.drivers.rtu import LineSettings
from seabench.drivers.simlink import Exchange, register_endpoint, unregister_endpoint

from .twin import Twin
from .world import World

log = logging.getLogger(__name__)

#: how long the bus remembers a transmission after it ended (s): longer than any device's
#: silence (ASD-B2: 10 ms), short enough to keep the list a handful of frames
WIRE_MEMORY_S = 0.05

#: A fault injector: gets (unit, reply ADU), returns the bytes to send (None drops the reply).
Manipulator = Callable[[int, bytes], bytes | None]


@dataclass
class BusCounters:
    requests: int = 0
    replies: int = 0
    bad_crc: int = 0          # requests the devices ignored because of their CRC
    unanswered: int = 0       # no device at that unit id, or the device is silent
    silence_violations: int = 0
    collisions: int = 0       # frames that overlapped another transmission on the wire
    baud_mismatch: int = 0


class SimBus:
    def __init__(self, name: str, line: LineSettings | None = None, *, wire_timing: bool = True,
                 world: World | None = None):
        self.name = name
        self.line = line or LineSettings()
        self.wire_timing = wire_timing
        self.world = world or World()
        self.devices: list[Twin] = []
        self.manipulator: Manipulator | None = None
        #: the port is gone (a pulled USB adapter): every request is lost, the twins live on
        self.unplugged = False
        self.counters = BusCounters()
        #: transmissions on the wire (start, end) in s, requests and replies, oldest first
        self._wire: list[tuple[float, float]] = []
        self._memory_s = WIRE_MEMORY_S   # how long an ended frame is kept (see _on_wire)
        #: the world time up to which every frame sent on this bus has reached it (a pty
        #: server sets it as it reads; None: at once, as on the in-process link). A twin's
        #: comm watchdog does not run out before it: frames may still be waiting unread.
        self.heard_until_s: float | None = None

    def add(self, twin: Twin) -> Twin:
        self.devices.append(twin)
        twin.heard_until = lambda: self.heard_until_s
        self._memory_s = max(self._memory_s, 2 * twin.silence_s)
        if type(twin).step is not Twin.step:   # no physics, nothing to step
            self.world.follow(twin)
        return twin

    def find(self, unit: int) -> Twin | None:
        for twin in self.devices:
            if twin.accepts(unit):
                return twin
        return None

    def register(self) -> "SimBus":
        """Make this bus reachable as ``sim://NAME``."""
        register_endpoint(self.name, self)
        return self

    def unregister(self) -> None:
        unregister_endpoint(self.name, self)

    def __enter__(self) -> "SimBus":
        return self.register()

    def __exit__(self, *exc: object) -> None:
        self.unregister()

    # -- the wire -----------------------------------------------------------------------
    def _on_wire(self, t0_s: float, t1_s: float) -> tuple[bool, float]:
        """Whether a frame from ``t0_s`` to ``t1_s`` overlaps a transmission on the wire, and
        when the wire last fell quiet before ``t0_s``; the frame is then on the wire too."""
        if not self.wire_timing:
            return False, float("-inf")
        wire = self._wire
        # what ended more than the memory ago can neither overlap nor set a silence any device
        # still needs; the frames come in time order but for late replies still to come, which
        # stay until they have ended (the front is pruned, a handful of frames remain)
        forget = t0_s - self._memory_s
        while wire and wire[0][1] <= forget:
            del wire[0]
        collided = False
        quiet_from = float("-inf")
        for s, e in wire:
            if s < t1_s and e > t0_s:
                collided = True
            elif e <= t0_s and e > quiet_from:
                quiet_from = e
        wire.append((t0_s, t1_s))
        return collided, quiet_from

    def exchange(self, adu: bytes, t_start_s: float) -> Exchange:
        """Serve one request frame; holds the world's lock (each pty serves from a thread)."""
        with self.world.lock:
            return self._exchange(adu, t_start_s)

    def _exchange(self, adu: bytes, t_start_s: float) -> Exchange:
        c = self.counters
        c.requests += 1
        timed = self.wire_timing
        t_req_end = t_start_s + (self.line.frame_s(len(adu)) if timed else 0.0)
        # time passes for the twins whether or not anyone answers (a timed fault may end)
        self.world.advance_to(t_req_end)
        if self.unplugged:
            c.unanswered += 1
            return Exchange(t_req_end)
        collided, quiet_from = self._on_wire(t_start_s, t_req_end)
        gap = t_start_s - quiet_from
        if collided:
            c.collisions += 1
            log.debug("bus %s: request %s collided with a reply on the wire", self.name,
                      adu[:2].hex(" "))
            return Exchange(t_req_end)
        if not rtu.check_crc(adu) or len(adu) < 4:
            c.bad_crc += 1
            return Exchange(t_req_end)
        unit = adu[0]
        targets = [d for d in self.devices if not d.silent] if unit == 0 else []
        twin = self.find(unit) if unit else None
        if twin is not None and twin.silent:
            twin = None
        if twin is None and not targets:
            c.unanswered += 1
            return Exchange(t_req_end)
        if twin is not None and twin.line is not None and twin.line != self.line:
            c.baud_mismatch += 1  # the device hears garbage at another baud/framing
            return Exchange(t_req_end)
        if timed and twin is not None and gap < max(self.line.t35_s, twin.silence_s) - 1e-9:
            c.silence_violations += 1
            log.debug("bus %s: request to unit %d after %.2f ms of silence lost (needs %.2f ms)",
                      self.name, unit, gap * 1e3, max(self.line.t35_s, twin.silence_s) * 1e3)
            return Exchange(t_req_end)
        try:
            req = rtu.decode_request(adu)
        except (ValueError, IndexError):
            return Exchange(t_req_end)
        if unit == 0:
            for d in targets:
                d.receive(req)
            return Exchange(t_req_end)
        reply = twin.receive(req)
        if reply is None:
            return Exchange(t_req_end)
        t_reply_start = t_req_end + ((self.line.t35_s + twin.response_delay_s) if timed else 0.0)
        t_reply_end = t_reply_start + (self.line.frame_s(len(reply)) if timed else 0.0)
        if timed:
            if self._on_wire(t_reply_start, t_reply_end)[0]:
                # a late reply of another device is still on the wire: both are garbled
                c.collisions += 1
                reply = reply[:-1] + bytes([reply[-1] ^ 0xFF])
        if self.manipulator is not None:
            reply = self.manipulator(unit, reply)
            if reply is None:
                return Exchange(t_req_end)
        c.replies += 1
        return Exchange(t_req_end, reply, t_reply_end)


def corrupt_crc(times: int = 1, unit: int | None = None) -> Manipulator:
    """A manipulator that flips the CRC of the next ``times`` replies (from ``unit``)."""
    left = [times]

    def manipulate(u: int, reply: bytes) -> bytes | None:
        if left[0] > 0 and (unit is None or u == unit):
            left[0] -= 1
            return reply[:-1] + bytes([reply[-1] ^ 0xFF])
        return reply

    return manipulate
