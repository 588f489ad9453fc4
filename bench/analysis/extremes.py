"""Short-term extreme-value statistics of Monte-Carlo sweeps (issue 15, part 3).

A sweep plays many irregular-sea realisations of one sea state; each realisation gives one
maximum per measurement (the largest lifting-end deformation, the largest stress at section B
in one "3-hour" record). This module fits those per-realisation maxima with a Gumbel and a
generalised extreme value (GEV) distribution by maximum likelihood, as offshore practice does
for short-term extreme response, and gives:

* the parameters with parametric-bootstrap confidence intervals (an injected
  ``numpy.random.Generator`` makes them reproducible; the work is bounded by ``N_BOOT_MAX``);
* the most probable maximum (MPM, the mode of the fitted distribution of the maximum) and the
  values exceeded with chosen probabilities in one realisation, each with its interval;
* the spectral estimate of a linear (Gaussian, narrow-band) response, σ·√(2 ln N) (the
  Rayleigh MPM over N cycles) and the Cartwright-Longuet-Higgins expected maximum
  σ·(√(2 ln N) + γ/√(2 ln N)), with N from a zero-upcrossing count or from duration / Tz;
* an exceedance table (Gringorten plotting positions) and an exceedance plot on the Gumbel
  reduced-variate axis;
* the scaling of a fit to prototype by the Table 5 similitude laws;
* ``summarise``: one JSON-ready row per measurement and sea state.

GEV shape convention: this module reports ξ in the conventional (hydrology, DNV) sign,
F(x) = exp(-(1 + ξ (x-μ)/σ)^(-1/ξ)): ξ > 0 is a heavy Fréchet tail, ξ = 0 is Gumbel, ξ < 0 a
bounded Weibull tail. ``scipy.stats.genextreme`` uses the opposite sign, ``c = -ξ``.

Everything is pure (no clock, no files) except ``plot_exceedance``, which writes the PNG it is
asked to. Values keep the units they come in (model scale unless ``to_prototype`` was applied).
"""
from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy import optimize, stats
from scipy.integrate import trapezoid as _trapezoid   # numpy 1.26 has no np.trapezoid

from seabench.bench.analysis.similitude import Similitude, canonical_quantity

#: fewest finite maxima a fit accepts (two or three parameters from fewer is guesswork)
MIN_MAXIMA = 10
#: default and bounds of the parametric-bootstrap size (each replicate is one refit)
N_BOOT_DEFAULT = 200
N_BOOT_MIN = 20
N_BOOT_MAX = 2000
#: default two-sided confidence level of the intervals
CONFIDENCE_DEFAULT = 0.90
#: default exceedance probabilities in one realisation of the reported quantiles
EXCEEDANCE_P_DEFAULT: tuple[float, ...] = (0.1, 0.01)
#: Gringorten plotting position constant, F_i = (i - a) / (n + 1 - 2a), unbiased for Gumbel
GRINGORTEN_A = 0.44
#: Euler-Mascheroni constant of the expected maximum
EULER_GAMMA = float(np.euler_gamma)
#: below this |ξ| the GEV formulas take their Gumbel limits (the exact forms lose digits)
_XI_TINY = 1e-6

DISTRIBUTIONS = ("gumbel", "gev")


# -- validation -----------------------------------------------------------------------------
def _finite_maxima(maxima: Any, field_name: str) -> tuple[np.ndarray, int]:
    """(the finite maxima as float64, how many NaN were dropped); raises ValueError.

    NaN counts as missing (a failed case), and is dropped and counted. ±inf is refused: an
    infinite maximum is a diverged realisation, and dropping it would bias the extremes low.
    """
    x = np.asarray(maxima, dtype=float).ravel()
    n_nan = int(np.count_nonzero(np.isnan(x)))
    if np.any(np.isinf(x)):
        raise ValueError(f"{field_name}: {int(np.count_nonzero(np.isinf(x)))} infinite "
                         "maxima (diverged realisations?); maxima must be finite or NaN")
    x = x[~np.isnan(x)]
    if x.size < MIN_MAXIMA:
        raise ValueError(f"{field_name}: {x.size} finite maxima (of {x.size + n_nan} given); "
                         f"a fit needs at least {MIN_MAXIMA}")
    if np.ptp(x) <= 0:
        raise ValueError(f"{field_name}: all {x.size} maxima equal ({x[0]:g}); "
                         "nothing to fit")
    return x, n_nan


