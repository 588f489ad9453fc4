"""Fuzzy self-tuning PID: Mamdani inference adjusts Kp, Ki, Kd of a vectorised PID every step.

The rule base (terms, universe, membership functions, three 7x7 tables) is data, read from
``fuzzy_rules.toml`` in this package; see that file for the tables' source and logic.

Inference, per leg and per output (dKp, dKi, dKd), written as array operations over the legs:

1. quantise: ``e_q = clip(e / e_full_scale * U, -U, U)`` and likewise ``ec_q``, on the universe
   ``[-U, U]``;
2. fuzzify both inputs with trapezoid/triangle memberships;
3. fire the 49 rules with AND = min; each output term's activation is the max over the rules
   that conclude it;
4. clip each output membership at its activation (min implication) and aggregate with max;
5. defuzzify by centroid.

The universe is sampled once (601 points on [-3, 3] by default) and the output memberships are
precomputed on it; the aggregate of step 4 is formed on those samples and its centroid is the
exact area centroid of the piecewise-linear function through them, reduced to two precomputed
weight vectors (``centroid_weights``). That is the same discretisation as ``skfuzzy``'s
``interp_membership``/``defuzz`` pipeline, so the two agree to rounding error on the same
universe, and to the discretisation error (~2e-5 at 0.01 steps) against a much finer one;
tests/test_fuzzy_reference.py checks both.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from seabench.controllers.pid import PID, PIDTerms, Limits, check_gain, check_limits

OUTPUTS = ("kp", "ki", "kd")
RULES_FILE = "fuzzy_rules.toml"


@dataclass(frozen=True)
class Gains:
    """The gains used in the last step, each shape ``(n,)``."""

    kp: np.ndarray
    ki: np.ndarray
    kd: np.ndarray


def trapezoid(x: np.ndarray, params: np.ndarray) -> np.ndarray:
    """Memberships of ``x`` (any shape) in K trapezoids ``params`` (K, 4) -> shape ``x.shape + (K,)``.

    ``[a, b, c, d]``: 0 below a, rising to 1 at b, 1 up to c, falling to 0 at d. ``b == c`` gives a
    triangle; ``a == b`` (or ``c == d``) a vertical edge, closed: the membership at b is 1.
    """
    return _trapezoid(np.asarray(x, float), *_slopes(params))


def _slopes(params: np.ndarray) -> tuple[np.ndarray, ...]:
    """(a, b, c, d, 1/rise, 1/fall) of trapezoids (K, 4); a vertical edge's slope is 0."""
    a, b, c, d = params.T
    with np.errstate(divide="ignore"):
        inv_rise = np.where(b > a, 1.0 / np.where(b > a, b - a, 1.0), 0.0)
        inv_fall = np.where(d > c, 1.0 / np.where(d > c, d - c, 1.0), 0.0)
    return a, b, c, d, inv_rise, inv_fall


def _trapezoid(x: np.ndarray, a, b, c, d, inv_rise, inv_fall) -> np.ndarray:
    # (np.minimum/np.maximum: np.clip costs several times as much on small arrays)
    x = x[..., None]
    rise = np.where(x >= b, 1.0, np.minimum(np.maximum((x - a) * inv_rise, 0.0), 1.0))
    fall = np.where(x <= c, 1.0, np.minimum(np.maximum((d - x) * inv_fall, 0.0), 1.0))
    return np.minimum(rise, fall)


