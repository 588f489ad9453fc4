"""The dynamic plant: six servo-driven ball-screw legs under a rigid top, vectorised.

Each leg (numpy arrays over the six legs, SI inside: rad, rad/s, N·m, N, m):

    drive ramp      w_ref -> the Modbus speed command at most ``accel_max`` per second
                    (P1-34/P1-35, the twin's ``accel_max_rpm_s``)
    speed loop      T_cmd = J_hat·KVP·(w_ref − w + KVI·∫(w_ref − w)), PI as in the ASDA-B2's
                    Fig. 6-8 with P1-37 set right (J_hat: the leg's inertia at neutral)
    current loop    T' = (T_cmd − T)/tau_i, T clipped at the torque limit (integrator frozen
                    while clipped)
    motor + screw   J_i·w' = T − b·w − T_friction − (lead/2π)·F_i/η^±
    friction        Coulomb + Stribeck: [T_c + (T_s − T_c)·exp(−(|w|/w_s)^δ)]·sgn(w), with
                    stiction (Karnopp, per step): a leg at rest, or that would stop within
                    the step, is held by up to T_s and breaks away when pushed harder
    rod             the nut through a backlash play operator (width ``backlash_mm``), minus
                    the static deflection F_i/k of the lumped axial stiffness

The linear part (w, ∫e, T and the angle) is integrated exactly over each fixed step ``h``
(matrix exponential of the 4-state system, inputs held over the step); the nonlinear torques
(friction, the load through the screw) are held over the step, the friction chosen so that it
never reverses a speed within a step. The reversal figures do not depend on ``h``: the RMS
following error at a moderate play's reversals (mean over the legs) with 1 ms vs 2 ms steps
within 0.1 %, 4 ms within 2 % (the single worst peak, one sample, moves by up to 15 %). The
encoder is the motor's: the drive counts the nut (quantised to whole PUU by its monitors),
the platform rides on the rod.

The platform (simplification, documented in the configuration): the top is a rigid body of
mass ``top_mass_kg`` and inertia ``top_inertia_kg_m2`` whose mass matrix M_x, mapped to the
legs through the Jacobian (M_L = J^-T·M_x·J^-1), gives each leg its reflected load mass (the
diagonal, folded into the leg's inertia) and the coupling to the other legs' accelerations
(the off-diagonal, from the accelerations of the 4 ms before, ``LOAD_EVERY_S``). Gravity
and the reaction of the arm twin (its clamp force and moment) and of the load cylinder (its
deck mount) on the top are a wrench Q; the legs carry F = M_L·l'' − J^-T·Q. M_L, J and Q are
refreshed at the plant's pose update (``sim.bench.PLANT_STEP_S``, 40 ms), so the arm's own
inertia acts through its clamp reaction with that delay; Coriolis and centrifugal terms are
neglected (ω²·r at Table 6 rates is under 1 % of gravity). Backlash is kinematic (the load
stays coupled to the motor across the gap, which a reversal crosses in milliseconds). The
load cylinder's drive keeps the ideal first-order lag: only the legs are modelled.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from operator import mul
from typing import Any, Sequence

import numpy as np

from seabench.controllers.constants import GRAVITY_M_S2

from .twin import setup_of

#: the plant's default integration step: 2 ms, half the bench world's 4 ms sub-step
#: (sim/bench.py); the reversal figures agree with 1 ms steps within 1 % (module docstring)
STEP_S = 2e-3
#: the load through the screw, the backlash and the deflection are evaluated every 4 ms (two
#: steps): the load and the backlash change slowly against the speed loop, and this halves the
#: plant's work per step
LOAD_EVERY_S = 4e-3


@dataclass(frozen=True)
class DynamicParams:
    """The dynamic plant's parameters, in the twin's own terms: field names are those of the
    configuration's ``[sim.dynamic]`` table (``bench.config.DynamicPlantConfig``, where each
    value's source and confidence mark are given), so ``of()`` takes them from it."""

    motor_inertia_kg_m2: float = 0.277e-4
    screw_inertia_kg_m2: float = 1.5e-5
    screw_efficiency: float = 0.9
    rated_torque_nm: float = 1.27
    torque_limit_pct: float = 300.0
    kvp_rad_s: float = 500.0
    kvi_rad_s: float = 100.0
    current_loop_tau_ms: float = 0.5
    coulomb_torque_nm: float = 0.1
    stribeck_ratio: float = 1.3
    stribeck_speed_mm_s: float = 5.0
    stribeck_exponent: float = 2.0
    viscous_nm_s_rad: float = 5e-5
    backlash_mm: float = 0.02
    axial_stiffness_n_per_um: float = 50.0
    top_mass_kg: float = 12.0
    top_inertia_kg_m2: tuple[float, float, float] = (0.25, 0.25, 0.45)
    step_ms: float = STEP_S * 1e3

    @classmethod
    def of(cls, options: Any) -> "DynamicParams":
        params = setup_of(cls, options)
        return cls(**{**params.__dict__,
                      "top_inertia_kg_m2": tuple(float(v) for v in params.top_inertia_kg_m2)})