def _check_fit_args(confidence: float, n_boot: int, exceedance_p: Sequence[float],
                    rng: Any) -> tuple[float, ...]:
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator (got {type(rng).__name__}); "
                        "inject one, e.g. numpy.random.default_rng(seed)")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence {confidence!r} outside (0, 1)")
    if isinstance(n_boot, bool) or not isinstance(n_boot, (int, np.integer)) \
            or not N_BOOT_MIN <= n_boot <= N_BOOT_MAX:
        raise ValueError(f"n_boot {n_boot!r} outside {N_BOOT_MIN}..{N_BOOT_MAX} (an integer)")
    ps = tuple(float(p) for p in exceedance_p)
    if any(not 0.0 < p < 1.0 for p in ps):
        raise ValueError(f"exceedance_p {ps!r}: each probability must be in (0, 1)")
    return ps


# -- the result -----------------------------------------------------------------------------
def _qkey(p: float) -> str:
    """Interval key of the value exceeded with probability ``p`` (``x_p0.01``)."""
    return f"x_p{p:g}"


@dataclass(frozen=True)
class ExtremeFit:
    """A Gumbel or GEV fit of per-realisation maxima (treat the dicts as read-only).

    ``xi`` is the conventional GEV shape (ξ > 0 heavy tail; scipy's ``c`` is −ξ), 0 for a
    Gumbel fit. ``mpm`` is the mode of the fitted distribution; ``quantiles[i]`` is the value
    exceeded with probability ``exceedance_p[i]`` in one realisation. ``intervals`` maps
    ``location``, ``scale``, ``xi`` (GEV only), ``mpm`` and ``x_p<p>`` to (low, high) at
    ``confidence`` from ``n_boot`` parametric-bootstrap refits (``n_boot_failed`` more were
    tried and failed). ``frame`` is ``model`` or ``prototype`` (after ``to_prototype``).
    """

    distribution: str
    field: str
    n: int
    location: float
    scale: float
    xi: float
    log_likelihood: float
    mpm: float
    exceedance_p: tuple[float, ...]
    quantiles: tuple[float, ...]
    confidence: float
    intervals: dict[str, tuple[float, float]]
    n_boot: int
    n_boot_failed: int
    n_nan_dropped: int = 0
    frame: str = "model"
    quantity: str | None = None
    scale_ratio: float = 1.0

    @property
    def n_params(self) -> int:
        return 2 if self.distribution == "gumbel" else 3

    @property
    def aic(self) -> float:
        """Akaike information criterion, 2k − 2 ln L (lower is better, same data only)."""
        return 2.0 * self.n_params - 2.0 * self.log_likelihood

    def _frozen(self) -> Any:
        if self.distribution == "gumbel":
            return stats.gumbel_r(loc=self.location, scale=self.scale)
        return stats.genextreme(-self.xi, loc=self.location, scale=self.scale)

    def cdf(self, x: Any) -> np.ndarray:
        """Probability that one realisation's maximum is at most ``x``."""
        return np.asarray(self._frozen().cdf(x))

    def ppf(self, q: Any) -> np.ndarray:
        """The maximum not exceeded with probability ``q`` in one realisation."""
        return np.asarray(self._frozen().ppf(q))

    def quantile(self, p_exceed: float) -> float:
        """The value exceeded with probability ``p_exceed`` in one realisation."""
        return float(self.ppf(1.0 - p_exceed))

    def interval(self, name: str | float) -> tuple[float, float]:
        """The (low, high) interval of ``name``: a parameter, ``mpm`` or a p (float)."""
        key = _qkey(name) if isinstance(name, float) else name
        if key not in self.intervals:
            raise KeyError(f"no interval {name!r}; have {', '.join(self.intervals)}")
        return self.intervals[key]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (plain floats; NaN becomes None)."""
        def num(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        out: dict[str, Any] = {
            "distribution": self.distribution, "field": self.field, "n": self.n,
            "n_nan_dropped": self.n_nan_dropped, "frame": self.frame,
            "quantity": self.quantity, "scale_ratio": self.scale_ratio,
            "location": num(self.location), "scale": num(self.scale),
            "log_likelihood": num(self.log_likelihood), "aic": num(self.aic),
            "mpm": num(self.mpm), "confidence": self.confidence,
            "n_boot": self.n_boot, "n_boot_failed": self.n_boot_failed,
        }
        if self.distribution == "gev":
            out["xi"] = num(self.xi)
            out["xi_convention"] = "xi > 0 heavy (Frechet) tail; scipy genextreme c = -xi"
        out["intervals"] = {k: [num(lo), num(hi)] for k, (lo, hi) in self.intervals.items()}
        out["quantiles"] = [{"p_exceed": p, "value": num(v),
                             "interval": [num(c) for c in self.intervals[_qkey(p)]]}
                            for p, v in zip(self.exceedance_p, self.quantiles)]
        return out


# -- closed forms ---------------------------------------------------------------------------
def gev_mode(location: Any, scale: Any, xi: Any) -> np.ndarray:
    """Mode of the GEV (conventional ξ): μ + σ((1+ξ)^(−ξ) − 1)/ξ for ξ > −1, μ at ξ = 0, and
    the upper end point μ − σ/ξ for ξ ≤ −1 (the density then rises to it)."""
    mu, s, k = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (location, scale, xi)))
    out = mu.copy()
    regular = k > -1.0
    small = regular & (np.abs(k) < _XI_TINY)
    big = regular & ~small
    kb = k[big]
    out[big] = mu[big] + s[big] * np.expm1(-kb * np.log1p(kb)) / kb
    # ((1+ξ)^-ξ - 1)/ξ = -ξ + O(ξ²) near 0
    out[small] = mu[small] - s[small] * k[small]
    bounded = ~regular
    out[bounded] = mu[bounded] - s[bounded] / k[bounded]
    return out


def _quantiles(dist: str, loc: np.ndarray, scale: np.ndarray, xi: np.ndarray,
               ps: Sequence[float]) -> np.ndarray:
    """Values exceeded with probability ``ps`` (columns) for each parameter row."""
    q = 1.0 - np.asarray(ps, dtype=float)[None, :]
    loc, scale, xi = (np.asarray(v, dtype=float)[:, None] for v in (loc, scale, xi))
    if dist == "gumbel":
        return np.asarray(stats.gumbel_r.ppf(q, loc=loc, scale=scale))
    return np.asarray(stats.genextreme.ppf(q, -xi, loc=loc, scale=scale))


# -- maximum likelihood ---------------------------------------------------------------------
def _gumbel_mle(x: np.ndarray) -> tuple[float, float]:
    """(μ, σ) of the Gumbel MLE (scipy.stats.gumbel_r.fit on standardised data)."""
    m, sd = float(np.mean(x)), float(np.std(x))
    loc, scale = stats.gumbel_r.fit((x - m) / sd)
    return m + sd * float(loc), sd * float(scale)


def _gev_nll(p: np.ndarray, z0: np.ndarray) -> tuple[float, np.ndarray]:
    """Negative log-likelihood of the GEV (μ, ln σ, ξ) and its gradient; inf off support and
    for ξ ≤ −1, where the likelihood is unbounded (no MLE)."""
    mu, ls, xi = float(p[0]), float(p[1]), float(p[2])
    if not (math.isfinite(mu) and math.isfinite(ls) and math.isfinite(xi)) or xi <= -1.0:
        return math.inf, np.zeros(3)
    s = math.exp(ls)
    z = (z0 - mu) / s
    w = 1.0 + xi * z
    if np.any(w <= 0.0):
        return math.inf, np.zeros(3)
    if abs(xi) < _XI_TINY:
        lw = z - 0.5 * xi * z * z                      # ln(1+ξz)/ξ, series
        dlw = -0.5 * z * z + (2.0 / 3.0) * xi * z ** 3  # its ξ-derivative
    else:
        lw = np.log(w) / xi
        dlw = (z / w - lw) / xi
    t = np.exp(-lw)
    f = z0.size * ls + (1.0 + xi) * float(lw.sum()) + float(t.sum())
    a = (1.0 + xi - t) / w
    grad = np.array([-float(a.sum()) / s, z0.size - float((z * a).sum()),
                     float(lw.sum()) + float(((1.0 + xi - t) * dlw).sum())])
    return f, grad


def _gev_mle(x: np.ndarray) -> tuple[float, float, float]:
    """(μ, σ, ξ) of the GEV MLE, ξ conventional.

    scipy's ``genextreme.fit`` (Nelder-Mead on a generic likelihood) takes ~30 ms for 200
    maxima, too slow for hundreds of bootstrap refits; this minimises the same likelihood with
    BFGS and an analytic gradient (~3 ms) on standardised data, from the Gumbel MLE (ξ = 0),
    and falls back to Nelder-Mead if BFGS ends off the support. It never ends worse than the
    Gumbel start (the Gumbel is the GEV at ξ = 0). The tests check it against scipy's fit.
    """
    m, sd = float(np.mean(x)), float(np.std(x))
    z0 = (x - m) / sd
    loc0, scale0 = stats.gumbel_r.fit(z0)
    start = np.array([float(loc0), math.log(float(scale0)), 0.0])
    f0, _ = _gev_nll(start, z0)
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)
        res = optimize.minimize(_gev_nll, start, args=(z0,), jac=True, method="BFGS",
                                options={"gtol": 1e-7, "maxiter": 500})
        best, fbest = res.x, float(res.fun)
        if not math.isfinite(fbest) or fbest > f0:
            nm = optimize.minimize(lambda p: _gev_nll(p, z0)[0], start, method="Nelder-Mead",
                                   options={"xatol": 1e-8, "fatol": 1e-10, "maxiter": 4000})
            best, fbest = nm.x, float(nm.fun)
    if not math.isfinite(fbest) or fbest > f0:
        best = start
    mu, ls, xi = (float(v) for v in best)
    return m + sd * mu, sd * math.exp(ls), xi


def _loglik(dist: str, x: np.ndarray, loc: float, scale: float, xi: float) -> float:
    if dist == "gumbel":
        return float(np.sum(stats.gumbel_r.logpdf(x, loc=loc, scale=scale)))
    return float(np.sum(stats.genextreme.logpdf(x, -xi, loc=loc, scale=scale)))


def _fit(dist: str, maxima: Any, *, confidence: float, n_boot: int,
         exceedance_p: Sequence[float], rng: np.random.Generator, field_name: str
         ) -> ExtremeFit:
    x, n_nan = _finite_maxima(maxima, field_name)
    ps = _check_fit_args(confidence, n_boot, exceedance_p, rng)
    if dist == "gumbel":
        loc, scale = _gumbel_mle(x)
        xi = 0.0
    else:
        loc, scale, xi = _gev_mle(x)
    n = x.size
    # parametric bootstrap: n_boot samples of n from the fitted law, each refitted
    if dist == "gumbel":
        sims = stats.gumbel_r.rvs(loc=loc, scale=scale, size=(n_boot, n), random_state=rng)
    else:
        sims = stats.genextreme.rvs(-xi, loc=loc, scale=scale, size=(n_boot, n),
                                    random_state=rng)
    params = []
    failed = 0
    for row in sims:
        try:
            est = (*_gumbel_mle(row), 0.0) if dist == "gumbel" else _gev_mle(row)
        except (ValueError, FloatingPointError, RuntimeError):
            failed += 1
            continue
        if all(math.isfinite(v) for v in est) and est[1] > 0:
            params.append(est)
        else:
            failed += 1
    boot = np.array(params, dtype=float).reshape(-1, 3)
    lo_q, hi_q = (1.0 - confidence) / 2.0, (1.0 + confidence) / 2.0

    def band(v: np.ndarray) -> tuple[float, float]:
        v = v[np.isfinite(v)]
        if v.size < N_BOOT_MIN // 2:
            return (math.nan, math.nan)
        lo, hi = np.quantile(v, [lo_q, hi_q])
        return (float(lo), float(hi))

    if dist == "gumbel":
        mpm = loc
        boot_mpm = boot[:, 0]
    else:
        mpm = float(gev_mode(loc, scale, xi))
        boot_mpm = gev_mode(boot[:, 0], boot[:, 1], boot[:, 2])
    quants = _quantiles(dist, np.array([loc]), np.array([scale]), np.array([xi]), ps)[0]
    boot_q = _quantiles(dist, boot[:, 0], boot[:, 1], boot[:, 2], ps) if ps \
        else np.zeros((boot.shape[0], 0))
    intervals = {"location": band(boot[:, 0]), "scale": band(boot[:, 1])}
    if dist == "gev":
        intervals["xi"] = band(boot[:, 2])
    intervals["mpm"] = band(boot_mpm)
    for j, p in enumerate(ps):
        intervals[_qkey(p)] = band(boot_q[:, j])
    return ExtremeFit(distribution=dist, field=field_name, n=n, location=loc, scale=scale,
                      xi=xi, log_likelihood=_loglik(dist, x, loc, scale, xi), mpm=float(mpm),
                      exceedance_p=ps, quantiles=tuple(float(q) for q in quants),
                      confidence=float(confidence), intervals=intervals,
                      n_boot=int(boot.shape[0]), n_boot_failed=failed, n_nan_dropped=n_nan)


def fit_gumbel(maxima: Any, *, rng: np.random.Generator, confidence: float = CONFIDENCE_DEFAULT,
               n_boot: int = N_BOOT_DEFAULT,
               exceedance_p: Sequence[float] = EXCEEDANCE_P_DEFAULT,
               field: str = "maxima") -> ExtremeFit:
    """Gumbel MLE (scipy.stats.gumbel_r) of per-realisation ``maxima`` with intervals.

    F(x) = exp(−exp(−(x−μ)/σ)); MPM = μ. Intervals: percentile parametric bootstrap with
    ``n_boot`` refits (``N_BOOT_MIN``..``N_BOOT_MAX``) drawn from ``rng``. NaN maxima are
    dropped and counted; fewer than ``MIN_MAXIMA`` finite ones, or ±inf, raise ValueError
    naming ``field``.
    """
    return _fit("gumbel", maxima, confidence=confidence, n_boot=n_boot,
                exceedance_p=exceedance_p, rng=rng, field_name=field)


def fit_gev(maxima: Any, *, rng: np.random.Generator, confidence: float = CONFIDENCE_DEFAULT,
            n_boot: int = N_BOOT_DEFAULT, exceedance_p: Sequence[float] = EXCEEDANCE_P_DEFAULT,
            field: str = "maxima") -> ExtremeFit:
    """GEV MLE of per-realisation ``maxima`` with intervals; ξ in the conventional sign.

    F(x) = exp(−(1 + ξ(x−μ)/σ)^(−1/ξ)); ξ > 0 is a heavy (Fréchet) tail, ξ < 0 a bounded one.
    ``scipy.stats.genextreme`` calls the shape ``c`` with the opposite sign: c = −ξ, so
    samples from ``genextreme(c=-0.2)`` fit ξ ≈ +0.2. The MLE is sought for ξ > −1 (below, the
    likelihood is unbounded); ξ < −0.5 is outside the regular MLE theory, read its interval
    with care. MPM = the GEV mode (``gev_mode``). Intervals, NaN and errors as ``fit_gumbel``.
    """
    return _fit("gev", maxima, confidence=confidence, n_boot=n_boot,
                exceedance_p=exceedance_p, rng=rng, field_name=field)


# -- spectral estimates ---------------------------------------------------------------------
@dataclass(frozen=True)
class SpectralMoments:
    """Moments m_k = ∫ f^k S(f) df of a one-sided spectrum S(f) (f in Hz).

    With S in unit²/Hz: m0 in unit², σ = √m0, Tz = √(m0/m2) (mean zero-upcrossing period,
    Rice), Tm01 = m0/m1, and the bandwidth ε = √(1 − m2²/(m0 m4)) (0: narrow band).
    """

    m0: float
    m1: float
    m2: float
    m4: float

    @property
    def sigma(self) -> float:
        return math.sqrt(self.m0)

    @property
    def tz_s(self) -> float:
        return math.sqrt(self.m0 / self.m2) if self.m2 > 0 else math.inf

    @property
    def tm01_s(self) -> float:
        return self.m0 / self.m1 if self.m1 > 0 else math.inf

    @property
    def epsilon(self) -> float:
        if self.m0 <= 0 or self.m4 <= 0:
            return math.nan
        return math.sqrt(max(0.0, 1.0 - self.m2 ** 2 / (self.m0 * self.m4)))


def spectral_moments(f_hz: Any, s: Any) -> SpectralMoments:
    """Moments m0, m1, m2, m4 of the one-sided spectrum ``s`` (unit²/Hz) on the ascending,
    non-negative frequency grid ``f_hz`` (trapezoidal rule); raises ValueError."""
    f = np.asarray(f_hz, dtype=float).ravel()
    sp = np.asarray(s, dtype=float).ravel()
    if f.shape != sp.shape or f.size < 2:
        raise ValueError(f"f_hz ({f.size}) and s ({sp.size}) must have the same length >= 2")
    if not (np.all(np.isfinite(f)) and np.all(np.isfinite(sp))):
        raise ValueError("f_hz and s must be finite")
    if f[0] < 0 or np.any(np.diff(f) <= 0):
        raise ValueError("f_hz must be non-negative and strictly ascending")
    if np.any(sp < 0):
        raise ValueError("s: a one-sided spectrum is non-negative")
    m = [float(_trapezoid(f ** k * sp, f)) for k in (0, 1, 2, 4)]
    return SpectralMoments(*m)


def zero_upcrossings(t_s: Any, x: Any, *, about_mean: bool = True) -> np.ndarray:
    """Times (s) at which ``x`` crosses its mean (or zero) upwards, linearly interpolated.

    An up-crossing is a sample below the level followed by one at or above it.
    """
    t = np.asarray(t_s, dtype=float).ravel()
    y = np.asarray(x, dtype=float).ravel()
    if t.shape != y.shape or t.size < 2:
        raise ValueError(f"t_s ({t.size}) and x ({y.size}) must have the same length >= 2")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(y))):
        raise ValueError("t_s and x must be finite")
    if np.any(np.diff(t) <= 0):
        raise ValueError("t_s must be strictly ascending")
    if about_mean:
        y = y - y.mean()
    i = np.flatnonzero((y[:-1] < 0) & (y[1:] >= 0))
    frac = -y[i] / (y[i + 1] - y[i])
    return t[i] + frac * (t[i + 1] - t[i])


def n_peaks_from_series(t_s: Any, x: Any, *, about_mean: bool = True) -> int:
    """N of one record: its number of mean (or zero) up-crossings (one per cycle)."""
    return int(zero_upcrossings(t_s, x, about_mean=about_mean).size)


def n_cycles(duration_s: float, tz_s: float) -> float:
    """Expected N of a record: duration / Tz (Tz from ``SpectralMoments.tz_s``)."""
    if not (duration_s > 0 and math.isfinite(duration_s)):
        raise ValueError(f"duration_s {duration_s!r} must be positive and finite")
    if not (tz_s > 0 and math.isfinite(tz_s)):
        raise ValueError(f"tz_s {tz_s!r} must be positive and finite")
    return duration_s / tz_s


def _check_sigma_n(sigma: float, n_peaks: float) -> float:
    if not (sigma >= 0 and math.isfinite(sigma)):
        raise ValueError(f"sigma {sigma!r} must be finite and >= 0")
    if not (n_peaks > 1 and math.isfinite(n_peaks)):
        raise ValueError(f"n_peaks {n_peaks!r} must be finite and > 1 (ln N > 0)")
    return math.sqrt(2.0 * math.log(n_peaks))


def spectral_mpm(sigma: float, n_peaks: float) -> float:
    """Most probable maximum σ·√(2 ln N) of N Rayleigh peaks (narrow-band Gaussian process
    with standard deviation σ, measured from its mean), asymptotic in N."""
    return sigma * _check_sigma_n(sigma, n_peaks)


def spectral_expected_max(sigma: float, n_peaks: float) -> float:
    """Expected maximum σ·(√(2 ln N) + γ/√(2 ln N)), γ = 0.5772 (Cartwright & Longuet-Higgins
    1956, the Gumbel asymptote of the largest of N Rayleigh peaks)."""
    r = _check_sigma_n(sigma, n_peaks)
    return sigma * (r + EULER_GAMMA / r)


# -- exceedance -----------------------------------------------------------------------------
@dataclass(frozen=True)
class ExceedanceTable:
    """Sorted maxima (ascending) with Gringorten plotting positions: non-exceedance F_i,
    exceedance 1 − F_i in one realisation, and the Gumbel reduced variate −ln(−ln F_i)."""

    values: np.ndarray
    p_non_exceed: np.ndarray
    p_exceed: np.ndarray
    reduced_variate: np.ndarray

    def rows(self) -> list[dict[str, float]]:
        return [{"value": float(v), "p_exceed": float(p), "reduced_variate": float(y)}
                for v, p, y in zip(self.values, self.p_exceed, self.reduced_variate)]


def exceedance_table(maxima: Any, *, field: str = "maxima") -> ExceedanceTable:
    """Empirical exceedance of ``maxima`` with Gringorten positions F_i = (i − 0.44)/(n + 0.12)
    (i = 1..n ascending), nearly unbiased for Gumbel-distributed maxima. Validation as the
    fits (NaN dropped, at least ``MIN_MAXIMA`` finite values)."""
    x, _ = _finite_maxima(maxima, field)
    v = np.sort(x)
    n = v.size
    f = (np.arange(1, n + 1) - GRINGORTEN_A) / (n + 1.0 - 2.0 * GRINGORTEN_A)
    return ExceedanceTable(values=v, p_non_exceed=f, p_exceed=1.0 - f,
                           reduced_variate=-np.log(-np.log(f)))


def plot_exceedance(fits: Sequence[ExtremeFit], maxima: Any, path: str | Path, *,
                    quantity: str, unit: str, spectral: float | None = None,
                    spectral_label: str = "spectral MPM σ√(2 ln N)",
                    title: str | None = None) -> Path:
    """Write a PNG at ``path``: the empirical maxima (Gringorten) and each fitted curve on the
    Gumbel reduced-variate axis (a Gumbel law is a straight line there), the MPMs marked, and
    ``spectral`` (e.g. the spectral MPM) as a dashed horizontal line. The top axis gives the
    exceedance probability in one realisation. Returns the path."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    table = exceedance_table(maxima, field=quantity)
    fig = Figure(figsize=(7.0, 4.8), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(table.reduced_variate, table.values, "o", ms=3.5, color="k", alpha=0.7,
            label=f"realisation maxima (n = {table.values.size}, Gringorten)")
    y_lo = min(float(table.reduced_variate[0]) - 0.3, -1.5)
    y_hi = max(float(table.reduced_variate[-1]) + 0.5, -math.log(-math.log(1 - 0.005)))
    yy = np.linspace(y_lo, y_hi, 200)
    ff = np.exp(-np.exp(-yy))
    for fit, colour in zip(fits, ("tab:blue", "tab:orange", "tab:green", "tab:red")):
        label = (f"Gumbel fit (μ = {fit.location:.4g}, σ = {fit.scale:.4g})"
                 if fit.distribution == "gumbel" else
                 f"GEV fit (μ = {fit.location:.4g}, σ = {fit.scale:.4g}, ξ = {fit.xi:+.3f})")
        ax.plot(yy, fit.ppf(ff), "-", color=colour, label=label)
        y_mpm = -math.log(-math.log(float(fit.cdf(fit.mpm))))
        lo, hi = fit.intervals.get("mpm", (math.nan, math.nan))
        ax.errorbar([y_mpm], [fit.mpm], yerr=[[fit.mpm - lo], [hi - fit.mpm]]
                    if math.isfinite(lo) and math.isfinite(hi) else None,
                    fmt="D", color=colour, ms=6, capsize=3,
                    label=f"{'Gumbel' if fit.distribution == 'gumbel' else 'GEV'} MPM "
                          f"{fit.mpm:.4g} {unit} "
                          f"({fit.confidence:.0%} CI)")
    if spectral is not None:
        ax.axhline(spectral, color="tab:purple", ls="--",
                   label=f"{spectral_label} = {spectral:.4g} {unit}")
    ax.set_xlim(y_lo, y_hi)
    ax.set_xlabel("Gumbel reduced variate −ln(−ln F)")
    ax.set_ylabel(f"maximum {quantity} per realisation [{unit}]")
    top = ax.secondary_xaxis("top")
    probs = [p for p in (0.9, 0.5, 0.2, 0.1, 0.05, 0.01, 0.001)
             if y_lo <= -math.log(-math.log(1 - p)) <= y_hi]
    top.set_xticks([-math.log(-math.log(1 - p)) for p in probs])
    top.set_xticklabels([f"{p:g}" for p in probs])
    top.set_xlabel("exceedance probability in one realisation")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    ax.set_title(title or f"Extremes of {quantity}", fontsize=10)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, format="png")
    return out


