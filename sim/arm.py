"""Twin of the 1:50 PMMA lifting arm: an Euler–Bernoulli beam on the moving deck.

The arm lies along x (metres from the main-boom support, + towards the lifting end), clamped to
the deck at the support. It carries its self-weight, the load cylinder's force at the ballast
end (x < 0), the topside being lifted as a payload mass at the lifting end, and that topside's
remaining bearing on its jacket: a preloaded spring from the lifting end to the floor. The deck's heave and pitch move the
clamp; the contact holds the lifting end back, so part of the deck motion is imposed on the arm
as bending (docs/arm-model.md derives it). Deflections are solved in the deck frame,

    M ü + C u̇ + K u = f_cyl + f_contact − M (r_z (z̈ + g cos θ) + r_θ θ̈)

with u the vertical deflection/rotation relative to the rigid-body motion of the clamp, r_z and
r_θ the rigid-body heave and pitch fields, and Newmark average acceleration (unconditionally
stable) at a fixed, injected step. SI inside; outputs carry units in their names.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.linalg import cho_factor, cho_solve, eigh

from seabench.controllers.arm_config import ArmParams, load_arm_params
from seabench.controllers.constants import GRAVITY_M_S2

__all__ = ["TABLE4_HZ", "ArmTwin", "beam_element_mass", "beam_element_stiffness",
           "curvature_row", "modes_report", "mode_similitude", "STEEL_DENSITY_KG_M3"]

#: Table 4, natural frequencies of the prototype arm (Hz) and the plane each mode lives in.
TABLE4_HZ = [(0.9618, "luffing"), (2.1732, "luffing"), (2.5944, "slewing"), (4.1789, "luffing"),
             (5.5139, "torsion"), (7.6104, "torsion"), (9.2972, "-"), (9.3332, "-")]


def beam_element_mass(rho_a_kg_m: float, l_m: float) -> np.ndarray:
    """Consistent mass matrix (kg, kg·m, kg·m²) of a Hermite beam element, DOFs (w1 θ1 w2 θ2).

    This is the bending block of the paper's Eq. (10), M33 rows/columns (qf2 qf3 qf5 qf6):
    m(13/35, 11l/210, 9/70, −13l/420; l²/105, 13l/420, −l²/140; 13/35, −11l/210; l²/105).
    The print gives +11l/210 for (qf5, qf6); the cubic shape functions give −11l/210.
    """
    m, l = rho_a_kg_m * l_m, l_m
    return m * np.array([[13 / 35, 11 * l / 210, 9 / 70, -13 * l / 420],
                         [11 * l / 210, l * l / 105, 13 * l / 420, -l * l / 140],
                         [9 / 70, 13 * l / 420, 13 / 35, -11 * l / 210],
                         [-13 * l / 420, -l * l / 140, -11 * l / 210, l * l / 105]])


def beam_element_stiffness(ei_n_m2: float, l_m: float) -> np.ndarray:
    """Bending stiffness matrix (N/m, N, N·m) of a Hermite beam element, DOFs (w1 θ1 w2 θ2).

    The EI block of the paper's Eq. (21). Two print errors are corrected: (qf3, qf5) is −6EI/l²
    (printed +6EI/l²) and (qf6, qf6) is 4EI/l (printed 4EI/l³); the missing (qf5, qf5) = 12EI/l³
    and (qf5, qf6) = −6EI/l² complete the symmetric matrix.
    """
    l = l_m
    return ei_n_m2 / l ** 3 * np.array([[12, 6 * l, -12, 6 * l],
                                        [6 * l, 4 * l * l, -6 * l, 2 * l * l],
                                        [-12, -6 * l, 12, -6 * l],
                                        [6 * l, 2 * l * l, -6 * l, 4 * l * l]])


def curvature_row(xi: float, l_m: float) -> np.ndarray:
    """w'' at local coordinate ξ = x/l of an element, as a row on (w1 θ1 w2 θ2) (1/m per m)."""
    return np.array([(-6 + 12 * xi) / l_m ** 2, (-4 + 6 * xi) / l_m,
                     (6 - 12 * xi) / l_m ** 2, (-2 + 6 * xi) / l_m])


@dataclass
class _Gauge:
    """Where a strain gauge's curvature is read: element, its DOFs, row, fibre distance."""
    dofs: np.ndarray
    row: np.ndarray
    y_m: float             # + above the neutral axis; strain = −y·w''


