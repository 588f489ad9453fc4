"""The per-leg position loop: feedforward velocity with latency preview, plus feedback.

Each control cycle the runtime reads every leg's position at ``t`` and writes a speed command
that takes effect ``latency_s`` later and is held for one loop period ``hold_s``; the drive's
speed loop then follows it with a lag of about ``lag_s`` (ASD-B2 speed loop: ~8 ms). The
runtime knows the trajectory ahead, so the timing is compensated in the feedforward:

* **Latency preview.** The feedforward is the *mean* velocity the leg needs over the interval
  the command will actually act on, ``[t + latency + lag, t + latency + lag + hold]``, i.e.
  ``(r(t + L + hold) - r(t + L)) / hold`` with ``L = latency + lag`` (``preview_target``). For a
  zero-order-held speed command into an integrator this is exact; using the velocity at ``t``
  instead would lag by ``latency + lag + hold/2`` (~70 ms at 15 Hz: 6 degrees at a 4 s period).
* **Feedback on the error at the sample time.** The feedback compares the measured position
  with ``r(t)``, the reference at the instant the measurement was taken, not with the previewed
  one: with an exact feedforward that error is zero, while comparing with ``r(t + L)`` would
  make the feedback add a second, velocity-proportional command on top of the feedforward.
* **Saturation.** ``speed = clip(feedforward + feedback, +-speed_limit)``. The feedback's own
  limits are narrowed each step to what is left of the speed limit after the feedforward (and
  to ``correction_limit_m_s``), so the controller's anti-windup sees the real saturation.

* **Reversal compensation** (``ReversalCompensation``, off unless configured). The drive
  closes its speed loop on the motor: at each reversal its PI integrator must swing the
  friction torque from one sign to the other, and meanwhile the motor falls behind the speed
  it is told by about ``2·r·T_c / (J·KVP·KVI)`` (the lost motion at the reversal, ~0.13 mm on
  the simulated bench's drives); the rod behind a single nut loses the backlash on top. Both
  are fed forward: when the previewed velocity changes sign, the command carries the lost
  travel ``reversal_m`` in the new direction over the period it acts on, and the reference
  leads by ``± backlash_m / 2`` (the motor must take up the gap before the rod moves). The
  direction switches linearly over ``switch_speed_m_s``, so a reversal spreads over the cycles
  where the speed is that small.

SI throughout: m, m/s, s. ``make_controller`` builds the feedback controller by name with the
default parameters below, tuned for the bench (see tests/test_controllers.py for the plant).
"""
from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import NamedTuple

import numpy as np

from seabench.controllers.fuzzy import FuzzySelfTuningPID
from seabench.controllers.pid import PID, Controller, PIDTerms, check_dt, float_vector

#: the drive's speed-loop lag the feedforward assumes (the default of ``[loop] drive_lag_s``):
#: the ASD-B2 speed loop as a first-order lag of ~8 ms (docs/devices.md, ASD-B2 speed loop [I]). An
#: assumption about the plant, kept apart from the simulated plant's own lag.
DRIVE_LAG_S = 0.008
LEG_SPEED_LIMIT_M_S = 0.5    # platform.leg_speed_max_mm_s default
CORRECTION_LIMIT_M_S = 0.05  # feedback authority: 10 % of the speed limit

# Tuned on a 15 Hz loop (66.7 ms), 30 ms read-to-write latency, 8 ms drive lag; see the report
# in tests/test_controllers.py. Error scale 1 mm / rate scale 10 mm/s put a following error at
# the edge of the fuzzy universe well before the 5 mm following-error trip.
# Kp = 5 /s sits near the critically damped gain of the sampled loop with a 30 ms delay
# (~5.4 /s) and stays well damped with a full-period delay; Ki = 2 /s^2 removes speed-scale
# errors without much overshoot. Encoder feedback is noise-free at 0.1 um, so the error rate
# needs no filter.
# The fuzzy tuner's scaling was retuned on the dynamic plant (sim/plant.py, 10 Hz, Table 7
# presets): there the following error is the drive's friction lost motion just after each
# reversal, 0.1-0.2 mm, which the old universe (1 mm, 10 mm/s) left in its ZO/PS terms, so
# fuzzy and PID differed by 1-5 %. With e at 0.1 mm and ec at 1 mm/s full scale a reversal
# reaches the PB terms, and kp_scale = 3 lets Kp rise to ~13 /s there for a cycle or two,
# while small errors keep the PID's gains; ki_scale stays 0.6, so Ki never reaches 0 and the
# bumpless start keeps its integrator. Measured side by side with PID+FF (bench perf
# tracking, README): worst-leg RMS following error 10-20 % lower; on the discrete plant of
# tests/test_controllers.py the mismatched case's worst errors fall from 0.73 %, 0.37 deg,
# 0.69 % to 0.48 %, 0.26 deg, 0.47 %.
DEFAULT_PARAMS: dict[str, dict[str, float]] = {
    "pid": {"kp": 5.0, "ki": 2.0, "kd": 0.0, "d_filter_s": 0.0},
    "fuzzy": {"kp0": 5.0, "ki0": 2.0, "kd0": 0.05, "kp_scale": 3.0, "ki_scale": 0.6,
              "kd_scale": 0.02, "e_full_scale": 0.0001, "ec_full_scale": 0.001,
              "d_filter_s": 0.0},
}