class _Copy:
    """A read-only numpy copy of one of ``DynamicLegs``'s lists of floats."""

    def __init__(self, attr: str):
        self.attr = attr
        self.name = attr

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, legs: Any, owner: type | None = None) -> Any:
        return self if legs is None else np.array(getattr(legs, self.attr))

    def __set__(self, legs: Any, value: Any) -> None:
        raise AttributeError(f"DynamicLegs.{self.name} is a copy of the plant's state: read only")


class DynamicLegs:
    """Six servo legs, stepped together at ``h``; see the module docstring.

    ``lead_m``: signed metres of leg travel per motor revolution (the twins' mm_per_rev in
    metres). The legs' load (reflected mass, coupling, static forces) comes from
    ``set_load``; commands and servo states from ``advance``'s arguments.

    The state is kept as lists of plain floats, one per quantity and leg (motor angle rad,
    speed rad/s, speed-error integral rad, torque N·m; the ramped command rad/s and the held
    external torque N·m): ``advance`` steps each leg on them, and the bench reads them back
    through ``motion()``; ``theta``, ``w``, ``torque``, ``accel``, ``force_n``,
    ``m_reflected`` and ``gap_m`` are numpy copies for everyone else."""

    def __init__(self, params: DynamicParams, lead_m: np.ndarray, h: float | None = None):
        self.p = p = params
        self.n = n = len(lead_m)
        self.h = p.step_ms * 1e-3 if h is None else h
        self.r = np.asarray(lead_m, dtype=float) / (2 * math.pi)   # m of travel per rad
        self.j_motor = p.motor_inertia_kg_m2 + p.screw_inertia_kg_m2
        self.t_max = p.torque_limit_pct / 100 * p.rated_torque_nm
        self.t_coulomb = p.coulomb_torque_nm
        self.t_static = p.coulomb_torque_nm * p.stribeck_ratio
        self.t_stribeck = self.t_static - self.t_coulomb
        self.inv_w_stribeck = np.abs(self.r) / (p.stribeck_speed_mm_s * 1e-3)
        self.half_gap_m = p.backlash_mm * 1e-3 / 2
        #: the load, the backlash and the deflection are evaluated every block of this many
        #: steps (``LOAD_EVERY_S``)
        self._block_steps = max(1, int(LOAD_EVERY_S / self.h + 1e-9))
        self._block_step = 0
        self.k_n_m = p.axial_stiffness_n_per_um * 1e6
        self._th, self._w, self._z, self._tq, self._wr, self._te = ([0.0] * n for _ in range(6))
        self._gap = [0.0] * n             # rod minus nut, within ±half the backlash
        self._accel = [0.0] * n           # leg accelerations over the last block (m/s^2)
        self._theta0, self._w0 = [0.0] * n, [0.0] * n   # angle and speed at the block's start
        self._force = [0.0] * n           # the load held over the block (N)
        self._rpm_cmd: tuple[float, ...] = (0.0,) * n
        self._w_cmd = [0.0] * n
        # the load, refreshed by set_load
        self._m_reflected, self._coupling = [0.0] * n, [[0.0] * n for _ in range(n)]
        self._r2 = (self.r ** 2).tolist()
        self._f_static = [0.0] * n
        self._force_n = [0.0] * n         # the force each leg carries (N)
        self.j_hat: np.ndarray | None = None
        self._discretise()

    @property
    def theta(self) -> np.ndarray:
        return np.array(self._th)

    @theta.setter
    def theta(self, rad: Sequence[float]) -> None:
        self._th = [float(v) for v in rad]

    w = _Copy("_w")
    torque = _Copy("_tq")
    accel = _Copy("_accel")
    force_n = _Copy("_force_n")
    m_reflected = _Copy("_m_reflected")     # each leg's own share of the top (kg)
    gap_m = _Copy("_gap")

    def motion(self) -> list[tuple[float, float, float, float]]:
        """Per leg (motor rev, speed r/min, torque N·m, rod minus nut mm): what the drive
        twins take back after a sync, as plain floats."""
        rev, rpm = 1 / (2 * math.pi), 60 / (2 * math.pi)
        return [(th * rev, w * rpm, tq, offset * 1e3)
                for th, w, tq, offset in zip(self._th, self._w, self._tq, self._rod_offsets())]

    def set_load(self, leg_mass: np.ndarray, f_static: np.ndarray) -> None:
        """The legs' load from the platform: the leg-space mass matrix M_L (n, n) and the
        static forces (N, positive pushing the top) the legs carry."""
        rows = np.asarray(leg_mass, dtype=float).tolist()
        self._m_reflected = [row[i] for i, row in enumerate(rows)]
        for i, row in enumerate(rows):
            row[i] = 0.0
        self._coupling = rows           # the other legs'
        self._f_static = np.asarray(f_static, dtype=float).tolist()
        if self.j_hat is None:   # P1-37 set at commissioning, at the first (neutral) load
            self.j_hat = np.array(self._inertia())
        # the step matrices again only when an inertia moved by more than 0.5 % (the pose
        # changes each leg's share of the top by a few %; this keeps the work off most updates)
        if max(abs(j / jd - 1.0) for j, jd in zip(self._inertia(), self._j_discretised)) > 5e-3:
            self._discretise()

    def _inertia(self) -> list[float]:
        """Each leg's inertia at the motor (kg·m²): motor and screw plus its share of the top."""
        return [self.j_motor + m * r2 for m, r2 in zip(self._m_reflected, self._r2)]

    def _discretise(self) -> None:
        """Exact zero-order-hold discretisation of each leg's linear part over ``h``, inputs
        [w_ref, T_ext] (T_ext: every other torque, held over the step).

        The torque is scaled by J_hat·KVP inside (to rad/s) so that every entry of the
        continuous matrix is of the order of KVP or 1/tau_i, which the Taylor series of
        ``_expm`` needs to be accurate after scaling and squaring."""
        p, n = self.p, self.n
        self._j_discretised = self._inertia()
        j = np.array(self._j_discretised)
        j_hat = j if self.j_hat is None else self.j_hat
        tau_i = p.current_loop_tau_ms * 1e-3
        scale = j_hat * p.kvp_rad_s                 # N·m per scaled unit
        m = np.zeros((n, 6, 6))
        m[:, 0, 1] = 1.0
        m[:, 1, 1] = -p.viscous_nm_s_rad / j
        m[:, 1, 3] = scale / j
        m[:, 1, 5] = scale / j
        m[:, 2, 1] = -1.0
        m[:, 2, 4] = 1.0
        m[:, 3, 1] = -1.0 / tau_i
        m[:, 3, 2] = p.kvi_rad_s / tau_i
        m[:, 3, 3] = -1.0 / tau_i
        m[:, 3, 4] = 1.0 / tau_i
        e = _expm(m * self.h)
        e[:, 3, :] *= scale[:, None]                # back to N·m
        e[:, :, 3] /= scale[:, None]
        e[:, :, 5] /= scale[:, None]
        # each leg's step as plain floats: rows theta, w, z, T of [w, z, T, w_ref, T_ext]
        # (nothing but theta itself moves theta's column); the last column, the response to
        # a held torque, is also how the friction torque acts over the step
        self._coef = [tuple(leg) for leg in e[:, :4, 1:].reshape(n, 20).tolist()]
        self._g = e[:, 1, 5].copy()                 # a held torque's effect on the speed
        self._square_exponent = p.stribeck_exponent == 2.0
        # exp(arg) below this adds less than a quarter of T_c's last digit to it (no Stribeck
        # term at all: always; one on no Coulomb friction: never skipped)
        if self.t_stribeck == 0:
            self._coulomb_only = math.inf
        elif self.t_coulomb > 0:
            self._coulomb_only = math.log(math.ulp(self.t_coulomb) / 4 / abs(self.t_stribeck))
        else:
            self._coulomb_only = -math.inf
        self._friction = list(zip(self._g.tolist(), (1.0 / self._g).tolist(),
                                  (-self.inv_w_stribeck ** 2).tolist(),
                                  self.inv_w_stribeck.tolist(), self.r.tolist()))

    def advance(self, steps: int, rpm_cmd: Sequence[float], on: Sequence[bool],
                accel_max: float) -> None:
        """``steps`` steps of ``h`` with speed commands ``rpm_cmd`` (r/min), servo states
        ``on`` and the drives' ramp ``accel_max`` (rad/s^2), constant over them.

        The load through the screw (static forces, the other legs' inertia, the efficiency:
        losses add to the torque while the motor drives the load, subtract when driven), the
        backlash and the deflection are evaluated every ``LOAD_EVERY_S`` (the load from the
        legs' accelerations over the block of steps before), on a schedule of their own: the
        result does not depend on how the steps are cut into calls.

        Within a block the legs do not interact, so each leg runs its steps on plain floats,
        one after the other: on six values numpy's per-call overhead was the whole cost (the
        same steps as one vector per step took twice as long)."""
        n = self.n
        rpm_cmd = tuple(rpm_cmd)
        if rpm_cmd != self._rpm_cmd:
            self._rpm_cmd = rpm_cmd
            self._w_cmd = [v * (2 * math.pi / 60) for v in rpm_cmd]
        if not any(on):                 # every brake holds: nothing moves, the loops reset
            self._w, self._z, self._tq, self._wr = ([0.0] * n for _ in range(4))
            self._accel = [0.0] * n
            self._force_n = self._f_static[:]
            self._block_step = 0
            return
        if steps <= 0:
            return
        lim = accel_max * self.h
        th, w, z, tq, wr, te = self._th, self._w, self._z, self._tq, self._wr, self._te
        theta0, w0s, accel, gap, force_n = (self._theta0, self._w0, self._accel, self._gap,
                                            self._force_n)
        w_cmd, coef, friction = self._w_cmd, self._coef, self._friction
        t_c, t_s, t_static, t_max = self.t_coulomb, self.t_stribeck, self.t_static, self.t_max
        square, exponent = self._square_exponent, self.p.stribeck_exponent
        coulomb_only = self._coulomb_only
        block_steps = self._block_steps
        driving, driven = 1.0 / self.p.screw_efficiency, self.p.screw_efficiency
        half = self.half_gap_m
        per_block = 1.0 / (block_steps * self.h)
        exp = math.exp
        while steps:
            done = self._block_step
            k = min(steps, block_steps - done)
            start, end = done == 0, done + k == block_steps
            if start:   # the load held over this block, from the accelerations of the last
                self._force = [f + sum(map(mul, row, accel))
                               for f, row in zip(self._f_static, self._coupling)]
            force = self._force
            for i in range(n):
                g, inv_g, minus_inv_w2, inv_ws, r = friction[i]
                x0, x1 = th[i], w[i]
                if start:
                    t_load = r * force[i]
                    te[i] = -t_load * (driving if t_load * x1 > 0 else driven)
                    theta0[i], w0s[i] = x0, x1
                if on[i]:
                    (a1, a2, a3, a4, a5, b1, b2, b3, b4, b5, c1, c2, c3, c4, c5,
                     d1, d2, d3, d4, d5) = coef[i]
                    x2, x3, u, t_ext, u_cmd = z[i], tq[i], wr[i], te[i], w_cmd[i]
                    # the inputs' share of each row, held while the command is
                    ia, ib, ic, id_ = (a4 * u + a5 * t_ext, b4 * u + b5 * t_ext,
                                       c4 * u + c5 * t_ext, d4 * u + d5 * t_ext)
                    for _ in range(k):
                        if u != u_cmd:      # the drive's ramp towards the command
                            du = u_cmd - u
                            u += lim if du > lim else (-lim if du < -lim else du)
                            ia, ib, ic, id_ = (a4 * u + a5 * t_ext, b4 * u + b5 * t_ext,
                                               c4 * u + c5 * t_ext, d4 * u + d5 * t_ext)
                        v0, z0 = x1, x2
                        x0 += a1 * v0 + a2 * z0 + a3 * x3 + ia
                        x1 = b1 * v0 + b2 * z0 + b3 * x3 + ib
                        x2 = c1 * v0 + c2 * z0 + c3 * x3 + ic
                        x3 = d1 * v0 + d2 * z0 + d3 * x3 + id_
                        # friction (Karnopp, over the step): a moving leg that stays moving
                        # feels the Stribeck curve against its speed; otherwise friction
                        # takes whatever torque would hold it still, up to the static
                        # friction, and a leg pushed harder breaks away. (Well above the
                        # Stribeck speed its term is below a quarter of T_c's last digit:
                        # T_c exactly, without exp.)
                        if square:
                            arg = v0 * v0 * minus_inv_w2
                            magnitude = t_c if arg < coulomb_only else t_c + t_s * exp(arg)
                        else:
                            magnitude = t_c + t_s * exp(-(abs(v0) * inv_ws) ** exponent)
                        if v0 > 0.0 and x1 > g * magnitude:
                            t_f = magnitude
                        elif v0 < 0.0 and -x1 > g * magnitude:
                            t_f = -magnitude
                        else:
                            t_f = x1 * inv_g
                            if t_f > t_static:
                                t_f = t_static
                            elif t_f < -t_static:
                                t_f = -t_static
                            else:           # held: at rest, not at a rounding error from it
                                x1 = b5 * t_f
                        x0 -= a5 * t_f
                        x1 -= b5 * t_f
                        x2 -= c5 * t_f
                        x3 -= d5 * t_f
                        if x3 > t_max or x3 < -t_max:   # torque limit: the integrator holds
                            x3 = t_max if x3 > 0 else -t_max
                            x2 = z0
                    th[i], w[i], z[i], tq[i], wr[i] = x0, x1, x2, x3, u
                else:                   # servo off: the brake holds, the loop resets
                    w[i] = z[i] = tq[i] = wr[i] = x1 = 0.0
                if end:     # the acceleration over the block, the backlash, the force carried
                    accel[i] = a = (x1 - w0s[i]) * r * per_block
                    # backlash: the rod stays where it was until the nut has taken up the gap
                    # (the nut does not reverse within a block but at a standstill:
                    # micrometres in 4 ms)
                    rest = gap[i] - (x0 - theta0[i]) * r
                    gap[i] = half if rest > half else (-half if rest < -half else rest)
                    force_n[i] = force[i] + self._m_reflected[i] * a
            self._block_step = 0 if end else done + k
            steps -= k

    def adopt(self, moved: np.ndarray, theta_rad: np.ndarray) -> None:
        """Motors ``moved`` (mask) were put at ``theta_rad`` from outside (an end stop, a
        setter): they stand there, and the open block counts their travel from there."""
        for i in np.flatnonzero(moved).tolist():
            self._th[i], self._w[i] = float(theta_rad[i]), 0.0
            if self._block_step:
                self._theta0[i], self._w0[i] = float(theta_rad[i]), 0.0

    def rod_offset_m(self) -> np.ndarray:
        """Rod minus nut position (m): the backlash gap and the axial deflection under load."""
        return np.array(self._rod_offsets())

    def _rod_offsets(self) -> list[float]:
        return [gap - f / self.k_n_m for gap, f in zip(self._gap, self._force_n)]