@dataclass(frozen=True, eq=False)
class RuleBase:
    """A validated rule base with its precomputed arrays. Build with ``load_rule_base``.

    Attributes: ``terms`` (7 names), ``universe`` (N,), ``input_mf`` and ``output_mf`` (7, 4)
    trapezoids, ``tables`` (3, 7, 7) output-term indices for kp, ki, kd (row e, column ec).
    """

    terms: tuple[str, ...]
    universe: np.ndarray
    input_mf: np.ndarray
    output_mf: np.ndarray
    tables: np.ndarray

    def __post_init__(self) -> None:
        k = len(self.terms)
        # the rules grouped by (output, term) they conclude, for one max per group; a term no
        # rule concludes gets a stand-in rule and a 0 factor
        order: list[int] = []
        starts: list[int] = []
        concluded: list[float] = []
        for table in self.tables.reshape(len(OUTPUTS), k * k):
            for j in range(k):
                rules = np.flatnonzero(table == j).tolist()
                starts.append(len(order))
                concluded.append(1.0 if rules else 0.0)
                order += rules or [0]
        object.__setattr__(self, "_rule_order", np.array(order))
        object.__setattr__(self, "_rule_starts", np.array(starts))
        object.__setattr__(self, "_concluded", np.array(concluded))
        sampled = np.ascontiguousarray(trapezoid(self.universe, self.output_mf).T)  # (K, N)
        object.__setattr__(self, "_out_sampled", sampled)
        nonzero = [np.flatnonzero(row) for row in sampled]
        object.__setattr__(self, "_supports",
                           [(int(i[0]), int(i[-1]) + 1) if i.size else (0, 0) for i in nonzero])
        object.__setattr__(self, "_input_slopes", _slopes(self.input_mf))
        area_w, moment_w = centroid_weights(self.universe)
        object.__setattr__(self, "_area_w", area_w)
        object.__setattr__(self, "_moment_w", moment_w)

    @property
    def half_width(self) -> float:
        """U: the universe is [-U, U]."""
        return float(self.universe[-1])

    def infer(self, e_q: np.ndarray, ec_q: np.ndarray) -> np.ndarray:
        """Gain corrections for quantised inputs (n,), already inside the universe -> (3, n)."""
        n, k = e_q.shape[0], len(self.terms)
        mu = _trapezoid(np.concatenate([e_q, ec_q]), *self._input_slopes)    # (2n, K)
        w = np.minimum(mu[:n, :, None], mu[n:, None, :]).reshape(n, k * k)   # AND = min
        act = (np.maximum.reduceat(w[:, self._rule_order], self._rule_starts, axis=1)
               * self._concluded).reshape(n, len(OUTPUTS), k)                # (n, 3, K)
        # Aggregate term by term over each term's support only (about a third of the universe),
        # and only the terms some rule fired (min(0, mf) adds nothing to the max)
        agg = np.zeros((n, len(OUTPUTS), self.universe.size))
        fired = act.max(axis=(0, 1)).tolist()
        for j, (lo, hi) in enumerate(self._supports):
            if not fired[j] > 0.0:
                continue
            part = agg[..., lo:hi]
            np.maximum(part, np.minimum(act[..., j, None], self._out_sampled[j, lo:hi]), out=part)
        area = agg @ self._area_w
        return (agg @ self._moment_w / np.maximum(area, np.finfo(float).tiny)).T

    def table(self, output: str) -> list[list[str]]:
        """The rule table for ``output`` ("kp", "ki" or "kd") as term names, row e, column ec."""
        return [[self.terms[j] for j in row] for row in self.tables[OUTPUTS.index(output)]]


