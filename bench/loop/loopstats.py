"""Loop statistics in the manner of ros2_control: period min/p50/p99/max, period error,
compute time, overruns, and per-bus utilisation."""
from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from collections import deque

import numpy as np


#: the loop's punctuality target (motion issue): p99 period error, in ms
LOOP_TARGET_P99_ERROR_MS = 2.0


class LoopStats:
    def __init__(self, rate_hz: float, window: int = 36_000):
        self.rate_hz = rate_hz
        self.period_s = 1.0 / rate_hz
        self.periods_s: deque[float] = deque(maxlen=window)
        self.compute_s: deque[float] = deque(maxlen=window)
        self.cycle_s: deque[float] = deque(maxlen=window)
        self.cycles = 0
        self.overruns = 0
        #: alarm polls put off because the cycle had no time left for them (best-effort work)
        self.alarm_polls_deferred = 0
        self._last_start: float | None = None

    def reset(self) -> None:
        self.__init__(self.rate_hz, self.periods_s.maxlen or 36_000)  # type: ignore[misc]

    def cycle(self, start_s: float, compute_s: float, end_s: float, overrun: bool) -> None:
        if self._last_start is not None:
            self.periods_s.append(start_s - self._last_start)
        self._last_start = start_s
        self.compute_s.append(compute_s)
        self.cycle_s.append(end_s - start_s)
        self.cycles += 1
        self.overruns += int(overrun)

    def summary(self) -> dict:
        def pct(data, q):
            return float(np.percentile(np.asarray(data), q)) * 1e3 if data else None

        periods = np.asarray(self.periods_s)
        err = np.abs(periods - self.period_s) if periods.size else periods
        return {
            "rate_hz": self.rate_hz,
            "cycles": self.cycles,
            "overruns": self.overruns,
            "alarm_polls_deferred": self.alarm_polls_deferred,
            "period_min_ms": float(periods.min()) * 1e3 if periods.size else None,
            "period_p50_ms": pct(self.periods_s, 50),
            "period_p99_ms": pct(self.periods_s, 99),
            "period_max_ms": float(periods.max()) * 1e3 if periods.size else None,
            "period_error_p99_ms": float(np.percentile(err, 99)) * 1e3 if err.size else None,
            "cycle_p50_ms": pct(self.cycle_s, 50),
            "cycle_p99_ms": pct(self.cycle_s, 99),
            "compute_p50_ms": pct(self.compute_s, 50),
            "compute_p99_ms": pct(self.compute_s, 99),
        }


def host_sleep_jitter(duration_s: float = 5.0, sleep_s: float = 0.005) -> dict:
    """How late this host wakes a thread that sleeps ``sleep_s`` (ms percentiles): the floor
    under any real-time loop figure measured on it, printed beside those figures. A shared
    VM often shows tens of milliseconds at p99.9 even when idle."""
    return _jitter_summary(np.asarray(_sleep_lateness_ms(duration_s, sleep_s)), sleep_s)


def host_floor_note(late_p99_ms: float | None, target_ms: float) -> str:
    """A sentence for a benchmark's output when the host itself cannot meet a p99 target:
    a loop woken by the host's timers can be no more punctual than the host (empty if fine)."""
    if late_p99_ms is None or late_p99_ms <= target_ms:
        return ""
    return (f"note: this host's own p99 sleep lateness, {late_p99_ms:.1f} ms, is above the "
            f"{target_ms:g} ms target, so no loop on it can meet the target; measure on a "
            "quiet machine (README, Benchmarks)")


def _sleep_lateness_ms(duration_s: float, sleep_s: float) -> list[float]:
    late = []
    end = time.monotonic() + duration_s
    while time.monotonic() < end:
        t = time.monotonic()
        time.sleep(sleep_s)
        late.append((time.monotonic() - t - sleep_s) * 1e3)
    return late


def _jitter_summary(ms: np.ndarray, sleep_s: float) -> dict:
    return {"sleep_ms": sleep_s * 1e3, "samples": int(ms.size),
            "late_p50_ms": float(np.median(ms)), "late_p99_ms": float(np.percentile(ms, 99)),
            "late_p999_ms": float(np.percentile(ms, 99.9)), "late_max_ms": float(ms.max())}


def interpreter() -> dict:
    """Which Python runs this: version, executable, and the libpython mapped into the process
    ("static" when none is: the interpreter is linked into the executable, as Debian's is;
    pyenv's ``--enable-shared`` builds map ``libpython3.X.so``)."""
    shared = None
    try:
        with open("/proc/self/maps", encoding="utf-8") as maps:
            libs = {line.split()[-1] for line in maps if "libpython" in line}
        shared = sorted(libs)[0] if libs else ""
    except OSError:
        pass
    return {"python": sys.version.split()[0], "implementation": sys.implementation.name,
            "executable": sys.executable,
            "libpython": "unknown" if shared is None else (shared or "static")}


class HostProbe:
    """``host_sleep_jitter`` in a sibling process for the length of a ``with`` block, so that a
    real-time figure is printed beside the host's own lateness over the same minutes (a shared
    VM's stalls come and go; a probe taken before the run can miss them). ``result`` after the
    block: the jitter dict, or None if the probe failed."""

    def __init__(self, sleep_s: float = 0.005):
        self.sleep_s = sleep_s
        self.result: dict | None = None
        self._proc = None

    def __enter__(self) -> "HostProbe":
        code = ("import json; from seabench.bench.loop.loopstats import _probe_until_stdin_closes as p; "
                f"print(json.dumps(p({self.sleep_s!r})))")
        self._proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE,
                                      stdout=subprocess.PIPE, text=True)
        return self

    def __exit__(self, *exc: object) -> None:
        proc, self._proc = self._proc, None
        try:
            out, _ = proc.communicate(input="", timeout=30)   # EOF on stdin ends the probe
            self.result = json.loads(out)
        except Exception:  # noqa: BLE001 - a failed probe must not hide the run's figures
            proc.kill()
            self.result = None


def _probe_until_stdin_closes(sleep_s: float) -> dict:
    """The probe process: measure sleep lateness until the parent closes our stdin."""
    done = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
    late: list[float] = []
    while not done.is_set():
        late += _sleep_lateness_ms(1.0, sleep_s)
    return _jitter_summary(np.asarray(late or [0.0]), sleep_s)