# -- prototype ------------------------------------------------------------------------------
def to_prototype(result: ExtremeFit, quantity_kind: str, *, sim: Similitude) -> ExtremeFit:
    """``result`` at prototype scale: every value (μ, σ, MPM, quantiles, intervals) times the
    similitude ratio C_x of ``quantity_kind`` (``length``, ``displacement``, ``stress``,
    ``force``, ... see ``similitude.QUANTITIES``), units unchanged. A positive scale factor
    maps a Gumbel/GEV onto the same family: ξ is unchanged, ln L shifts by −n ln C_x.

    ``sim`` is required, not defaulted: ``Similitude()`` has C_E = 1, right for lengths but
    wrong for stresses and forces of the acrylic model (C_E = E_p/E_m ≈ 64, from
    config/arm.toml, which this pure module does not read). Raises ValueError if ``result``
    is already at prototype scale, SimilitudeError for an unknown quantity.
    """
    if result.frame != "model":
        raise ValueError(f"{result.field}: already at {result.frame} scale")
    kind = canonical_quantity(quantity_kind)
    c = sim.ratio(kind)
    intervals = {k: (lo * c, hi * c) if k != "xi" else (lo, hi)
                 for k, (lo, hi) in result.intervals.items()}
    return dataclasses.replace(
        result, location=result.location * c, scale=result.scale * c, mpm=result.mpm * c,
        quantiles=tuple(q * c for q in result.quantiles), intervals=intervals,
        log_likelihood=result.log_likelihood - result.n * math.log(c), frame="prototype",
        quantity=kind, scale_ratio=c)


