"""Display and bookkeeping helpers of the bench service (``bench.engine.service``).

``LatestValue`` is the telemetry slot and ``EventLog`` the operator's log of commands, state
changes and faults; ``RefusalCount`` counts what a limit refused, logged rarely; ``ArmDisplay`` and the functions here turn the runtime's readings into the
rounded, JSON-ready values of a telemetry frame or a status.
"""
from __future__ import annotations

import logging
import threading
import time
from collections import deque
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from seabench.controllers.arm_config import ArmParams, load_arm_params

from seabench.bench.loop.runtime import Runtime
from seabench.bench.loop.safety import State

log = logging.getLogger(__name__)


class LatestValue:
    """A thread-safe latest-value slot: writers overwrite, readers get (seq, value)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._seq = 0
        self._value: Any = None

    def put(self, value: Any) -> None:
        with self._lock:
            self._seq += 1
            self._value = value

    def get(self) -> tuple[int, Any]:
        """(sequence number, value); seq 0 means nothing published yet."""
        with self._lock:
            return self._seq, self._value


#: a limit's refusals are logged at most this often (with the count since the last line)
REFUSAL_LOG_PERIOD_S = 5.0


class RefusalCount:
    """Refusals by a limit (the engine's clients, the dashboard's telemetry WebSockets),
    counted since the start; ``add`` says when a log line is due, at most every ``period_s``,
    so that a flood of refusals is a line per period, not one per refusal."""

    def __init__(self, period_s: float = REFUSAL_LOG_PERIOD_S) -> None:
        self.period_s = period_s
        self.count = 0
        self._logged = 0
        self._logged_s = float("-inf")

    def add(self) -> int | None:
        """Count one refusal; when a line is due, the refusals since the last one (this one
        included), else None."""
        self.count += 1
        now_s = time.monotonic()
        if now_s - self._logged_s < self.period_s:
            return None
        since, self._logged, self._logged_s = self.count - self._logged, self.count, now_s
        return since


class EventLog:
    """Faults, state transitions, commands and run events, each with time, who and text;
    alarms and faults wait for an operator's acknowledgement. Thread-safe, bounded.

    Alarms (severity ``alarm`` or ``needs_ack``) are kept apart from routine entries, so a
    flood of commands or refusals never pushes one out: ``maxlen`` routine entries and
    ``alarms_maxlen`` alarms, and when the alarms are full the oldest *acknowledged* one
    goes first (an unacknowledged alarm is dropped only when every kept alarm is one)."""

    ALARM = "alarm"
    SEVERITIES = ("info", "warning", "alarm")
    #: an alarm repeating the newest one within this is counted on it, not kept again (s)
    REPEAT_WINDOW_S = 60.0
    #: ... among this many of the newest alarms (a burst interleaves a few kinds)
    REPEAT_LOOKBACK = 8

    def __init__(self, maxlen: int = 2000, alarms_maxlen: int = 1000) -> None:
        self._lock = threading.Lock()
        self._events: deque[dict[str, Any]] = deque(maxlen=maxlen)
        self._alarms: list[dict[str, Any]] = []
        self._alarms_maxlen = alarms_maxlen
        self._next_id = 1

    @classmethod
    def is_alarm(cls, event: dict[str, Any]) -> bool:
        return event["severity"] == cls.ALARM or event["needs_ack"]

    def add(self, kind: str, text: str, *, who: str = "", severity: str = "info",
            needs_ack: bool = False, t_s: float | None = None) -> dict[str, Any]:
        """Append an event (``kind``: command, refused, state, fault, run, campaign, service,
        control; ``severity``: info, warning, alarm)."""
        now = time.time()
        with self._lock:
            event = {"id": self._next_id, "wall_s": now, "utc": _utc(now), "t_s": t_s,
                     "kind": kind, "severity": severity, "who": who, "text": text,
                     "needs_ack": needs_ack, "acked_by": None, "acked_utc": None}
            if self.is_alarm(event):
                kept = self._keep_alarm(event)
                if kept is not event:       # counted on the alarm it repeats (no new id)
                    return dict(kept)
            else:
                self._events.append(event)
            self._next_id += 1
        log.info("%s %s%s", kind, text, f" (by {who})" if who else "")
        return event

    def _keep_alarm(self, event: dict[str, Any]) -> dict[str, Any]:
        """Keep ``event`` among the alarms; one that repeats an unacknowledged alarm among
        the newest ``REPEAT_LOOKBACK`` (same kind and text, within ``REPEAT_WINDOW_S``: a
        burst of e-stops, each an e-stop alarm and a fault transition, a held key) is counted
        on it instead (``repeats``, ``last_utc``, the last ``who``), so a flood cannot push
        the other alarms out. Returns the entry that holds it."""
        for last in reversed(self._alarms[-self.REPEAT_LOOKBACK:]):
            if (last["acked_by"] is None and last["kind"] == event["kind"]
                    and last["text"] == event["text"]
                    and event["wall_s"] - last.get("last_wall_s", last["wall_s"])
                    <= self.REPEAT_WINDOW_S):
                last["repeats"] = last.get("repeats", 0) + 1
                last["last_wall_s"], last["last_utc"] = event["wall_s"], event["utc"]
                if event["who"]:
                    last["last_who"] = event["who"]
                return last
        if len(self._alarms) >= self._alarms_maxlen:
            acked = next((i for i, e in enumerate(self._alarms) if e["acked_by"] is not None), 0)
            del self._alarms[acked]
        self._alarms.append(event)
        return event

    def list(self, since_id: int = 0, limit: int = 500,
             severity: str | None = None) -> list[dict[str, Any]]:
        """Events with id > ``since_id``, oldest first (at most ``limit``, the newest); only
        those of ``severity`` when given (``alarm``: every alarm kept, however many routine
        entries came after it)."""
        with self._lock:
            if severity == self.ALARM:
                kept: Any = self._alarms
            else:
                kept = sorted([*self._events, *self._alarms], key=lambda e: e["id"])
            out = [dict(e) for e in kept if e["id"] > since_id
                   and (severity is None or e["severity"] == severity or
                        (severity == self.ALARM and e["needs_ack"]))]
        return out[-limit:]

    def acknowledge(self, event_id: int, who: str) -> dict[str, Any]:
        """Mark an event acknowledged by ``who``; raises KeyError for an unknown id."""
        with self._lock:
            for e in (*self._alarms, *self._events):
                if e["id"] == event_id:
                    if e["acked_by"] is None:
                        e["acked_by"], e["acked_utc"] = who, _utc(time.time())
                    return dict(e)
        raise KeyError(f"no event {event_id}")

    def unacknowledged(self) -> int:
        with self._lock:
            return sum(1 for e in self._alarms if e["needs_ack"] and e["acked_by"] is None)


class ArmDisplay:
    """Lifting-arm quantities for display: laser reading -> lifting-end displacement, gauge
    microstrain -> bending stress (E of the model material), and the allowable stresses,
    from the arm model (``config/arm.toml``, the twin's file)."""

    def __init__(self, params: ArmParams):
        self.e_pa, self.standoff_mm = params.e_pa, params.laser_standoff_mm
        self.tension_mpa = params.allowable_tension_mpa
        self.compression_mpa = params.allowable_compression_mpa

    @classmethod
    def load(cls, path: str | Path | None = None) -> "ArmDisplay":
        """From config/arm.toml (or ``path``); raises ConfigError naming the file and the
        field: a dashboard never shows stresses against made-up allowables."""
        return cls(load_arm_params(path))

    def displacement_mm(self, laser_mm: float | None) -> float | None:
        """Upward displacement of the lifting end: the laser looks up from the floor."""
        return None if laser_mm is None else round(float(laser_mm) - self.standoff_mm, 4)

    def stress_mpa(self, microstrain: dict | None) -> dict[str, float] | None:
        """σ = E·ε per gauge channel, MPa (tension positive)."""
        if not microstrain:
            return None
        return {k: round(self.e_pa * float(v) * 1e-12, 4) for k, v in microstrain.items()}

    def limits(self) -> dict[str, float]:
        return {"allowable_tension_mpa": round(self.tension_mpa, 2),
                "allowable_compression_mpa": round(self.compression_mpa, 2),
                "e_mpa": self.e_pa / 1e6}


def _utc(unix_s: float) -> str:
    return datetime.fromtimestamp(unix_s, timezone.utc).isoformat(timespec="milliseconds")


def allowed(state: State) -> list[str]:
    from seabench.bench.loop.safety import _ALLOWED
    return sorted(cmd for cmd, states in _ALLOWED.items() if state in states)


def device_health(rt: Runtime) -> dict[str, Any]:
    for _ in range(3):  # a deque mutated by the bench thread mid-read: read it again
        try:
            stats = rt.devices.stats()
            break
        except RuntimeError:
            continue
    else:
        return {}
    now = time.time()
    for bus in stats.values():
        for dev in bus["devices"].values():
            seen = dev.get("last_seen_wall")
            dev["age_s"] = None if seen is None else round(now - seen, 3)
            dev["healthy"] = seen is not None and now - seen < 2.0
    return stats


POSE_KEYS = ("surge_mm", "sway_mm", "heave_mm", "roll_deg", "pitch_deg", "yaw_deg")


def pose_display(pose: np.ndarray) -> dict[str, float | None]:
    """Pose (m, rad) -> {surge_mm, sway_mm, heave_mm, roll_deg, pitch_deg, yaw_deg}."""
    p = np.asarray(pose, dtype=float)
    return dict(zip(POSE_KEYS, rounded(np.concatenate([p[:3] * 1e3, np.degrees(p[3:])]))))


def or_nan(value: float | None) -> float:
    return float("nan") if value is None else value


def rounded(values: np.ndarray, digits: int = 4) -> list[float | None]:
    return [None if not np.isfinite(v) else round(float(v), digits) for v in np.asarray(values)]
