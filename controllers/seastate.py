"""Deck motions for the platform to play: regular, Table 7 presets, irregular seas, profiles.

Every motion is pure maths of time: ``pose(t)``, ``velocity(t)`` and ``acceleration(t)`` take
a scalar or an array of times (s) and return an (N, 6) array in SI units, columns
``[surge, sway, heave (m), roll, pitch, yaw (rad)]`` (attitude rates are Euler-angle rates,
see ``controllers.kinematics``). Wrappers change scale (:func:`to_model_scale`) and fade a
motion in and out (:class:`Tapered`); :func:`sample` turns any motion into arrays.

The Table 7 presets live in ``controllers/presets.toml``; its comments give the reading of
each column of the paper's table.
"""
from __future__ import annotations

import csv
import io
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
from scipy.interpolate import CubicSpline, make_smoothing_spline

from seabench.controllers.constants import GRAVITY_M_S2
from seabench.drivers.errors import SeabenchError

DOFS = ("surge", "sway", "heave", "roll", "pitch", "yaw")
#: boundary units per DOF and the factor from them to SI
UNITS = ("mm", "mm", "mm", "deg", "deg", "deg")
TO_SI = np.array([1e-3] * 3 + [math.pi / 180.0] * 3)
PROFILE_HEADER = ("t_s", "surge_mm", "sway_mm", "heave_mm", "roll_deg", "pitch_deg", "yaw_deg")
_CHUNK = 4096  # samples per block when a motion sums many components
_FEW = 64      # up to this many times, ``pose`` alone is cheaper than all three states


class MotionError(SeabenchError, ValueError):
    """A motion definition (preset file, profile CSV, parameters) is invalid."""


@runtime_checkable
class Motion(Protocol):
    """A deck motion: (N, 6) SI arrays for an array of N times; ``duration_s`` may be inf."""

    duration_s: float

    def pose(self, t: Any) -> np.ndarray: ...
    def velocity(self, t: Any) -> np.ndarray: ...
    def acceleration(self, t: Any) -> np.ndarray: ...


def _times(t: Any) -> np.ndarray:
    return np.atleast_1d(np.asarray(t, dtype=float)).ravel()


