"""A simulated bus on a pseudo-terminal: any Modbus RTU master can talk to it.

``PtyBusServer(bus).start()`` opens a pty pair and returns the slave's path (``/dev/pts/N``, or
a symlink you name); a background thread with its own asyncio loop reads the master side,
frames requests by length as pymodbus does (``rtu.expected_request_length``), resynchronises
on garbage and on silence, hands each request to ``SimBus.exchange`` and writes the reply when
its last byte would arrive on the wire (``Exchange.t_reply_end_s``). With wire timing on, bus
cycle times measured through the pty are those the hardware would give, apart from the host's
scheduling latency. Units that are absent or silent stay silent (pymodbus' own simulator
answers exception 04 for an undefined id, see docs/devices.md, "pymodbus 3.16.1").

Times are ``time.monotonic()`` seconds, the clock of every asyncio loop on this host.
"""
from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import select
import signal
import sys
import threading
import time
import tty
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

from seabench.drivers import rtu

from .bus import SimBus
from .control import SOCKET_NAME, ControlServer
from .faults import FaultBoard

log = logging.getLogger(__name__)

#: The last stretch before a reply is due is slept with ``time.sleep`` in the server thread,
#: not on the loop: epoll rounds its timeout up to whole milliseconds, and spinning would hold
#: the GIL against the master when both run in one process.
PRECISE_S = 2e-3
#: ``time.sleep`` overshoots by the timer slack (50 us) plus the wake-up latency (0.1-0.2 ms
#: on a VM); the rest is spun.
SPIN_S = 0.3e-3
#: How often an idle server tells its bus that it has heard the wire up to now
#: (``SimBus.heard_until_s``): a drive's comm watchdog counts only time the server has heard.
HEARTBEAT_S = 0.02


@dataclass
class ServerStats:
    """What the server saw on the master side of the pty."""

    frames: int = 0              # request frames handed to the bus
    replies: int = 0             # replies written
    garbage_bytes: int = 0       # bytes dropped while resynchronising
    late_replies: int = 0        # replies written more than 0.5 ms after they were due
    stalls: int = 0              # times this server did not run for 0.25 s (host or GIL)
    service_s: list[float] = field(default_factory=list)  # rx -> reply written (last 4096)
    late_s: list[float] = field(default_factory=list)     # reply written - due (last 4096)