class ArmTwin:
    """The lifting arm on the deck; ``set_base`` / ``set_cylinder_force``, then ``step(dt)``.

    Sign conventions: w and z up, pitch θ positive raising the lifting end, cylinder force
    positive pulling the ballast end down (the ballast tank's sense), contact force positive
    pushing the lifting end up. The laser is fixed to the floor (it reads absolute motion).
    """

    def __init__(self, params: ArmParams | None = None):
        self.p = p = params or load_arm_params()
        self.x = p.node_positions()
        n = len(self.x)
        mf, kf = np.zeros((2 * n, 2 * n)), np.zeros((2 * n, 2 * n))
        for e in range(n - 1):
            sec = p.section_at(0.5 * (self.x[e] + self.x[e + 1]))
            l = self.x[e + 1] - self.x[e]
            d = slice(2 * e, 2 * e + 4)
            mf[d, d] += beam_element_mass(p.density_kg_m3 * sec.area_m2, l)
            kf[d, d] += beam_element_stiffness(p.e_pa * sec.second_moment_m4, l)
        self.tip = 2 * (n - 1)                      # lifting-end w DOF (full numbering)
        self.ballast = 0                            # ballast-end w DOF
        mf[self.tip, self.tip] += p.payload_kg      # payload as a lumped mass
        self.support = int(np.argmin(np.abs(self.x)))
        s = 2 * self.support
        self.free = np.array([i for i in range(2 * n) if i not in (s, s + 1)])
        self.m_full, self.k_full = mf, kf
        lever = self.x + p.support_offset_m         # arm of each node about the pitch axis
        self.r_z = np.zeros(2 * n)
        self.r_z[0::2] = 1.0
        self.r_th = np.zeros(2 * n)
        self.r_th[0::2], self.r_th[1::2] = lever, 1.0
        self._lever_tip = lever[-1]
        f = self.free
        self.m = mf[np.ix_(f, f)]
        self.k = kf[np.ix_(f, f)].copy()
        self.k_struct = self.k.copy()
        self._tip = int(np.where(f == self.tip)[0][0])
        self._ballast = int(np.where(f == self.ballast)[0][0])
        self.k[self._tip, self._tip] += p.contact_stiffness_n_m   # contact spring to the floor
        # inertia of the rigid-body motion, including the consistent-mass coupling of the
        # free DOFs to the clamped support node (which moves with the deck too)
        self._m_rz, self._m_rth = (mf @ self.r_z)[f], (mf @ self.r_th)[f]
        self.alpha, self.beta = self._rayleigh()
        self.c = self.alpha * self.m + self.beta * self.k   # contact spring included
        self.gauges = {"A": self._gauge(p.section_a_m, p.section_a_fibre),
                       "B": self._gauge(p.section_b_m, p.section_b_fibre)}
        self._tilt = p.tilt
        self._factors: dict[int, np.ndarray] = {}
        # the readings as rows over the free DOFs: the lifting end's displacement, then each
        # gauge's strain (µε; the clamped support's DOFs do not move relative to the deck)
        self._readout = np.zeros((1 + len(self.gauges), len(f)))
        self._readout[0, self._tip] = 1.0
        self._gauge_row = {name: k for k, name in enumerate(self.gauges, start=1)}
        for name, g in self.gauges.items():
            row = np.zeros(2 * n)
            row[g.dofs] = -1e6 * g.y_m * g.row
            self._readout[self._gauge_row[name]] = row[f]
        # the clamp's two rows of the full equations (``support_reaction``), on the free DOFs
        rows = [s, s + 1]
        c_full = self.alpha * mf + self.beta * kf
        self._reaction_rows = np.hstack([mf[rows][:, f], kf[rows][:, f], c_full[rows][:, f]])
        self._reaction_rz, self._reaction_rth = mf[rows] @ self.r_z, mf[rows] @ self.r_th
        self.reset()

    # -- set-up -----------------------------------------------------------------------------
    def _rayleigh(self) -> tuple[float, float]:
        """α, β of C = αM + βK giving ζ on the two configured modes."""
        i, j = (k - 1 for k in self.p.damping_modes)
        w = 2 * math.pi * self.modes(max(i, j) + 1)
        wi, wj, z = w[i], w[j], self.p.zeta
        return 2 * z * wi * wj / (wi + wj), 2 * z / (wi + wj)

    def _gauge(self, x_m: float, fibre: str) -> _Gauge:
        e = int(np.searchsorted(self.x, x_m, side="right") - 1)
        e = min(max(e, 0), len(self.x) - 2)
        l = self.x[e + 1] - self.x[e]
        c = self.p.section_at(0.5 * (self.x[e] + self.x[e + 1])).height_m / 2
        return _Gauge(np.arange(2 * e, 2 * e + 4), curvature_row((x_m - self.x[e]) / l, l),
                      c if fibre == "top" else -c)

    def _load(self) -> np.ndarray:
        """External load on the free DOFs for the current base state and inputs (N, N·m)."""
        g_n = GRAVITY_M_S2 * math.cos(self.pitch_rad)
        f = -self._m_rz * (g_n + self.heave_acc) - self._m_rth * self.pitch_acc
        f[self._ballast] -= self.cylinder_force_n
        # contact: preload plus the spring's response to the lifting end's absolute motion
        rigid_tip = self.heave_m + self._lever_tip * self.pitch_rad
        f[self._tip] += self.p.contact_preload_n + self.p.contact_stiffness_n_m * (
            self._tip_static_m - rigid_tip)
        return f

    def reset(self) -> None:
        """Neutral deck, cylinder at its preload, arm at rest in static equilibrium."""
        self.heave_m = self.pitch_rad = 0.0
        self.heave_vel = self.pitch_vel = self.heave_acc = self.pitch_acc = 0.0
        self.cylinder_force_n = self.p.cylinder_preload_n
        self.t_s = 0.0
        # static equilibrium with the contact carrying exactly its preload: the spring's
        # anchor is then the lifting end's static position
        self._tip_static_m = 0.0
        u0 = np.linalg.solve(self.k_struct, self._load())
        self._tip_static_m = u0[self._tip]
        self.u, self.v, self.a = u0, np.zeros_like(u0), np.zeros_like(u0)
        self._u_static = u0.copy()

    # -- inputs -----------------------------------------------------------------------------
    def set_base(self, pose_m_rad, velocity, acceleration) -> None:
        """Deck pose (surge, sway, heave, roll, pitch, yaw) in m and rad as in
        ``controllers.kinematics``, and its first and second time derivatives.

        The planar arm uses heave and the tilt about the axis across it (pitch for an arm
        along ±x, roll along ±y; ``arm_heading``), signed so that positive raises the lifting
        end. Surge, sway and the other angles do not bend it in the luffing plane."""
        i, sign = self._tilt
        self.heave_m, self.pitch_rad = float(pose_m_rad[2]), sign * float(pose_m_rad[i])
        self.heave_vel, self.pitch_vel = float(velocity[2]), sign * float(velocity[i])
        self.heave_acc, self.pitch_acc = float(acceleration[2]), sign * float(acceleration[i])

    def set_cylinder_force(self, force_n: float) -> None:
        """Load-cylinder force at the ballast end, N (positive pulls the end down)."""
        self.cylinder_force_n = float(force_n)

    # -- time stepping ----------------------------------------------------------------------
    def step(self, dt: float) -> None:
        """Advance by ``dt`` s (Newmark β = 1/4, γ = 1/2) to the inputs last set.

        The effective stiffness is inverted once per distinct step (with ``dt`` rounded to the
        nanosecond so a caller's accumulated float steps reuse it) and folded with the mass and
        damping terms into one matrix: the system is small and well conditioned by its mass
        term, and one product is ten times cheaper than a triangular solve and the vector
        arithmetic around it. Raises ValueError for a non-positive step."""
        if not dt > 0:
            raise ValueError(f"dt must be positive (got {dt})")
        key = round(dt * 1e9)
        dt = key * 1e-9
        step = self._factors.get(key)
        if step is None:
            if len(self._factors) > 16:
                self._factors.clear()
            inverse = cho_solve(cho_factor(self.k + 4 / dt ** 2 * self.m + 2 / dt * self.c),
                                np.eye(len(self.u)))
            # u1 = K_eff^-1 (f + M (4/dt^2 u + 4/dt v + a) + C (2/dt u + v)), as one product
            step = np.hstack([inverse, inverse @ (4 / dt ** 2 * self.m + 2 / dt * self.c),
                              inverse @ (4 / dt * self.m + self.c), inverse @ self.m])
            self._factors[key] = step
        u, v, a = self.u, self.v, self.a
        u1 = step @ np.concatenate([self._load(), u, v, a])
        a1 = 4 / dt ** 2 * (u1 - u) - 4 / dt * v - a
        self.v = v + 0.5 * dt * (a + a1)
        self.u, self.a = u1, a1
        self.t_s += dt

    # -- outputs ----------------------------------------------------------------------------
    @property
    def rigid_tip_m(self) -> float:
        """Vertical motion the deck alone gives the lifting end (heave + pitch lever), m."""
        return self.heave_m + self._lever_tip * self.pitch_rad

    @property
    def laser_mm(self) -> float:
        """What a floor-mounted laser reads: lifting-end vertical displacement from its static
        neutral position, mm, positive up."""
        return self._tip_mm(float(self.u[self._tip]), self.heave_m, self.pitch_rad)

    def _tip_mm(self, tip_m: float, heave_m: float, pitch_rad: float) -> float:
        """``laser_mm`` for the lifting end's displacement ``tip_m`` (relative to the deck)
        on a base at ``heave_m``, ``pitch_rad``."""
        return 1e3 * (heave_m + self._lever_tip * pitch_rad
                      + (tip_m - self._u_static[self._tip]))

    @property
    def contact_force_n(self) -> float:
        """Share of the payload's weight the topside's jacket (the fixed frame) still carries,
        i.e. the spring's force on the lifting end, N, positive up; a bearing, so it must
        stay >= 0 for the linear model to hold."""
        w_abs = self.u[self._tip] + self.rigid_tip_m
        return self.p.contact_preload_n - self.p.contact_stiffness_n_m * (
            w_abs - self._tip_static_m)

    def strain_ue(self, section: str) -> float:
        """Bending strain at gauge ``"A"`` or ``"B"``, µε (ε = −y·w'', tension positive);
        KeyError for another name."""
        return float(self._readout[self._gauge_row[section]] @ self.u)

    def laser_reading_mm(self) -> float:
        """The distance the floor-mounted laser reports, mm: it stands ``laser_standoff_mm``
        below the lifting end at rest and looks up, so the distance grows as the end rises."""
        return self.p.laser_standoff_mm + self.laser_mm

    def readings_ahead(self, ahead_s: float, base_ahead_s: float | None = None
                       ) -> tuple[float, dict[str, float]]:
        """(laser reading mm, gauge strains µε) ``ahead_s`` after the last step, from the
        step's displacements, velocities and accelerations, and the base state
        ``base_ahead_s`` (default: the same) after it was last set (second order: the error
        grows with the jerk times the time ahead cubed, nanometres for steps of tens of ms)."""
        h = ahead_s
        tip, *strains = (self._readout @ (self.u + self.v * h + 0.5 * self.a * h * h)).tolist()
        h = ahead_s if base_ahead_s is None else base_ahead_s
        heave = self.heave_m + self.heave_vel * h + 0.5 * self.heave_acc * h * h
        pitch = self.pitch_rad + self.pitch_vel * h + 0.5 * self.pitch_acc * h * h
        return (self.p.laser_standoff_mm + self._tip_mm(tip, heave, pitch),
                dict(zip(self.gauges, strains)))

    def strains_microstrain(self) -> dict[str, float]:
        """Gauge name -> bending strain, µε (the strain logger's channels A and B)."""
        return dict(zip(self.gauges, (self._readout[1:] @ self.u).tolist()))

    def stress_mpa(self, section: str) -> float:
        """Bending stress at gauge ``section``, MPa (E·ε, tension positive)."""
        return self.strain_ue(section) * 1e-6 * self.p.e_pa / 1e6

    def support_reaction(self) -> tuple[float, float]:
        """(force N up, moment N·m) the clamp applies to the arm, from the full equations."""
        # M·(a + rigid-body acceleration) + K·u + (αM + βK)·v on the clamp's rows: the support
        # DOFs themselves do not move relative to the deck, and no external force acts there
        # (the cylinder pulls at the ballast end; the contact spring's share of βK acts at
        # the lifting end)
        g_n = GRAVITY_M_S2 * math.cos(self.pitch_rad)
        force, moment = (self._reaction_rows @ np.concatenate([self.a, self.u, self.v])
                         + self._reaction_rz * (self.heave_acc + g_n)
                         + self._reaction_rth * self.pitch_acc).tolist()
        return force, moment

    @property
    def tip_stiffness_n_m(self) -> float:
        """The arm's own lifting-end stiffness (N/m, contact spring excluded): the force at
        the lifting end per metre of its static deflection."""
        unit = np.zeros(len(self.free))
        unit[self._tip] = 1.0
        return 1.0 / float(np.linalg.solve(self.k_struct, unit)[self._tip])

    def modes(self, count: int = 8, contact: bool = True) -> np.ndarray:
        """The first ``count`` natural frequencies (Hz) of the arm on a still deck, with or
        without the lifting-end contact spring."""
        k = self.k if contact else self.k_struct
        lam = eigh(k, self.m, eigvals_only=True, subset_by_index=[0, count - 1])
        return np.sqrt(np.maximum(lam, 0.0)) / (2 * math.pi)


