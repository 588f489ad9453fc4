"""Vectorised PID over the legs, and the ``Controller`` protocol every leg controller follows.

Pure maths: no I/O, no clock. Time enters only as ``dt`` (s). Every array has shape ``(n,)``,
one entry per leg; scalars broadcast. Units are whatever the caller uses consistently; the leg
loop uses SI (error in m, error rate in m/s, output in m/s).

Control choices (documented once, shared by the fuzzy controller, which wraps this class):

* **Anti-windup: conditional integration (clamping).** The integrator is frozen on a leg while
  the output is saturated *and* the error would drive it further into saturation; it still
  integrates in the direction that leaves saturation, and it is itself kept inside the output
  limits. Recovery after a long saturation is therefore immediate: the output leaves the limit
  as soon as P + D do, instead of first unwinding a huge integral.
* **The integral accumulates ``Ki * e * dt``** (the I contribution, not the raw error sum), so
  gains that change every step (fuzzy self-tuning) never make the output jump.
* **Derivative on the filtered error rate.** The caller passes the error rate ``d_error``; the D
  term uses it through a first-order low-pass with time constant ``d_filter_s``. The leg
  setpoint is a smooth trajectory, so there is no setpoint kick to avoid, and using the error
  rate keeps the D term zero when the leg follows the trajectory exactly.
* **Bumpless start.** ``reset(initial_output)`` arms the controller so that the first step
  after it returns ``initial_output`` (as far as the limits allow): the integrator absorbs
  whatever P and D would add, and they then evolve continuously from there. A leg with
  ``ki == 0`` has no integrator to hold that offset, so bumpless start does not apply to it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

Limits = tuple[np.ndarray | float, np.ndarray | float]


@dataclass(frozen=True)
class PIDTerms:
    """The last P, I and D contributions, each shape ``(n,)``, in output units."""

    p: np.ndarray
    i: np.ndarray
    d: np.ndarray


@runtime_checkable
class Controller(Protocol):
    """What the leg loop needs from a feedback controller (PID or fuzzy self-tuning PID)."""

    @property
    def n(self) -> int: ...

    @property
    def output_limits(self) -> tuple[float, float]: ...

    def step(self, error: np.ndarray, d_error: np.ndarray, dt: float,
             limits: Limits | None = None) -> np.ndarray: ...

    def reset(self, initial_output: np.ndarray | float | None = None) -> None: ...

    @property
    def terms(self) -> PIDTerms: ...


def check_gain(name: str, value: np.ndarray | float) -> np.ndarray:
    """Return ``value`` as a float array; raise ValueError unless every entry is finite and >= 0."""
    arr = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f"{name} must be finite and >= 0 (allowed range [0, inf)), got {value!r}")
    return arr


def check_limits(name: str, limits: tuple[float, float]) -> tuple[float, float]:
    """Validate a ``(lo, hi)`` pair: numbers, not NaN, ``lo < hi``; raise ValueError otherwise."""
    try:
        lo, hi = (float(v) for v in limits)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair (lo, hi) of numbers, got {limits!r}") from None
    if math.isnan(lo) or math.isnan(hi) or not lo < hi:
        raise ValueError(f"{name} must satisfy lo < hi (neither NaN), got ({lo}, {hi})")
    return lo, hi


def float_vector(value: Any, n: int) -> np.ndarray:
    """``value`` (scalar or ``(n,)``) as a float vector of shape ``(n,)``, unchecked; a float
    vector of that shape is returned as it is (the loop's own: no conversion to pay for)."""
    if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == (n,):
        return value
    return np.broadcast_to(np.asarray(value, dtype=float), (n,))


def check_dt(dt: float) -> float:
    """Validate a time step in seconds: finite and > 0, else ValueError."""
    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be finite and > 0 s (allowed range (0, inf)), got {dt}")
    return dt


class PID:
    """PID controller for ``n`` legs at once, with clamping anti-windup and bumpless start.

    Args:
        n: number of legs (>= 1).
        kp, ki, kd: gains, each a scalar or shape ``(n,)``; units output/error, output/(error*s),
            output*s/error. ValueError if negative or not finite.
        output_limits: ``(lo, hi)`` with ``lo < hi`` (may be infinite); ValueError otherwise.
        d_filter_s: time constant of the low-pass on the error rate, >= 0 s (0 = no filter).
    """

    def __init__(self, n: int, kp: float, ki: float = 0.0, kd: float = 0.0, *,
                 output_limits: tuple[float, float] = (-math.inf, math.inf),
                 d_filter_s: float = 0.0) -> None:
        if int(n) != n or n < 1:
            raise ValueError(f"n must be an integer >= 1, got {n!r}")
        self._n = int(n)
        self.set_gains(kp, ki, kd)
        self.output_limits = check_limits("output_limits", output_limits)
        if not (math.isfinite(d_filter_s) and d_filter_s >= 0):
            raise ValueError(f"d_filter_s must be finite and >= 0 s, got {d_filter_s!r}")
        self.d_filter_s = float(d_filter_s)
        self.reset()

    @property
    def n(self) -> int:
        return self._n

    @property
    def gains(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Current ``(kp, ki, kd)``, each shape ``(n,)``."""
        return self._kp.copy(), self._ki.copy(), self._kd.copy()

    def set_gains(self, kp, ki, kd) -> None:
        """Replace the gains (scalars or ``(n,)``); ValueError if any is negative or not finite.

        Safe at any time: the integral stores the I contribution, so the output does not jump.
        """
        shape = (self._n,)
        self._kp = np.broadcast_to(check_gain("kp", kp), shape).astype(float)
        self._ki = np.broadcast_to(check_gain("ki", ki), shape).astype(float)
        self._kd = np.broadcast_to(check_gain("kd", kd), shape).astype(float)

    def reset(self, initial_output: np.ndarray | float | None = None) -> None:
        """Clear the state (integrator, derivative filter, terms).

        With ``initial_output`` (scalar or ``(n,)``, output units), the next ``step`` returns
        that value, clipped to the limits, on every leg with ``ki > 0``: bumpless enabling.
        Without it the integrator simply starts at zero.
        """
        zeros = np.zeros(self._n)
        self._integral = zeros.copy()
        self._d_filt = zeros.copy()
        self._terms = PIDTerms(zeros.copy(), zeros.copy(), zeros.copy())
        self._started = False
        self._bumpless = None
        if initial_output is not None:
            self._bumpless = self._vector("initial_output", initial_output).copy()

    @property
    def terms(self) -> PIDTerms:
        return self._terms

    @property
    def integral(self) -> np.ndarray:
        """The integrator state (the I contribution), shape ``(n,)``."""
        return self._integral.copy()

    def step(self, error, d_error, dt: float, limits: Limits | None = None) -> np.ndarray:
        """Advance one control period and return the output, shape ``(n,)``.

        Args:
            error: setpoint minus measurement, scalar or ``(n,)``.
            d_error: rate of change of ``error`` (per second), scalar or ``(n,)``.
            dt: time since the previous step, s (> 0).
            limits: optional ``(lo, hi)`` for this step only, scalars or ``(n,)``, ``lo <= hi``;
                they replace ``output_limits`` (the leg loop narrows them so that feedforward
                plus feedback stays inside the leg speed limit, and anti-windup sees that).
        Raises:
            ValueError: non-finite inputs, bad ``dt`` or ``lo > hi``.
        """
        dt = check_dt(dt)
        e = self._vector("error", error)
        de = self._vector("d_error", d_error)
        lo, hi = self._step_limits(limits)

        if not self._started or self.d_filter_s == 0.0:
            self._d_filt = de.copy()        # start the filter on the signal, not at zero
            self._started = True
        else:
            self._d_filt += dt / (self.d_filter_s + dt) * (de - self._d_filt)
        p = self._kp * e
        d = self._kd * self._d_filt

        if self._bumpless is not None:
            integral = np.where(self._ki > 0, self._bumpless - p - d, 0.0)
            self._bumpless = None
        else:
            integral = self._integral + self._ki * e * dt
            trial = p + integral + d
            winding = ((trial > hi) & (e > 0)) | ((trial < lo) & (e < 0))
            integral = np.where(winding, self._integral, integral)
        # (np.minimum/np.maximum: np.clip costs several times as much on small arrays)
        self._integral = np.minimum(np.maximum(integral, lo), hi)
        out = np.minimum(np.maximum(p + self._integral + d, lo), hi)
        self._terms = PIDTerms(p, self._integral.copy(), d)
        return out

    # -- helpers ------------------------------------------------------------------------
    def _vector(self, name: str, value) -> np.ndarray:
        arr = float_vector(value, self._n)
        if not np.isfinite(arr).all():
            raise ValueError(f"{name} must be finite, got {arr!r}")
        return arr

    def _step_limits(self, limits: Limits | None) -> tuple[np.ndarray | float, np.ndarray | float]:
        if limits is None:
            return self.output_limits
        lo, hi = float_vector(limits[0], self._n), float_vector(limits[1], self._n)
        if (np.isnan(lo) | np.isnan(hi) | (lo > hi)).any():
            raise ValueError(f"limits must satisfy lo <= hi (neither NaN), got {lo!r}, {hi!r}")
        return lo, hi