class PtyBusServer:
    """Serve ``bus`` on a pseudo-terminal from a background (non-daemon) thread.

    ``link_path``: optional symlink to the slave (replaced if it exists, removed by ``stop``).
    ``resync_s``: a partial frame older than this is dropped (the RTU rule is t3.5; a pty has
    no wire timing and a loaded host delays reads, so the default is a generous 5 ms).
    """

    def __init__(self, bus: SimBus, *, link_path: str | Path | None = None,
                 resync_s: float = 5e-3):
        self.bus = bus
        self.link_path = Path(link_path) if link_path else None
        self.resync_s = resync_s
        self.stats = ServerStats()
        self.path: str | None = None
        self._master = self._slave = -1
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._ready = threading.Event()
        self._buf = b""
        self._t_first = self._t_last = 0.0
        self._flush_handle: asyncio.TimerHandle | None = None
        self._beat_s = 0.0

    # -- lifecycle ----------------------------------------------------------------------
    def start(self) -> str:
        """Open the pty, start serving and return the path a master should open.

        Raises ``RuntimeError`` if already started, ``OSError`` if no pty can be opened.
        """
        if self._thread is not None:
            raise RuntimeError(f"pty server for bus {self.bus.name} already started")
        self._ready.clear()
        self._buf, self._flush_handle = b"", None   # a restart (unplug) begins afresh
        self._master, self._slave = os.openpty()
        try:
            tty.setraw(self._slave)      # no echo, no CR/LF translation, 8-bit clean
            os.set_blocking(self._master, False)
            self.path = os.ttyname(self._slave)
            if self.link_path is not None:
                if self.link_path.is_symlink():
                    self.link_path.unlink()
                self.link_path.symlink_to(self.path)
        except OSError:
            self._close_fds()
            raise
        self._thread = threading.Thread(target=self._run, name=f"pty-{self.bus.name}",
                                        daemon=False)
        self._thread.start()
        self._ready.wait()
        return str(self.link_path) if self.link_path else self.path

    def stop(self) -> None:
        """Stop serving, join the thread and close the pty. Idempotent."""
        thread, self._thread = self._thread, None
        if thread is None:
            return
        loop = self._loop
        if loop is not None and not loop.is_closed():
            loop.call_soon_threadsafe(loop.stop)
        thread.join()
        self.bus.heard_until_s = None     # nothing reaches the bus now: watchdogs may run out
        self._close_fds()
        if self.link_path is not None and self.link_path.is_symlink():
            self.link_path.unlink()

    def _close_fds(self) -> None:
        for fd in (self._master, self._slave):
            if fd >= 0:
                os.close(fd)
        self._master = self._slave = -1

    def __enter__(self) -> "PtyBusServer":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _run(self) -> None:
        loop = self._loop = asyncio.new_event_loop()
        try:
            loop.add_reader(self._master, self._on_readable)
            self.bus.heard_until_s = self._beat_s = time.monotonic()
            loop.call_soon(self._heartbeat)
            loop.call_soon(self._ready.set)
            loop.run_forever()
            loop.remove_reader(self._master)
        finally:
            self._ready.set()
            loop.close()

    # -- receiving ----------------------------------------------------------------------
    def _heartbeat(self) -> None:
        """Tell the bus that every frame written to the pty until now has been read, unless
        bytes are waiting (then ``_on_readable`` says so once it has served them). A server
        that did not run (a stalled host, the GIL held elsewhere) has not heard the frames
        the master wrote meanwhile: the drives' watchdogs wait for it, as the real drives,
        which received them on time, would not have fired."""
        now = time.monotonic()
        if now - self._beat_s > 0.25:
            self.stats.stalls += 1
            log.info("pty %s: server did not run for %.2f s", self.bus.name, now - self._beat_s)
        self._beat_s = now
        if not select.select([self._master], [], [], 0)[0]:
            self.bus.heard_until_s = now
        assert self._loop is not None
        self._loop.call_later(HEARTBEAT_S, self._heartbeat)

    def _on_readable(self) -> None:
        try:
            data = os.read(self._master, 4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:  # EIO: no slave open; we hold one, so only while closing
            return
        now = time.monotonic()
        if self._buf and now - self._t_last > self.resync_s:
            self._drop_stale()           # silence ended a partial frame: it was garbage
        if not self._buf:
            self._t_first = now
        self._t_last = now
        self._buf += data
        self._frame()
        self.bus.heard_until_s = now     # what was written until the read is served

    def _frame(self) -> None:
        """Hand every complete request in the buffer to the bus."""
        while self._buf:
            buf = self._buf
            n = rtu.expected_request_length(buf)
            if n is None or (n > 0 and len(buf) < n):
                break                    # wait for more bytes (or for silence)
            if n > 0 and rtu.check_crc(buf[:n]):
                self._buf = buf[n:]
                self._serve(buf[:n])
                continue
            k = _find_frame(buf, 1)
            if k is None:
                break                    # unknown function or bad CRC: decide on silence
            self.stats.garbage_bytes += k
            log.debug("pty %s: dropped %d bytes of garbage", self.bus.name, k)
            self._buf = buf[k:]
        if self._buf:
            self._arm_flush()

    def _arm_flush(self) -> None:
        if self._flush_handle is not None:
            self._flush_handle.cancel()
        assert self._loop is not None
        self._flush_handle = self._loop.call_later(self.resync_s, self._on_silence)

    def _on_silence(self) -> None:
        self._flush_handle = None
        if self._buf and time.monotonic() - self._t_last >= self.resync_s * 0.9:
            self._drop_stale()

    def _drop_stale(self) -> None:
        """Silence after bytes that never made a frame: show them to the bus as one frame
        (it counts a bad CRC, or a device answers an unknown function) and start afresh."""
        buf, self._buf = self._buf, b""
        if rtu.check_crc(buf):
            self._serve(buf)
        else:
            self.stats.garbage_bytes += len(buf)
            self.bus.exchange(buf, self._t_first)   # counted as bad CRC, never answered

    # -- answering ----------------------------------------------------------------------
    def _serve(self, adu: bytes) -> None:
        t_rx = self._t_first
        self._t_first = self._t_last     # bytes behind this frame came with the last read
        self.stats.frames += 1
        try:
            ex = self.bus.exchange(adu, t_rx)
        except Exception:  # a twin bug must not kill the bus: the device just stays quiet
            log.exception("pty %s: bus.exchange failed for %s", self.bus.name, adu.hex(" "))
            return
        if ex.reply is None:
            return
        due = ex.t_reply_end_s if ex.t_reply_end_s is not None else t_rx
        delay = due - time.monotonic()
        if delay > PRECISE_S:
            assert self._loop is not None
            self._loop.call_later(delay - PRECISE_S, self._write_at, ex.reply, due, t_rx)
        else:
            self._write_at(ex.reply, due, t_rx)

    def _write_at(self, reply: bytes, due: float, t_rx: float) -> None:
        """Write ``reply`` at ``due``; blocks this thread (not the master's) for at most
        ``PRECISE_S``: the bus is half-duplex, nothing else is expected meanwhile."""
        delay = due - time.monotonic()
        if delay > SPIN_S:
            time.sleep(delay - SPIN_S)
        while time.monotonic() < due:
            pass
        try:
            os.write(self._master, reply)
        except BlockingIOError:   # nobody reads the slave and its queue is full: lost
            log.warning("pty %s: reply dropped, slave side not read", self.bus.name)
            return
        now = time.monotonic()
        st = self.stats
        st.replies += 1
        if now - due > 0.5e-3:
            st.late_replies += 1
        if len(st.service_s) >= 4096:
            del st.service_s[:2048], st.late_s[:2048]
        st.service_s.append(now - t_rx)
        st.late_s.append(now - due)


def _find_frame(buf: bytes, start: int) -> int | None:
    """Offset of the first complete, CRC-valid request at or after ``start`` (hunting)."""
    for k in range(start, len(buf) - 3):
        n = rtu.expected_request_length(buf[k:])
        if n is not None and 0 < n <= len(buf) - k and rtu.check_crc(buf[k:k + n]):
            return k
    return None


#: How often ``serve_forever`` carries the twins' world to the present while nobody asks:
#: physics advances lazily, so after an idle minute the first request would otherwise wait
#: for a minute of physics (16 ms per idle second for the default bench on the CI host) and
#: time out.
TICK_S = 0.05


def serve_forever(buses: dict[str, SimBus], *, out: TextIO | None = None,
                  stop: threading.Event | None = None,
                  link_dir: str | Path | None = None, faults: FaultBoard | None = None) -> None:
    """Serve every bus on its own pty until interrupted (Ctrl-C, SIGTERM or ``stop``).

    Prints ``bus NAME PATH`` per bus to ``out`` (stdout), flushed, so a parent process or an
    operator can open the ports. ``link_dir``: also create ``link_dir/NAME`` symlinks, and,
    with ``faults``, the control socket ``link_dir/control.sock`` (``sim.control``; printed as
    ``control PATH``). The twins' world follows monotonic time all along, so twins live on
    between client sessions as hardware does (a watchdog fires, a timed fault ends).
    """
    out = out or sys.stdout
    stop = stop or threading.Event()
    servers: dict[str, PtyBusServer] = {}
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    worlds = list({id(b.world): b.world for b in buses.values()}.values())
    with contextlib.ExitStack() as stack:
        try:
            for name, bus in buses.items():
                link = Path(link_dir) / name if link_dir else None
                server = stack.enter_context(_stopping(PtyBusServer(bus, link_path=link)))
                servers[name] = server
                print(f"bus {name} {server.start()}", file=out, flush=True)
            if faults is not None:
                faults.clock = time.monotonic
                faults.on_unplug = lambda bus, plugged: _plug(servers[bus], plugged)
                if link_dir is not None:
                    control = ControlServer(faults, Path(link_dir) / SOCKET_NAME)
                    stack.enter_context(control)
                    print(f"control {control.path}", file=out, flush=True)
            while not stop.wait(TICK_S):
                for world in worlds:
                    with world.lock:
                        world.advance_to(time.monotonic())
        except KeyboardInterrupt:
            pass
        finally:
            if previous is not None:
                signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def _stopping(server: PtyBusServer):
    try:
        yield server
    finally:
        server.stop()


def _plug(server: PtyBusServer, plugged: bool) -> None:
    """An unplugged bus's pty goes away (link removed); plugged back, a new pty appears at
    the same link path."""
    if plugged:
        path = server.start()
        log.info("pty %s: plugged back in at %s (%s)", server.bus.name, path, server.path)
    else:
        server.stop()
        log.info("pty %s: unplugged", server.bus.name)