def _expm(a: np.ndarray) -> np.ndarray:
    """exp of each matrix of ``a`` (k, m, m): scaling and squaring on a Taylor series (to
    double precision for norms up to 1/2 after scaling). scipy.linalg.expm takes ~10 ms for
    the plant's six 6x6 matrices, this ~0.1 ms, and the plant redoes them every pose update."""
    norm = np.max(np.sum(np.abs(a), axis=1))
    squarings = max(0, int(math.ceil(math.log2(max(norm, 1e-300) / 0.5))))
    a = a / 2.0 ** squarings
    out = term = np.broadcast_to(np.eye(a.shape[-1]), a.shape).copy()
    for k in range(1, 14):
        term = term @ a / k
        out = out + term
    for _ in range(squarings):
        out = out @ out
    return out


def top_wrench(mass_kg: float, arm: Any = None, cylinder_force_n: float = 0.0) -> np.ndarray:
    """Generalised force on the top [F (N), moment (N·m), base frame] from gravity on the top
    plate (its centre of mass at the top frame's origin), the arm twin's clamp reaction and
    the load cylinder's pull on its deck mount (straight below the ballast end)."""
    q = np.zeros(6)
    q[2] = -mass_kg * GRAVITY_M_S2
    if arm is None:
        return q
    axis, sign = arm.p.tilt                   # pose index of the tilt, sign raising the tip
    if axis == 4:     # arm along ∓x: a point at arm coordinate s sits at -sign·s on x
        along = np.array([-sign, 0.0, 0.0])
    else:             # arm along ±y
        along = np.array([0.0, sign, 0.0])
    force_up, moment = arm.support_reaction()
    for lever_m, f_up in ((arm.p.support_offset_m, -force_up),
                          (arm.p.ballast_end_m + arm.p.support_offset_m, cylinder_force_n)):
        point = along * lever_m
        q[2] += f_up
        q[3] += point[1] * f_up
        q[4] -= point[0] * f_up
    q[axis] -= sign * moment                  # the clamp's moment, about the tilt axis
    return q


