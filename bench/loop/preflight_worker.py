"""Pre-flights in a worker process of their own, never in the bench's.

Sampling hours of motion holds the GIL for seconds, which stalled the control loop of a
dashboard whose web threads share the process with it. So the service plans and pre-flights a
motion (``bench.loop.motionspec.plan_and_check``) in one child process, started with ``python -m
bench.loop.preflight_worker`` (not multiprocessing: a spawned multiprocessing child re-runs the
caller's main script, so every user script would need a ``__main__`` guard) and reused, so a
short motion costs one round trip. One job at a time: a client cannot queue unbounded work.
Two such workers: ``WORKER`` for the pre-flights anyone may ask for (a client's "will this
run?"), ``START_WORKER`` for the pre-flight a Start runs, so that another operator's long
pre-flights cannot keep the control holder's Start refused.

The pipe carries length-prefixed pickles: the parent sends ``(args, kwargs)``, the child
answers ``(True, result)`` or ``(False, exception)``. The child ends when its stdin closes,
so it never outlives its parent, even one killed by SIGKILL.
"""
from __future__ import annotations

import atexit
import os
import pickle
import select
import struct
import subprocess
import sys
import threading
from typing import Any, BinaryIO

from seabench.bench.loop.safety import CommandRefused

#: a pre-flight with no answer after this long is abandoned and its worker killed
TIMEOUT_S = 600.0
_HEADER = struct.Struct("<Q")
#: the child's scheduling niceness: a pre-flight may take seconds of CPU, the loop may not wait
NICE = 10


def _send(stream: BinaryIO, obj: Any) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(_HEADER.pack(len(data)) + data)
    stream.flush()


def _read_exactly(stream: BinaryIO, n: int) -> bytes:
    chunks, left = [], n
    while left:
        chunk = stream.read(left)
        if not chunk:
            raise EOFError("pre-flight worker pipe closed")
        chunks.append(chunk)
        left -= len(chunk)
    return b"".join(chunks)


def _recv(stream: BinaryIO) -> Any:
    (n,) = _HEADER.unpack(_read_exactly(stream, _HEADER.size))
    return pickle.loads(_read_exactly(stream, n))


class PreflightWorker:
    """The parent's side: ``call(args, kwargs)`` runs ``plan_and_check(*args, **kwargs)`` in the
    child and returns its result or raises its exception. Raises CommandRefused while another
    call runs, or when the child gives no answer within ``TIMEOUT_S`` (it is then killed and the
    next call starts a fresh one)."""

    def __init__(self, busy_text: str = "a pre-flight is already running") -> None:
        self.busy_text = busy_text        # the refusal while a job runs
        self._busy = threading.Lock()     # one job at a time, refused rather than queued
        self._start = threading.Lock()
        self._proc: subprocess.Popen | None = None

    def _process(self) -> subprocess.Popen:
        with self._start:
            if self._proc is None or self._proc.poll() is not None:
                self._proc = subprocess.Popen(
                    [sys.executable, "-m", "seabench.bench.loop.preflight_worker"], stdin=subprocess.PIPE,
                    stdout=subprocess.PIPE, bufsize=0)
            return self._proc

    @property
    def busy(self) -> bool:
        """True while a call runs (a second one would be refused)."""
        return self._busy.locked()

    def warm(self) -> None:
        """Start the child now (it imports numpy and the planner while nobody waits)."""
        self._process()

    def call(self, args: tuple, kwargs: dict, timeout_s: float = TIMEOUT_S) -> Any:
        if not self._busy.acquire(blocking=False):
            raise CommandRefused(self.busy_text)
        try:
            proc = self._process()
            try:
                _send(proc.stdin, (args, kwargs))  # type: ignore[arg-type]
                ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
                if not ready:
                    self.stop()
                    raise CommandRefused(f"pre-flight gave no answer within {timeout_s:g} s")
                ok, value = _recv(proc.stdout)  # type: ignore[arg-type]
            except (BrokenPipeError, EOFError) as err:
                self.stop()
                raise CommandRefused(f"pre-flight worker died ({err}); try again") from None
        finally:
            self._busy.release()
        if not ok:
            raise value
        return value

    def stop(self) -> None:
        """End the child (idempotent); the next call starts a new one."""
        with self._start:
            proc, self._proc = self._proc, None
        if proc is None:
            return
        for stream in (proc.stdin, proc.stdout):
            try:
                stream.close()  # type: ignore[union-attr]
            except OSError:
                pass
        try:
            proc.wait(2)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


#: the process's worker for asked-for pre-flights, shared by every service in it
WORKER = PreflightWorker()
#: the process's worker for the pre-flight of a Start (the control holder's, or a script's)
START_WORKER = PreflightWorker("a start is already being pre-flighted")
atexit.register(WORKER.stop)
atexit.register(START_WORKER.stop)


def main() -> int:
    """The child: answer jobs until stdin closes."""
    if hasattr(os, "nice"):
        os.nice(NICE)  # on a busy host the control loop's process gets the CPU first
    from seabench.bench.loop.motionspec import plan_and_check
    inp, out = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr  # nothing but results goes down the result pipe
    while True:
        try:
            args, kwargs = _recv(inp)
        except EOFError:
            return 0
        try:
            result: tuple[bool, Any] = (True, plan_and_check(*args, **kwargs))
        except Exception as err:  # noqa: BLE001 - handed to the parent, which raises it
            result = (False, err)
        try:
            _send(out, result)
        except (pickle.PicklingError, TypeError) as err:
            _send(out, (False, RuntimeError(f"pre-flight result not transferable: {err}")))


if __name__ == "__main__":
    sys.exit(main())
