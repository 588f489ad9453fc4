"""Time for the runtime: the wall clock on hardware, virtual time for fast simulation.

Only the runtime loop reads a clock (``loop.time()``); physics, controllers and sea states take
``t``/``dt``. ``VirtualTimeLoop`` is an asyncio event loop whose clock jumps straight to the
next timer whenever every task is waiting, so the same code that sleeps for wire time and loop
periods on hardware runs as fast as the CPU allows on the in-process link. Work handed to a
thread (``asyncio.to_thread``, ``run_in_executor``) takes no virtual time: while any is
pending the clock stands still, so a run does not depend on how fast the host's threads are.
A ``sleep_until`` that nothing else could interrupt moves the clock at once, without a trip
through the loop.
"""
from __future__ import annotations

import asyncio
import heapq
from asyncio import base_events
import selectors
from typing import Any, Coroutine, TypeVar

T = TypeVar("T")

#: Below this, ``sleep_until`` spins (yielding to other tasks) instead of trusting the
#: selector, whose epoll timeout is rounded up to whole milliseconds.
SPIN_S = 1.2e-3
#: A virtual loop with nothing but its self-pipe registered polls it once per this many
#: iterations.
SKIP_POLLS = 32


class _VirtualSelector:
    """Wraps the loop's selector: a wait for the next timer becomes a jump of the clock."""

    def __init__(self, loop: "VirtualTimeLoop", selector: selectors.BaseSelector):
        self._loop = loop
        self._selector = selector
        self._skipped = 0

    def select(self, timeout: float | None = None):
        loop = self._loop
        if timeout is not None and not loop._in_threads and len(self._selector.get_map()) <= 1:
            # Only the loop's self-pipe is registered and no thread is working: its events
            # (a signal's wake-up) can wait a few dozen iterations, and skipping the system
            # call is a tenth of a simulated transaction's cost.
            self._skipped += 1
            if self._skipped < SKIP_POLLS:
                if timeout > 0:
                    loop._now += timeout
                return []
        self._skipped = 0
        events = self._selector.select(0)
        if events or timeout == 0:
            return events
        if timeout is None or loop._in_threads:
            # nothing scheduled, or a thread still working: wait for real I/O (the thread's
            # result arrives through the loop's self-pipe), with the clock standing still
            return self._selector.select(None)
        self._loop._now += timeout
        return []

    def __getattr__(self, name: str) -> Any:
        return getattr(self._selector, name)


class VirtualTimeLoop(asyncio.SelectorEventLoop):
    """An event loop on virtual time, starting at t = 0."""

    virtual = True

    def __init__(self) -> None:
        super().__init__()
        self._now = 0.0
        self._in_threads = 0
        self._selector = _VirtualSelector(self, self._selector)  # type: ignore[assignment]

    def _run_once(self) -> None:
        """One iteration, as the base loop's (drop cancelled timers at the head, poll, move
        the due timers to the ready queue, run what was ready), without what virtual time
        does not need: the clock is an attribute, no I/O means no event processing. Debug
        mode and a heap mostly of cancelled timers take the base loop's path."""
        sched = self._scheduled
        if self._debug or (len(sched) > base_events._MIN_SCHEDULED_TIMER_HANDLES
                           and self._timer_cancelled_count / len(sched)
                           > base_events._MIN_CANCELLED_TIMER_HANDLES_FRACTION):
            super()._run_once()         # type: ignore[misc]
            return
        ready = self._ready
        while sched and sched[0]._cancelled:
            self._timer_cancelled_count -= 1
            heapq.heappop(sched)._scheduled = False
        if ready or self._stopping:
            timeout: float | None = 0.0
        elif sched:
            timeout = max(0.0, sched[0]._when - self._now)
        else:
            timeout = None
        events = self._selector.select(timeout)
        if events:
            self._process_events(events)
        end = self._now + self._clock_resolution
        while sched and sched[0]._when < end:
            handle = heapq.heappop(sched)
            handle._scheduled = False
            ready.append(handle)
        for _ in range(len(ready)):
            handle = ready.popleft()
            if not handle._cancelled:
                handle._run()

    def run_in_executor(self, executor, func, *args):  # type: ignore[override]
        fut = super().run_in_executor(executor, func, *args)
        self._in_threads += 1

        def done(_f) -> None:
            self._in_threads -= 1
        fut.add_done_callback(done)
        return fut

    def time(self) -> float:
        return self._now

    def sleep_until(self, deadline: float
                    ) -> "tuple[asyncio.Future[None], asyncio.TimerHandle] | None":
        """The future a task awaits to sleep until ``deadline``, and the timer that completes
        it (None: no need to wait).

        When nothing else could run before then (no callback ready, no timer due by then, no
        thread working, no I/O but the self-pipe), the clock moves to ``deadline`` at once:
        the sleep would only wake the same task at the same instant, two loop iterations
        later. Otherwise a timer at ``deadline`` completes the future (what
        ``asyncio.sleep`` does, without its wrapper)."""
        if deadline <= self._now:
            return None
        if not self._ready and not self._in_threads:
            sched = self._scheduled
            if (not sched or sched[0]._when > deadline) and \
                    len(self._selector._selector.get_map()) <= 1:
                self._now = deadline
                return None
        fut = self.create_future()
        return fut, self.call_at(deadline, _wake, fut)


def _wake(fut: "asyncio.Future[None]") -> None:
    if not fut.done():                  # (a cancelled sleep's timer may still fire)
        fut.set_result(None)


def is_virtual(loop: asyncio.AbstractEventLoop | None = None) -> bool:
    loop = loop or asyncio.get_running_loop()
    return bool(getattr(loop, "virtual", False))


def run(coro: Coroutine[Any, Any, T], *, virtual: bool = False) -> T:
    """Run ``coro`` on a fresh loop, virtual or real."""
    if not virtual:
        return asyncio.run(coro)
    with asyncio.Runner(loop_factory=VirtualTimeLoop) as runner:
        return runner.run(coro)


async def sleep_until(deadline: float) -> None:
    """Sleep until ``loop.time() >= deadline``, to a fraction of a millisecond on real time."""
    loop = asyncio.get_running_loop()
    delay = deadline - loop.time()
    if delay <= 0:
        return
    if is_virtual(loop):
        wait = loop.sleep_until(deadline)  # type: ignore[attr-defined]
        if wait is not None:
            fut, timer = wait
            try:
                await fut
            except asyncio.CancelledError:
                timer.cancel()
                raise
        return
    if delay > SPIN_S:
        await asyncio.sleep(delay - SPIN_S)
    while loop.time() < deadline:
        await asyncio.sleep(0)