def leg_load(jacobian: np.ndarray, euler_rate: np.ndarray, mass_kg: float,
             inertia_kg_m2: tuple[float, float, float],
             wrench: np.ndarray, *,
             inverse: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(M_L (6, 6) kg, static leg forces (6,) N pushing the top) at one pose.

    ``jacobian``: d(leg lengths)/d(pose) with pose rates [v, Euler rates] (controllers.
    kinematics); ``euler_rate``: E with omega = E·(Euler rates); ``wrench``: top_wrench's
    [F, moment] in the base frame; ``inverse``: J^-1, when the caller has it. The top's inertia
    is taken about axes parallel to the base frame's: its rotation with the tilt is neglected
    (at Table 6's 10° it would add off-diagonal terms of (I_z − I_x)·sin·cos ≈ 0.03 kg·m² with
    the defaults)."""
    # M_x = diag(m·I, E^T·I_top·E) and Q = [F, E^T·moment] in pose coordinates, so with
    # J^-1 = [L; A] (its translation and Euler-rate rows) and W = E·A (the top's angular
    # velocity per unit leg speed): M_L = m·L^T·L + W^T·I_top·W, J^-T·Q = L^T·F + W^T·moment
    j_inv = np.linalg.inv(jacobian) if inverse is None else inverse
    lin = j_inv[:3]
    ang = euler_rate @ j_inv[3:]
    leg_mass = mass_kg * (lin.T @ lin) + (ang.T * inertia_kg_m2) @ ang
    return leg_mass, -(lin.T @ wrench[:3] + ang.T @ wrench[3:])