class Preview(NamedTuple):
    """What the leg loop needs from the trajectory for one cycle (arrays of shape (n,))."""

    position_m: np.ndarray       # reference at the feedback sample time t
    velocity_m_s: np.ndarray     # mean reference velocity over the interval the command acts on


def preview_target(trajectory_fn: Callable[[float], np.ndarray], t_s: float, latency_s: float,
                   hold_s: float, lag_s: float = DRIVE_LAG_S) -> Preview:
    """Reference position at ``t_s`` and the previewed feedforward velocity (see module doc).

    Args:
        trajectory_fn: leg positions (m, shape (n,)) as a function of time (s).
        t_s: time the feedback positions were read, s.
        latency_s: measured delay from reading the feedback to the command taking effect, s >= 0.
        hold_s: how long the command is held (the loop period), s > 0.
        lag_s: drive speed-loop lag added to the latency, s >= 0.
    Raises:
        ValueError: negative latency or lag, non-positive hold.
    """
    if not (latency_s >= 0 and lag_s >= 0):
        raise ValueError(f"latency_s and lag_s must be >= 0 s, got {latency_s}, {lag_s}")
    hold_s = check_dt(hold_s)
    start = t_s + latency_s + lag_s
    ahead = np.asarray(trajectory_fn(start), float)
    velocity = (np.asarray(trajectory_fn(start + hold_s), float) - ahead) / hold_s
    return Preview(np.asarray(trajectory_fn(t_s), float), velocity)


def make_controller(name: str, n: int, params: Mapping[str, float] | None = None) -> Controller:
    """Build the feedback controller ``"pid"`` or ``"fuzzy"`` for ``n`` legs.

    ``params`` overrides entries of ``DEFAULT_PARAMS[name]``; the output limits are
    ``+-CORRECTION_LIMIT_M_S`` unless ``output_limit_m_s`` is given.
    Raises:
        ValueError: unknown name, unknown parameter, or a parameter out of range.
    """
    if name not in DEFAULT_PARAMS:
        raise ValueError(f"controller must be one of {sorted(DEFAULT_PARAMS)}, got {name!r}")
    merged = dict(DEFAULT_PARAMS[name])
    limit = CORRECTION_LIMIT_M_S
    for key, value in (params or {}).items():
        if key == "output_limit_m_s":
            limit = float(value)
        elif key not in merged:
            raise ValueError(f"unknown parameter {key!r} for controller {name!r} "
                             f"(allowed: {', '.join(sorted(merged))}, output_limit_m_s)")
        else:
            merged[key] = float(value)
    if not (math.isfinite(limit) and limit > 0):
        raise ValueError(f"output_limit_m_s must be finite and > 0, got {limit}")
    cls = PID if name == "pid" else FuzzySelfTuningPID
    return cls(n, **merged, output_limits=(-limit, limit))