def modes_report(arm: ArmTwin | None = None) -> str:
    """``bench sim modes``: the twin's frequencies beside Table 4 scaled to the model.

    f_model = f_prototype · √C_L (C_f = C_L^−½). The twin is a planar beam, so only its
    luffing modes have counterparts (Table 4 orders 1, 2, 4)."""
    arm = arm or ArmTwin()
    scale = math.sqrt(arm.p.length_scale)
    with_c, free = arm.modes(3, contact=True), arm.modes(3, contact=False)
    lines = [f"lifting-arm twin modes (Table 4 x sqrt({arm.p.length_scale:g}) = x{scale:.4f})",
             f"{'order':>5}  {'plane':<8} {'paper model Hz':>14}  {'twin Hz':>8}  "
             f"{'twin no-contact Hz':>18}"]
    k = 0
    for order, (f_p, plane) in enumerate(TABLE4_HZ, start=1):
        twin = no_c = ""
        if plane == "luffing" and k < 3:
            twin, no_c = f"{with_c[k]:8.3f}", f"{free[k]:18.3f}"
            k += 1
        lines.append(f"{order:>5}  {plane:<8} {f_p * scale:14.3f}  {twin:>8}  {no_c:>18}")
    return "\n".join(lines + [""] + similitude_lines(arm, with_c))


