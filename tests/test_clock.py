"""The virtual clock: timers jump, threads take no virtual time."""
import asyncio
import time

import pytest

from seabench.drivers import clock


@pytest.mark.timeout(60)  # a hang guard, not a measurement: a real hour's sleep trips it
def test_virtual_sleep_jumps_without_waiting() -> None:
    async def go():
        t0 = asyncio.get_running_loop().time()
        await asyncio.sleep(3600.0)
        return asyncio.get_running_loop().time() - t0
    assert clock.run(go(), virtual=True) == 3600.0


def test_work_in_a_thread_takes_no_virtual_time() -> None:
    """A periodic task keeps timers pending while a thread works; the clock must not run
    ahead of the thread (a campaign's fault injection once fired during a pre-flight)."""
    async def go():
        loop = asyncio.get_running_loop()
        ticks = 0

        async def ticker():
            nonlocal ticks
            while True:
                await asyncio.sleep(0.01)
                ticks += 1
        task = asyncio.create_task(ticker())
        await asyncio.sleep(0.055)   # between two ticks
        t0, n0 = loop.time(), ticks
        await asyncio.to_thread(time.sleep, 0.3)
        t1, n1 = loop.time(), ticks
        task.cancel()
        return t1 - t0, n1 - n0
    dt, dticks = clock.run(go(), virtual=True)
    assert dt == 0.0 and dticks == 0


def test_sleep_until_keeps_the_order_of_every_timer_and_task() -> None:
    """``sleep_until`` moves the clock at once when nothing else could run first; whatever
    is due earlier (a timer, another task's wake-up, a ready callback) still runs first and
    at its own instant, as with ``asyncio.sleep``."""
    async def go(sleep):
        loop = asyncio.get_running_loop()
        seen: list[tuple[str, float]] = []

        async def sleeper(name: str, deadlines: list[float]) -> None:
            for d in deadlines:
                await sleep(d)
                seen.append((name, loop.time()))
        loop.call_at(0.25, lambda: seen.append(("timer", loop.time())))
        loop.call_soon(lambda: seen.append(("soon", loop.time())))
        await asyncio.gather(sleeper("a", [0.1, 0.3, 0.31, 0.5]),
                             sleeper("b", [0.2, 0.3, 0.45]),
                             sleeper("c", [0.05, 0.05, 0.6]))
        return seen

    async def plain(deadline: float) -> None:
        await asyncio.sleep(deadline - asyncio.get_running_loop().time())
    fast = clock.run(go(clock.sleep_until), virtual=True)
    assert fast == clock.run(go(plain), virtual=True)
    assert [t for _, t in fast] == sorted(t for _, t in fast)
    assert ("timer", 0.25) in fast and fast[0] == ("soon", 0.0)


def test_a_cancelled_virtual_sleep_leaves_no_timer_behind() -> None:
    async def go():
        loop = asyncio.get_running_loop()
        task = asyncio.create_task(clock.sleep_until(5.0))
        await clock.sleep_until(1.0)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        await clock.sleep_until(2.0)   # the loop goes on; the cancelled timer is dropped
        return loop.time(), [h for h in loop._scheduled if not h._cancelled]
    t, pending = clock.run(go(), virtual=True)
    assert t == 2.0 and pending == []


def test_sleep_until_waits_for_a_thread_before_it_moves_the_clock() -> None:
    async def go():
        loop = asyncio.get_running_loop()
        work = asyncio.ensure_future(asyncio.to_thread(time.sleep, 0.2))
        await asyncio.sleep(0)          # the thread is working
        await clock.sleep_until(10.0)
        return loop.time(), work.done()
    t, done = clock.run(go(), virtual=True)
    assert t == 10.0 and done