# -- report row -----------------------------------------------------------------------------
def summarise(name: str, maxima: Any, *, unit: str, rng: np.random.Generator,
              sigma: float | None = None, n_peaks: float | None = None,
              mean_level: float = 0.0, confidence: float = CONFIDENCE_DEFAULT,
              n_boot: int = N_BOOT_DEFAULT,
              exceedance_p: Sequence[float] = EXCEEDANCE_P_DEFAULT,
              sim: Similitude | None = None, quantity_kind: str | None = None
              ) -> dict[str, Any]:
    """One JSON-ready row for measurement ``name``: both fits (``gumbel``, ``gev``) with their
    intervals, and, with ``sigma`` and ``n_peaks`` (both or neither; σ of the linear response,
    in ``unit``), the spectral MPM and expected maximum (``mean_level`` + the σ-formulas: the
    formulas hold for excursions from the mean) and the ratios fit MPM / spectral MPM. With
    ``sim`` and ``quantity_kind`` the fits are also given at prototype scale (``prototype``).
    The Gumbel and GEV bootstraps draw from ``rng`` in that order.
    """
    if (sigma is None) != (n_peaks is None):
        raise ValueError(f"{name}: give both sigma and n_peaks for the spectral estimate, "
                         "or neither")
    if (sim is None) != (quantity_kind is None):
        raise ValueError(f"{name}: give both sim and quantity_kind to scale to prototype, "
                         "or neither")
    kw = dict(rng=rng, confidence=confidence, n_boot=n_boot, exceedance_p=exceedance_p,
              field=name)
    gum = fit_gumbel(maxima, **kw)  # type: ignore[arg-type]
    gev = fit_gev(maxima, **kw)  # type: ignore[arg-type]
    return summary_row(name, gum, gev, unit=unit, sigma=sigma, n_peaks=n_peaks,
                       mean_level=mean_level, sim=sim, quantity_kind=quantity_kind)