def centroid_weights(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weights (area, moment) such that, for samples y on the grid x, ``(y @ moment) / (y @ area)``
    is the exact centroid of the piecewise-linear function through (x, y).

    Per segment [x1, x2] of width h: area h(y1 + y2)/2, first moment
    h*x1*(y1 + y2)/2 + h^2 (y1 + 2*y2)/6; both are linear in y, hence the weights. This is the
    formula ``skfuzzy.defuzz(x, y, "centroid")`` evaluates segment by segment.
    """
    h = np.diff(x)
    area = np.zeros_like(x)
    moment = np.zeros_like(x)
    area[:-1] += h / 2
    area[1:] += h / 2
    moment[:-1] += h * x[:-1] / 2 + h * h / 6
    moment[1:] += h * x[:-1] / 2 + h * h / 3
    return area, moment


def load_rule_base(text: str | None = None, source: str = "fuzzy_rules.toml") -> RuleBase:
    """Parse and validate a rule base (TOML text; default: the packaged ``fuzzy_rules.toml``).

    Raises:
        ValueError: naming ``source`` and the offending field (unknown term, wrong table
            size, breakpoint off the universe grid, asymmetric universe...).
    """
    if text is None:
        try:
            text = resources.files("seabench.controllers").joinpath(RULES_FILE).read_text("utf-8")
        except (NotADirectoryError, TypeError):
            # A stale editable install maps `controllers` as a namespace package, which
            # importlib.resources on Python 3.11 cannot read; the file sits next to this module.
            text = Path(__file__).with_name(RULES_FILE).read_text("utf-8")
    try:
        data = tomllib.loads(text)
        return _build(data)
    except (KeyError, TypeError, tomllib.TOMLDecodeError) as err:
        raise ValueError(f"{source}: malformed rule base: {err!r}") from err
    except ValueError as err:
        raise ValueError(f"{source}: {err}") from err


def _build(data: dict) -> RuleBase:
    terms = tuple(data["terms"])
    k = len(terms)
    uni = data["universe"]
    lo, hi = check_limits("universe (min, max)", (uni["min"], uni["max"]))
    if not math.isclose(lo, -hi):
        raise ValueError(f"universe must be symmetric, [-U, U], got [{lo}, {hi}]")
    universe = np.linspace(lo, hi, int(uni["points"]))
    step = universe[1] - universe[0]

    def mfs(kind: str) -> np.ndarray:
        table = data["membership"][kind]
        if set(table) != set(terms):
            raise ValueError(f"membership.{kind} must define exactly the terms {list(terms)}")
        params = np.array([table[t] for t in terms], dtype=float)
        grid = (params - lo) / step
        if (params.shape != (k, 4) or np.any(np.diff(params, axis=1) < 0)
                or np.any(params < lo) or np.any(params > hi)
                or not np.allclose(grid, np.round(grid), atol=1e-9)):
            raise ValueError(f"membership.{kind}: each term needs [a, b, c, d] with "
                             f"a <= b <= c <= d on the universe grid [{lo}, {hi}] step {step:g}")
        return params

    tables = []
    for name in OUTPUTS:
        rows = [row.split() for row in data["rules"][name]]
        if len(rows) != k or any(len(r) != k for r in rows):
            raise ValueError(f"rules.{name} must be a {k}x{k} table")
        unknown = {t for r in rows for t in r} - set(terms)
        if unknown:
            raise ValueError(f"rules.{name}: unknown term(s) {sorted(unknown)} (allowed {terms})")
        tables.append([[terms.index(t) for t in r] for r in rows])
    return RuleBase(terms, universe, mfs("input"), mfs("output"), np.array(tables))


class FuzzySelfTuningPID:
    """PID whose gains are corrected each step by fuzzy inference on (e, ec); ``n`` legs.

    ``Kp = max(0, kp0 + kp_scale * dKp)``, likewise Ki and Kd, with dK in [-U, U] (U = 3 for the
    packaged rule base). Same interface, anti-windup, limits and bumpless start as ``PID``
    (it drives one internally).

    Args:
        n: number of legs.
        kp0, ki0, kd0: base gains (>= 0), as for ``PID``.
        kp_scale, ki_scale, kd_scale: gain change per unit of dK (>= 0).
        e_full_scale: error mapped to the universe edge (PB), > 0, e.g. m.
        ec_full_scale: error rate mapped to the universe edge, > 0, e.g. m/s.
        output_limits, d_filter_s: as for ``PID``.
        rule_base: default ``load_rule_base()``.
    Raises:
        ValueError: a gain or scale negative or not finite, a full scale <= 0, bad limits.
    """

    def __init__(self, n: int, kp0: float, ki0: float = 0.0, kd0: float = 0.0, *,
                 kp_scale: float = 0.0, ki_scale: float = 0.0, kd_scale: float = 0.0,
                 e_full_scale: float = 1.0, ec_full_scale: float = 1.0,
                 output_limits: tuple[float, float] = (-math.inf, math.inf),
                 d_filter_s: float = 0.0, rule_base: RuleBase | None = None) -> None:
        self._pid = PID(n, kp0, ki0, kd0, output_limits=output_limits, d_filter_s=d_filter_s)
        self.base_gains = np.array([float(check_gain(nm, v)) for nm, v in
                                    (("kp0", kp0), ("ki0", ki0), ("kd0", kd0))])[:, None]
        self.scales = np.array([float(check_gain(nm, v)) for nm, v in (
            ("kp_scale", kp_scale), ("ki_scale", ki_scale), ("kd_scale", kd_scale))])[:, None]
        for name, value in (("e_full_scale", e_full_scale), ("ec_full_scale", ec_full_scale)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0 (allowed (0, inf)), got {value!r}")
        self.e_full_scale, self.ec_full_scale = float(e_full_scale), float(ec_full_scale)
        self.rule_base = rule_base or load_rule_base()
        self.reset()

    @property
    def n(self) -> int:
        return self._pid.n

    @property
    def output_limits(self) -> tuple[float, float]:
        return self._pid.output_limits

    def reset(self, initial_output: np.ndarray | float | None = None) -> None:
        """As ``PID.reset``; the gains return to the base gains."""
        self._pid.reset(initial_output)
        self._pid.set_gains(*self.base_gains[:, 0])
        self._deltas = np.zeros((3, self.n))

    def step(self, error, d_error, dt: float, limits: Limits | None = None) -> np.ndarray:
        """Tune the gains from (error, d_error), then run the PID step; see ``PID.step``.

        Raises:
            ValueError: non-finite inputs, bad ``dt`` or limits.
        """
        e = self._pid._vector("error", error)
        ec = self._pid._vector("d_error", d_error)
        u = self.rule_base.half_width
        self._deltas = self.rule_base.infer(
            np.minimum(np.maximum(e * (u / self.e_full_scale), -u), u),
            np.minimum(np.maximum(ec * (u / self.ec_full_scale), -u), u))
        # Finite and >= 0 by construction, so the PID's validation is skipped.
        self._pid._kp, self._pid._ki, self._pid._kd = np.maximum(
            self.base_gains + self.scales * self._deltas, 0.0)
        return self._pid.step(e, ec, dt, limits)

    @property
    def terms(self) -> PIDTerms:
        return self._pid.terms

    @property
    def gains(self) -> Gains:
        """The gains the last step used (base gains before the first step)."""
        return Gains(*self._pid.gains)

    @property
    def integral(self) -> np.ndarray:
        return self._pid.integral