def states(motion: Motion, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pose, velocity, acceleration) at times t; one pass where the motion offers it."""
    fn = getattr(motion, "states", None)
    if fn is not None:
        return fn(t)
    return motion.pose(t), motion.velocity(t), motion.acceleration(t)


class _FromStates:
    """pose / velocity / acceleration from a ``states(t)`` that computes all three at once."""

    def pose(self, t: Any) -> np.ndarray:
        return self.states(t)[0]

    def velocity(self, t: Any) -> np.ndarray:
        return self.states(t)[1]

    def acceleration(self, t: Any) -> np.ndarray:
        return self.states(t)[2]


class _Harmonic(_FromStates):
    """Sum of sinusoids: dof_d(t) = Re(sum_i Z[d, i] exp(j(w_i t))), with derivatives."""

    omega: np.ndarray  # (M,) rad/s
    z: np.ndarray      # (6, M) complex amplitudes, SI
    duration_s: float

    def states(self, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = _times(t)
        # pose, velocity, acceleration coefficients side by side: (M, 18)
        z = np.concatenate([self.z, 1j * self.omega * self.z, -(self.omega ** 2) * self.z]).T
        out = np.empty((t.size, 18))
        step = np.diff(t[:_CHUNK + 1])
        if t.size > 1 and np.allclose(np.diff(t), step[0], rtol=1e-9, atol=0):
            # uniform grid: exp(jw(t0 + k dt)) = exp(jw t0) exp(jw k dt), so one block of
            # exponentials serves every chunk and only the phases of z change per chunk
            block = np.exp(1j * np.outer(np.arange(min(_CHUNK, t.size)) * step[0], self.omega))
            for lo in range(0, t.size, _CHUNK):
                n = min(_CHUNK, t.size - lo)
                out[lo:lo + n] = (block[:n] @ (np.exp(1j * self.omega * t[lo])[:, None] * z)).real
        else:
            for lo in range(0, t.size, _CHUNK):
                out[lo:lo + _CHUNK] = (np.exp(1j * np.outer(t[lo:lo + _CHUNK], self.omega)) @ z).real
        return out[:, :6], out[:, 6:12], out[:, 12:]

    def pose(self, t: Any) -> np.ndarray:
        t = _times(t)
        if t.size > _FEW:
            return self.states(t)[0]
        return (np.exp(1j * np.outer(t, self.omega)) @ self.z.T).real  # the loop's few times


class RegularMotion(_Harmonic):
    """One sinusoid per DOF: ``amplitude * sin(2 pi t / period_s + phase_rad)``.

    ``amplitude`` (6,) in m / rad, ``period_s`` (6,) (ignored where the amplitude is 0),
    ``phase_rad`` (6,). Raises MotionError for a non-positive period on a moving DOF.
    """

    def __init__(self, amplitude: Any, period_s: Any, phase_rad: Any = 0.0,
                 duration_s: float = math.inf):
        self.amplitude = np.broadcast_to(np.asarray(amplitude, dtype=float), (6,)).copy()
        self.period_s = np.broadcast_to(np.asarray(period_s, dtype=float), (6,)).copy()
        self.phase_rad = np.broadcast_to(np.asarray(phase_rad, dtype=float), (6,)).copy()
        moving = self.amplitude != 0
        if np.any(~(self.period_s[moving] > 0)):
            bad = [DOFS[i] for i in np.flatnonzero(moving & ~(self.period_s > 0))]
            raise MotionError(f"period must be > 0 s for moving DOF(s): {', '.join(bad)}")
        self.duration_s = float(duration_s)
        self.omega = np.where(moving, 2 * np.pi / np.where(moving, self.period_s, 1.0), 0.0)
        # A sin(wt + p) = Re(-j A e^{jp} e^{jwt}); one component per DOF on the diagonal
        self.z = np.diag(-1j * self.amplitude * np.exp(1j * self.phase_rad))

    @classmethod
    def from_units(cls, source: str = "<arguments>", **table: Any) -> "RegularMotion":
        """From boundary units: ``heave_mm=18, heave_period_s=6, pitch_deg=2, pitch_period_s=10,
        pitch_phase_deg=0, duration_s=120`` (any DOF). Raises MotionError naming an unknown key."""
        def num(key: str, default: float) -> float:
            value = table.get(key, default)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise MotionError(f"{source}: {key} must be a number, got {value!r}")
            return float(value)

        known = {"duration_s", "sea_state"} | {f"{d}_{k}" for d, u in zip(DOFS, UNITS)
                                                for k in (u, "period_s", "phase_deg")}
        unknown = sorted(set(table) - known)
        if unknown:
            raise MotionError(f"{source}: unknown key(s) {', '.join(unknown)} "
                              f"(expected e.g. heave_mm, heave_period_s, heave_phase_deg, duration_s)")
        amp = np.array([num(f"{d}_{u}", 0.0) for d, u in zip(DOFS, UNITS)]) * TO_SI
        per = np.array([num(f"{d}_period_s", 0.0) for d in DOFS])
        ph = np.radians([num(f"{d}_phase_deg", 0.0) for d in DOFS])
        try:
            return cls(amp, per, ph, num("duration_s", math.inf))
        except MotionError as err:
            raise MotionError(f"{source}: {err}") from None


# -- Table 7 presets ----------------------------------------------------------------------
def load_presets(text: str | None = None, source: str = "controllers/presets.toml") -> dict[str, RegularMotion]:
    """All presets from ``presets.toml`` (or TOML ``text``). Raises MotionError naming the file."""
    if text is None:
        text = resources.files("seabench.controllers").joinpath("presets.toml").read_text(encoding="utf-8")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise MotionError(f"{source}: not valid TOML: {err}") from None
    return {name: RegularMotion.from_units(f"{source} [{name}]", **table) for name, table in data.items()}


def preset(name: str) -> RegularMotion:
    """A Table 7 preset: ``slight``, ``moderate`` or ``rough``. Raises MotionError if unknown."""
    presets = load_presets()
    if name not in presets:
        raise MotionError(f"unknown preset {name!r} (presets: {', '.join(presets)})")
    return presets[name]


# -- irregular sea ------------------------------------------------------------------------
def jonswap(omega_rad_s: Any, hs_m: float, tp_s: float, gamma: float = 3.3) -> np.ndarray:
    """JONSWAP wave spectrum S(omega) in m^2 s/rad (DNV-RP-C205 form); gamma=1 is Pierson-Moskowitz.

    The normalisation 1 - 0.287 ln(gamma) keeps m0 = Hs^2/16 within ~2 % for 1 <= gamma <= 7.
    """
    w = np.asarray(omega_rad_s, dtype=float)
    wp = 2 * np.pi / tp_s
    sigma = np.where(w <= wp, 0.07, 0.09)
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        pm = 5.0 / 16.0 * hs_m ** 2 * wp ** 4 * w ** -5.0 * np.exp(-1.25 * (w / wp) ** -4.0)
        peak = gamma ** np.exp(-((w - wp) ** 2) / (2 * sigma ** 2 * wp ** 2))
    return np.where(w > 0, (1 - 0.287 * np.log(gamma)) * pm * peak, 0.0)


def pierson_moskowitz(omega_rad_s: Any, hs_m: float, tp_s: float) -> np.ndarray:
    """Pierson-Moskowitz spectrum (fully developed sea), m^2 s/rad."""
    return jonswap(omega_rad_s, hs_m, tp_s, gamma=1.0)


@dataclass(frozen=True)
class DeckRAO:
    """Simple response amplitude operators of a long barge to a long-crested wave train.

    heave follows the wave elevation (m/m); surge and sway follow the horizontal orbital motion
    of the surface (m/m); pitch and roll follow the wave slope k*a (rad/rad). A hull cannot
    follow waves shorter than itself, so the slope's k is rolled off as
    k / (1 + (k L / 2 pi)^2) with L = hull_length_m: unchanged for long waves, capped at pi/L
    (at a wavelength of L) and falling as 1/k beyond. Yaw is not excited. 0 switches a DOF off.
    """

    surge: float = 0.0
    sway: float = 0.0
    heave: float = 1.0
    roll: float = 0.0
    pitch: float = 1.0
    hull_length_m: float = 150.0


@runtime_checkable
class TransferSource(Protocol):
    """Complex RAOs of a deck point (``controllers.rao``): ``transfer(omega, heading_deg)``
    gives (6, n) responses (m/m, rad/m, +iwt) to a unit wave whose phase is zero at the sea's
    origin."""

    def transfer(self, omega_rad_s: Any, heading_deg: float) -> np.ndarray: ...


class IrregularSea(_Harmonic):
    """Prototype-scale deck motion from a JONSWAP sea (Hs m, Tp s, gamma) through a DeckRAO.

    ``n_components`` sinusoids between 0.5 and 5 times the peak frequency, each at a random
    frequency inside its bin and with a random phase, both from ``numpy.random.default_rng(seed)``:
    the same seed gives the same trajectory. Wrap in :func:`to_model_scale` for the bench.
    ``rao`` may instead be a :class:`TransferSource` (an RAO table's deck point, see
    ``controllers.rao``) for waves travelling towards ``heading_deg`` (180: head seas); the
    waves are the same for the same seed, only the response differs.
    """

    def __init__(self, hs_m: float, tp_s: float, gamma: float = 3.3, *, seed: int = 0,
                 rao: DeckRAO | TransferSource = DeckRAO(), n_components: int = 256,
                 duration_s: float = math.inf, heading_deg: float = 180.0):
        if not (hs_m > 0 and tp_s > 0 and gamma >= 1 and n_components >= 1):
            raise MotionError(f"need hs_m > 0, tp_s > 0, gamma >= 1, n_components >= 1 "
                              f"(got {hs_m}, {tp_s}, {gamma}, {n_components})")
        self.hs_m, self.tp_s, self.gamma, self.seed, self.rao = hs_m, tp_s, gamma, seed, rao
        self.duration_s = float(duration_s)
        rng = np.random.default_rng(seed)
        wp = 2 * np.pi / tp_s
        edges = np.linspace(0.5 * wp, 5.0 * wp, n_components + 1)
        dw = np.diff(edges)
        # jittered frequencies stop the sum repeating every 2 pi / dw
        self.omega = edges[:-1] + rng.uniform(0, 1, n_components) * dw
        phase = rng.uniform(0, 2 * np.pi, n_components)
        self.amplitude_m = np.sqrt(2 * jonswap(self.omega, hs_m, tp_s, gamma) * dw)
        self.heading_deg = float(heading_deg)
        if not isinstance(rao, DeckRAO):
            h = np.asarray(rao.transfer(self.omega, self.heading_deg), dtype=complex)
            if h.shape != (6, n_components) or not np.all(np.isfinite(h)):
                raise MotionError(f"an RAO source must give finite (6, {n_components}) "
                                  f"responses, got shape {h.shape}")
            self.z = h * (self.amplitude_m * np.exp(1j * phase))
            return
        k = self.omega ** 2 / GRAVITY_M_S2  # deep-water dispersion
        k = k / (1 + (k * rao.hull_length_m / (2 * np.pi)) ** 2)  # hull averages short waves
        # elevation a cos(th) = Re(a e^{j th}); orbital a sin(th) -> -j a; slope -k a sin(th) -> j k a
        a = self.amplitude_m * np.exp(1j * phase)
        self.z = np.stack([-1j * rao.surge * a, -1j * rao.sway * a, rao.heave * a,
                           1j * rao.roll * k * a, 1j * rao.pitch * k * a, 0 * a])

    @property
    def m0_m2(self) -> float:
        """Variance of the synthesised wave elevation (m^2); Hs = 4 sqrt(m0)."""
        return float(np.sum(self.amplitude_m ** 2) / 2)


# -- measured or designed profiles ----------------------------------------------------------
class ProfileMotion:
    """A motion from a table of samples, through a cubic spline (C2) and its derivatives.

    ``smoothing=None`` interpolates the rows exactly (designed profiles). For measured,
    noisy profiles give ``smoothing`` (scipy ``make_smoothing_spline`` lam, in s^3 roughly:
    larger is smoother), since differentiating noise twice would swamp the acceleration.
    Time is shifted so the first row is t = 0; outside the table the pose holds the end values
    with zero velocity and acceleration. Build with :meth:`from_csv` / :meth:`from_csv_text`.
    """

    def __init__(self, t_s: Any, pose: Any, smoothing: float | None = None):
        t, p = np.asarray(t_s, dtype=float), np.asarray(pose, dtype=float)
        if t.ndim != 1 or t.size < 2 or p.shape != (t.size, 6) or np.any(np.diff(t) <= 0):
            raise MotionError("profile needs >= 2 rows of strictly increasing time and (N, 6) poses")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))):
            raise MotionError("profile times and poses must be finite numbers")
        self.duration_s = float(t[-1] - t[0])
        spline = (CubicSpline(t - t[0], p, axis=0) if smoothing is None
                  else make_smoothing_spline(t - t[0], p, lam=smoothing, axis=0))
        self._deriv = (spline, spline.derivative(1), spline.derivative(2))

    @classmethod
    def from_csv_text(cls, text: str, source: str = "<profile>",
                      smoothing: float | None = None, *,
                      max_rows: int | None = None) -> "ProfileMotion":
        """Parse ``t_s,surge_mm,sway_mm,heave_mm,roll_deg,pitch_deg,yaw_deg`` rows.

        Raises MotionError naming source, line and column for a wrong header, a value that is
        not a finite number, a time that does not increase, or more than ``max_rows`` rows
        (counted before parsing). No message quotes the text: a profile may come from a client.
        """
        if max_rows is not None and text.count("\n") > max_rows:
            raise MotionError(f"{source}: more than {max_rows} rows (the configured limit "
                              f"[limits] max_profile_rows)")
        rows = list(csv.reader(io.StringIO(text)))
        header = tuple(c.strip() for c in rows[0]) if rows else ()
        if header != PROFILE_HEADER:
            raise MotionError(f"{source} line 1: header must be {','.join(PROFILE_HEADER)} "
                              f"(got {len(header)} column(s), not these names)")
        data: list[list[float]] = []
        for lineno, row in enumerate(rows[1:], start=2):
            if not row or all(not c.strip() for c in row):
                continue
            if len(row) != 7:
                raise MotionError(f"{source} line {lineno}: expected 7 columns, got {len(row)}")
            values = [_number(c, source, lineno, name) for c, name in zip(row, PROFILE_HEADER)]
            if data and values[0] <= data[-1][0]:
                raise MotionError(f"{source} line {lineno}, column t_s: time {values[0]:g} s does "
                                  f"not increase (previous row {data[-1][0]:g} s)")
            data.append(values)
        if len(data) < 2:
            raise MotionError(f"{source}: needs at least 2 data rows, got {len(data)}")
        arr = np.array(data)
        return cls(arr[:, 0], arr[:, 1:] * TO_SI, smoothing)

    @classmethod
    def from_csv(cls, path: str | Path, smoothing: float | None = None, *,
                 max_bytes: int | None = None, max_rows: int | None = None) -> "ProfileMotion":
        """Read and parse a CSV file (see :meth:`from_csv_text`). Raises MotionError."""
        return cls.from_csv_text(read_profile_text(path, max_bytes), str(path), smoothing,
                                 max_rows=max_rows)

    def _eval(self, t: Any, order: int) -> np.ndarray:
        t = _times(t)
        inside = (t >= 0) & (t <= self.duration_s)
        out = self._deriv[order](np.clip(t, 0, self.duration_s))
        return out if order == 0 else np.where(inside[:, None], out, 0.0)

    def pose(self, t: Any) -> np.ndarray:
        return self._eval(t, 0)

    def velocity(self, t: Any) -> np.ndarray:
        return self._eval(t, 1)

    def acceleration(self, t: Any) -> np.ndarray:
        return self._eval(t, 2)


def read_profile_text(path: str | Path, max_bytes: int | None = None) -> str:
    """The text of a profile file, refused above ``max_bytes`` before it is read whole.
    Raises MotionError naming the file (cannot read, too large, not UTF-8)."""
    try:
        with open(path, "rb") as f:
            data = f.read() if max_bytes is None else f.read(max_bytes + 1)
    except OSError as err:
        raise MotionError(f"{path}: cannot read: {err.strerror}") from None
    if max_bytes is not None and len(data) > max_bytes:
        raise MotionError(f"{path}: larger than {max_bytes} bytes (the configured limit "
                          f"[limits] max_profile_bytes)")
    return decode_profile(data, str(path))


def decode_profile(data: bytes, source: str = "<profile>") -> str:
    """UTF-8 text of a profile; raises MotionError naming the first bad byte and its offset."""
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise MotionError(f"{source}: not UTF-8 text (byte 0x{data[err.start]:02x} at offset "
                          f"{err.start})") from None


def _number(cell: str, source: str, lineno: int, column: str) -> float:
    """A finite float; the message names line and column, never the cell's text."""
    try:
        value = float(cell)
    except ValueError:
        raise MotionError(f"{source} line {lineno}, column {column}: not a number") from None
    if not math.isfinite(value):
        raise MotionError(f"{source} line {lineno}, column {column}: not finite (nan or inf)")
    return value