#: The prototype's density (kg/m³): structural steel, like ``[prototype] e_pa``.
STEEL_DENSITY_KG_M3 = 7850.0


def mode_similitude(arm: ArmTwin) -> dict[str, float]:
    """The similitude arithmetic behind the Table 4 mismatch (docs/arm-model.md, "Modes").

    Table 5 scales frequency by C_L^−½, which holds only for C_E = C_ρ C_L (elastic and
    gravity forces scaled alike). ``density_ratio``: the density the model would need
    (ρ_p C_L / C_E) over PMMA's. Modes carried by the arm's own mass scale as
    f ∝ √(E/ρ)/L: ``own_mass_factor`` is f_m / (f_p √C_L) = √C_L · √(C_ρ / C_E). The first
    mode is the payload (scaled by C_E C_L², as Table 5 wants) on the lifting end's
    stiffness: ``stiffness_needed_ratio`` is the stiffness Table 4's first mode would need
    with that payload at the lifting end, m_p (2π f_1)², over the twin's scaled to the
    prototype (k C_E C_L), and ``payload_mode_factor`` = 1/√ of it is the expected
    twin f_1 / (Table 4 f_1 · √C_L)."""
    p = arm.p
    c_l, c_e = p.length_scale, p.e_prototype_pa / p.e_pa
    c_rho = STEEL_DENSITY_KG_M3 / p.density_kg_m3
    k_tip = arm.tip_stiffness_n_m
    m_proto_kg = p.payload_kg * c_e * c_l ** 2
    k_needed = m_proto_kg * (2 * math.pi * TABLE4_HZ[0][0]) ** 2
    ratio = k_needed / (k_tip * c_e * c_l)
    return {"c_l": c_l, "c_e": c_e, "c_rho": c_rho,
            "similar_density_kg_m3": STEEL_DENSITY_KG_M3 * c_l / c_e,
            "density_ratio": STEEL_DENSITY_KG_M3 * c_l / c_e / p.density_kg_m3,
            "own_mass_factor": math.sqrt(c_l * c_rho / c_e),
            "tip_stiffness_n_m": k_tip, "prototype_payload_t": m_proto_kg / 1e3,
            "prototype_tip_stiffness_n_m": k_tip * c_e * c_l,
            "needed_tip_stiffness_n_m": k_needed, "stiffness_needed_ratio": ratio,
            "payload_mode_factor": 1.0 / math.sqrt(ratio)}