class ReversalCompensation(NamedTuple):
    """Feedforward of what a leg loses at each reversal of its velocity (module docstring).

    ``reversal_m``: travel fed forward in the new direction at each reversal (the drive's
    friction lost motion), >= 0; ``backlash_m``: the rod's play, the reference leads by half
    of it in the direction of travel, >= 0; ``switch_speed_m_s``: the speed over which the
    direction switches, > 0.
    """

    reversal_m: float = 0.0
    backlash_m: float = 0.0
    switch_speed_m_s: float = 1e-3

    def check(self) -> "ReversalCompensation":
        for name in ("reversal_m", "backlash_m", "switch_speed_m_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0) or (name == "switch_speed_m_s" and v == 0):
                raise ValueError(f"compensation {name} must be finite and "
                                 f"{'> 0' if name == 'switch_speed_m_s' else '>= 0'}, got {v!r}")
        return self

    def direction(self, velocity_m_s: np.ndarray) -> np.ndarray:
        """The smoothed direction of travel in [-1, 1]."""
        return np.clip(velocity_m_s / self.switch_speed_m_s, -1.0, 1.0)


class LegController:
    """Feedforward + feedback speed command for ``n`` legs.

    Args:
        controller: the feedback ``Controller`` (from ``make_controller``).
        speed_limit_m_s: leg speed limit, > 0.
        compensation: reversal feedforward (``ReversalCompensation``), None for none.
    Raises:
        ValueError: bad speed limit or compensation.
    """

    def __init__(self, controller: Controller,
                 speed_limit_m_s: float = LEG_SPEED_LIMIT_M_S,
                 compensation: ReversalCompensation | None = None) -> None:
        if not (math.isfinite(speed_limit_m_s) and speed_limit_m_s > 0):
            raise ValueError(f"speed_limit_m_s must be finite and > 0, got {speed_limit_m_s}")
        self.controller = controller
        self.speed_limit_m_s = float(speed_limit_m_s)
        self.compensation = compensation.check() if compensation else None
        self.reset()

    @property
    def n(self) -> int:
        return self.controller.n

    def reset(self, initial_speed_m_s: np.ndarray | float | None = None) -> None:
        """Forget the state (call it when the loop is enabled).

        With ``initial_speed_m_s`` (the speed the legs are actually commanded at, e.g. when
        taking over from a jog or taper mode mid-motion) the next command equals it: the
        feedback starts at ``initial - feedforward``. Without it the feedback starts from zero
        integral; pass nothing when the legs are at rest at the trajectory's start.
        """
        self._pending = initial_speed_m_s
        self._last_error: np.ndarray | None = None
        self._direction: np.ndarray | None = None
        self.compensation_m_s = np.zeros(self.n)
        self.controller.reset()
        self.following_error_m = np.zeros(self.n)

    def step(self, position_cmd_m, position_meas_m, velocity_ff_m_s, dt: float) -> np.ndarray:
        """One cycle: speed command (m/s, shape (n,)) inside +-speed_limit_m_s.

        Args:
            position_cmd_m: reference at the time the measurement was taken (``Preview``).
            position_meas_m: measured leg positions, m.
            velocity_ff_m_s: previewed feedforward velocity (``Preview``), m/s; 0 for no FF.
            dt: time since the previous cycle, s.
        Raises:
            ValueError: non-finite inputs or bad ``dt``.
        """
        dt = check_dt(dt)
        error = np.asarray(position_cmd_m, float) - np.asarray(position_meas_m, float)
        ff = float_vector(velocity_ff_m_s, self.n)
        if not (np.isfinite(error).all() and np.isfinite(ff).all()):
            raise ValueError("positions and feedforward velocity must be finite")
        if self.compensation is not None:
            error, ff = self._compensate(error, ff, dt)
        d_error = np.zeros(self.n) if self._last_error is None else (error - self._last_error) / dt
        self._last_error = error
        if self._pending is not None:
            # Bumpless enable: the first total command equals the requested initial speed.
            self.controller.reset(np.asarray(self._pending, float) - ff)
            self._pending = None
        lo, hi = self.controller.output_limits
        vmax = self.speed_limit_m_s
        fb_lo = np.minimum(np.maximum(lo, -vmax - ff), hi)
        fb_hi = np.maximum(np.minimum(hi, vmax - ff), lo)
        feedback = self.controller.step(error, d_error, dt, limits=(fb_lo, np.maximum(fb_hi, fb_lo)))
        self.following_error_m = error
        return np.minimum(np.maximum(ff + feedback, -vmax), vmax)

    def _compensate(self, error: np.ndarray, ff: np.ndarray,
                    dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Reversal feedforward: the reference leads by half the backlash in the direction
        of travel, and a change of direction feeds its lost travel forward in this command."""
        comp = self.compensation
        direction = comp.direction(ff)
        last = direction if self._direction is None else self._direction   # no kick at start
        self._direction = direction
        self.compensation_m_s = (direction - last) * (comp.reversal_m + comp.backlash_m) / (2 * dt)
        return error + direction * comp.backlash_m / 2, ff + self.compensation_m_s

    @property
    def terms(self) -> PIDTerms:
        return self.controller.terms