# -- wrappers -------------------------------------------------------------------------------
@dataclass(frozen=True)
class ModelScale(_FromStates):
    """A prototype motion seen at model scale (Table 5): lengths / C_L, times / sqrt(C_L),
    angles unchanged. So velocities scale by 1/sqrt(C_L) and accelerations are unchanged."""

    prototype: Motion
    c_l: float = 50.0
    _len: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not self.c_l > 0:
            raise MotionError(f"c_l must be > 0, got {self.c_l}")
        object.__setattr__(self, "_len", np.array([1 / self.c_l] * 3 + [1.0] * 3))

    @property
    def duration_s(self) -> float:
        return self.prototype.duration_s / math.sqrt(self.c_l)

    def states(self, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s = math.sqrt(self.c_l)
        p, v, a = states(self.prototype, _times(t) * s)  # model time t is prototype time t*sqrt(C_L)
        return p * self._len, v * self._len * s, a * self._len * self.c_l

    def pose(self, t: Any) -> np.ndarray:
        return self.prototype.pose(_times(t) * math.sqrt(self.c_l)) * self._len


def to_model_scale(motion: Motion, c_l: float = 50.0) -> ModelScale:
    """Convert a prototype-scale motion to the 1:c_l model (see :class:`ModelScale`)."""
    return ModelScale(motion, c_l)


def _smoothstep(u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quintic 10u^3 - 15u^4 + 6u^5 and its first two derivatives in u (all 0 at u = 0, 1)."""
    u = np.clip(u, 0.0, 1.0)
    return (u ** 3 * (10 - 15 * u + 6 * u ** 2), 30 * u ** 2 * (1 - u) ** 2,
            60 * u * (1 - u) * (1 - 2 * u))


@dataclass(frozen=True)
class Tapered(_FromStates):
    """``motion`` faded in over ``taper_in_s`` and out over ``taper_out_s``, zero outside
    ``[0, duration_s]``. The quintic envelope has zero slope and curvature at both ends, so
    pose, velocity and acceleration all start and end at exactly zero: no step for the legs.

    ``duration_s`` defaults to the motion's own (then it must be finite). Raises MotionError.
    """

    motion: Motion
    taper_in_s: float
    taper_out_s: float
    duration_s: float | None = None  # filled in from the motion when None

    def __post_init__(self) -> None:
        d = self.motion.duration_s if self.duration_s is None else float(self.duration_s)
        object.__setattr__(self, "duration_s", d)
        if not (math.isfinite(d) and self.taper_in_s >= 0 and self.taper_out_s >= 0
                and self.taper_in_s + self.taper_out_s <= d):
            raise MotionError(f"tapers {self.taper_in_s} s + {self.taper_out_s} s need a finite "
                              f"duration at least as long (got {d} s)")

    def _envelope(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        w, dw, ddw = np.ones_like(t), np.zeros_like(t), np.zeros_like(t)
        for start, length, sign in ((0.0, self.taper_in_s, 1.0),
                                    (self.duration_s, self.taper_out_s, -1.0)):
            if length > 0:  # fade-out is the fade-in mirrored about the end
                s, ds, dds = _smoothstep(sign * (t - start) / length)
                w, dw, ddw = (w * s, dw * s + w * sign * ds / length,
                              ddw * s + 2 * dw * sign * ds / length + w * dds / length ** 2)
        outside = (t < 0) | (t > self.duration_s)
        return tuple(np.where(outside, 0.0, x)[:, None] for x in (w, dw, ddw))  # type: ignore

    def states(self, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = _times(t)
        p, v, a = states(self.motion, t)
        w, dw, ddw = self._envelope(t)
        return w * p, dw * p + w * v, ddw * p + 2 * dw * v + w * a

    def pose(self, t: Any) -> np.ndarray:
        t = _times(t)
        w = np.ones_like(t)
        for start, length, sign in ((0.0, self.taper_in_s, 1.0),
                                    (self.duration_s, self.taper_out_s, -1.0)):
            if length > 0:
                # (np.minimum/np.maximum: np.clip costs several times as much on few times)
                u = np.minimum(np.maximum(sign * (t - start) / length, 0.0), 1.0)
                w *= u ** 3 * (10 - 15 * u + 6 * u ** 2)     # _smoothstep's value alone
        w[(t < 0) | (t > self.duration_s)] = 0.0
        return w[:, None] * self.motion.pose(t)


def preview(motion: Motion, t: Any, horizon_s: float) -> np.ndarray:
    """The pose ``horizon_s`` ahead of each time in ``t`` ((N, 6), SI), for feedforward."""
    return motion.pose(_times(t) + horizon_s)


def sample(motion: Motion, rate_hz: float, duration_s: float | None = None
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(t, pose, velocity, acceleration) at ``rate_hz`` from 0 to ``duration_s`` inclusive.

    ``duration_s`` defaults to the motion's; raises MotionError if that is infinite.
    """
    d = motion.duration_s if duration_s is None else float(duration_s)
    if not (rate_hz > 0 and math.isfinite(d) and d >= 0):
        raise MotionError(f"sample needs rate_hz > 0 and a finite duration (got {rate_hz} Hz, "
                          f"{d} s): give duration_s or wrap the motion in Tapered")
    t = np.arange(int(math.floor(d * rate_hz + 1e-9)) + 1) / rate_hz
    return (t, *states(motion, t))


def to_units(pose: Any) -> np.ndarray:
    """SI pose array (..., 6) to boundary units: mm for translations, degrees for angles."""
    return np.asarray(pose, dtype=float) / TO_SI