def similitude_lines(arm: ArmTwin, twin_hz: Sequence[float]) -> list[str]:
    """``mode_similitude`` in words and numbers, for ``bench sim modes``; ``twin_hz``: the
    twin's first three luffing modes (Table 4 orders 1, 2, 4)."""
    s = mode_similitude(arm)
    scaled = [f * math.sqrt(s["c_l"]) for f, plane in TABLE4_HZ if plane == "luffing"]
    f1, twin_f1_hz = scaled[0], twin_hz[0]
    return [
        "why they differ (similitude; docs/arm-model.md):",
        f"  Table 5 scales f by sqrt(C_L), which needs C_E = C_rho C_L; here C_E = "
        f"{s['c_e']:.4g}, C_rho = {STEEL_DENSITY_KG_M3:g}/{arm.p.density_kg_m3:g} = "
        f"{s['c_rho']:.4g}, C_rho C_L = {s['c_rho'] * s['c_l']:.4g}",
        f"  PMMA breaks it by {s['density_ratio']:.2f}x in density: similarity needs "
        f"{s['similar_density_kg_m3']:.0f} kg/m3, PMMA has {arm.p.density_kg_m3:g}",
        f"  the arm's own-mass modes scale by sqrt(C_L C_rho / C_E) = "
        f"{s['own_mass_factor']:.2f}x above Table 4 x sqrt(C_L) (orders 2 and 4: "
        f"the twin is {twin_hz[1] / scaled[1]:.1f}x and {twin_hz[2] / scaled[2]:.1f}x above; "
        "the rest is the assumed sections)",
        f"  mode 1 is the {arm.p.payload_kg:.3f} kg payload ({s['prototype_payload_t']:.0f} t "
        f"scaled by C_E C_L^2) on the lifting end: the twin's {s['tip_stiffness_n_m']:.0f} N/m "
        f"is {s['prototype_tip_stiffness_n_m'] / 1e6:.1f} MN/m at prototype scale (x C_E C_L);",
        f"  Table 4's {TABLE4_HZ[0][0]:g} Hz with that payload needs "
        f"{s['needed_tip_stiffness_n_m'] / 1e6:.1f} MN/m, {s['stiffness_needed_ratio']:.1f}x "
        f"stiffer, so expect {f1:.3f} Hz x {s['payload_mode_factor']:.3f} = "
        f"{f1 * s['payload_mode_factor']:.3f} Hz (twin: {twin_f1_hz:.3f} Hz)",
        f"  to match: a lifting end {s['stiffness_needed_ratio']:.1f}x stiffer "
        f"({s['needed_tip_stiffness_n_m'] / (s['c_e'] * s['c_l']):.0f} N/m at model scale) and "
        f"added mass to {s['similar_density_kg_m3']:.0f} kg/m3; every mode stays far above "
        "the 0.09-0.25 Hz deck motion either way, so the quasi-static readings do not change",
    ]