def summary_row(name: str, gum: ExtremeFit, gev: ExtremeFit, *, unit: str,
                sigma: float | None = None, n_peaks: float | None = None,
                mean_level: float = 0.0, sim: Similitude | None = None,
                quantity_kind: str | None = None) -> dict[str, Any]:
    """``summarise``'s row from fits made already (e.g. also plotted by the caller)."""
    row: dict[str, Any] = {"name": name, "unit": unit, "n": gum.n,
                           "n_nan_dropped": gum.n_nan_dropped,
                           "gumbel": gum.to_dict(), "gev": gev.to_dict(),
                           "mpm_gumbel": gum.mpm, "mpm_gev": gev.mpm}
    if sigma is not None and n_peaks is not None:
        s_mpm = float(mean_level) + spectral_mpm(float(sigma), float(n_peaks))
        s_exp = float(mean_level) + spectral_expected_max(float(sigma), float(n_peaks))
        row["spectral"] = {"sigma": float(sigma), "n_peaks": float(n_peaks),
                           "mean_level": float(mean_level), "mpm": s_mpm,
                           "expected_max": s_exp}
        row["ratio_mpm_gumbel_to_spectral"] = gum.mpm / s_mpm if s_mpm else None
        row["ratio_mpm_gev_to_spectral"] = gev.mpm / s_mpm if s_mpm else None
    if sim is not None and quantity_kind is not None:
        scaled = to_prototype(gum, quantity_kind, sim=sim)
        row["prototype"] = {
            "quantity": canonical_quantity(quantity_kind), "ratio": scaled.scale_ratio,
            "c_l": sim.c_l, "c_e": sim.c_e, "gumbel": scaled.to_dict(),
            "gev": to_prototype(gev, quantity_kind, sim=sim).to_dict()}
    return row
