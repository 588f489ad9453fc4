"""``bench rao``: RAO tables for deck motion (``controllers.rao``).

    bench rao compute --barge L,B,T [--out FILE] [--pair GAP_M] [--panel-m P] [--kg-m KG]
    bench rao list

``compute`` runs a Capytaine BEM computation (the optional extra: ``pip install
seabench[rao]``) for a rectangular box barge of length L, beam B and draught T (m) in deep
water, and writes a seabench-rao CSV (default: stdout) in the project's +iwt convention:
Capytaine's complex amplitudes are e^{-iwt}, so they are conjugated (phase -> -phase) before
writing, by ``controllers.rao.tables_from_capytaine`` (the conversion that
``load_capytaine_dataset`` applies to a Capytaine result computed elsewhere). The barge floats
freely (no mooring), its centre of gravity on the centreline at KG above the keel (default:
on the waterline, KG = T), radii of gyration 0.35 B (roll),
0.25 L (pitch, yaw), mass equal to its displacement (rho 1025 kg/m^3). The hydrostatic
stiffness is the box's exact one. Potential flow has no viscous roll damping, so a linear
roll damping of ``--roll-damping`` (default 5 %) of critical is added at the roll natural
frequency: without it the beam-sea roll peak is unbounded and meaningless. Irregular
frequencies are removed with a lid on the internal waterplane. Headings 0 to 180 deg are
computed and 180 to 360 mirrored by the hull's port-starboard symmetry.

``--pair GAP_M`` computes two identical barges side by side in one multibody run (hydrodynamic
interaction included): body ``a`` centred at y = +(B + GAP)/2 (to port), body ``b`` at
y = -(B + GAP)/2 (to starboard), both at x = 0, one table with a ``body`` column whose
``reference_point_m.a`` / ``.b`` are the two waterplane centres in the common frame and whose
phases refer to the wave at the origin midway between the hulls (so the two bodies' RAOs already
carry the wave's delay across the gap: keep their ``offset_m`` zero).

``list`` prints the bundled tables and their sources.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

from seabench.controllers.constants import GRAVITY_M_S2
from seabench.drivers.errors import ConfigError

RHO_KG_M3 = 1025.0
#: sway, roll and yaw change sign when the sea is mirrored about the xz plane (y -> -y)
MIRROR = np.array([1, -1, 1, -1, 1, -1])
#: the bodies of ``--pair``: a to port (y > 0), b to starboard
PAIR_NAMES = ("a", "b")


def _triple(text: str, flag: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(p) for p in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) and v > 0 for v in values):
        raise ConfigError(f"wants L,B,T: three lengths > 0 in m (got {text!r})",
                          field=flag)
    return values  # type: ignore[return-value]


def _import_capytaine():
    try:
        import capytaine as cpt  # noqa: PLC0415 (an optional extra, imported when used)
    except ImportError:
        raise ConfigError("bench rao compute needs Capytaine, the optional extra 'rao': "
                          "pip install 'seabench[rao]' (or pip install capytaine)",
                          field="capytaine") from None
    return cpt


def box_matrices(length_m: float, beam_m: float, draught_m: float, kg_m: float
                 ) -> tuple[np.ndarray, np.ndarray, float]:
    """(inertia 6x6, hydrostatic stiffness 6x6, mass kg) of a free-floating box about the
    centre of its waterplane, axes x forward, y port, z up (see the module docstring)."""
    L, B, T = length_m, beam_m, draught_m
    volume = L * B * T
    mass = RHO_KG_M3 * volume
    zg, zb = kg_m - T, -T / 2
    c = np.array([0.0, 0.0, zg])
    skew = np.array([[0, -c[2], c[1]], [c[2], 0, -c[0]], [-c[1], c[0], 0]])
    inertia_g = mass * np.diag([(0.35 * B) ** 2, (0.25 * L) ** 2, (0.25 * L) ** 2])
    m = np.zeros((6, 6))
    m[:3, :3] = mass * np.eye(3)
    m[:3, 3:] = -mass * skew
    m[3:, :3] = mass * skew
    m[3:, 3:] = inertia_g - mass * skew @ skew
    rg = RHO_KG_M3 * GRAVITY_M_S2
    k = np.zeros((6, 6))
    k[2, 2] = rg * L * B
    k[3, 3] = rg * (L * B ** 3 / 12 + volume * zb) - mass * GRAVITY_M_S2 * zg
    k[4, 4] = rg * (B * L ** 3 / 12 + volume * zb) - mass * GRAVITY_M_S2 * zg
    if k[3, 3] <= 0:
        raise ConfigError(f"KG {kg_m:g} m makes the barge unstable in roll (GM <= 0)",
                          field="--kg-m")
    return m, k, mass


def compute(length_m: float, beam_m: float, draught_m: float, *, gap_m: float | None = None,
            panel_m: float = 3.0, kg_m: float | None = None, roll_damping: float = 0.05,
            omegas: np.ndarray | None = None, headings_deg: np.ndarray | None = None,
            threads: int | None = None, log=sys.stderr) -> tuple[list, dict]:
    """Solve the BEM problems and the motion equations; returns (RaoTables, figures)."""
    from seabench.controllers.rao import capytaine_dof_names, tables_from_capytaine

    cpt = _import_capytaine()
    L, B, T = length_m, beam_m, draught_m
    kg = T if kg_m is None else kg_m
    omegas = np.round(np.arange(0.1, 2.0001, 0.1), 6) if omegas is None else omegas
    headings = np.arange(0.0, 180.1, 30.0) if headings_deg is None else headings_deg
    res = tuple(max(1, int(math.ceil(s / panel_m))) for s in (L, B, T))
    hull = cpt.mesh_parallelepiped(size=(L, B, T), center=(0, 0, -T / 2), resolution=res,
                                   missing_sides={"top"}, name="hull")
    with np.errstate(invalid="ignore"):   # NaN: no irregular frequency below omega_max
        z_lid = hull.lowest_lid_position(float(omegas.max()), g=GRAVITY_M_S2)
    lid = hull.generate_lid(z=z_lid if math.isfinite(z_lid) else -0.01 * T)
    one = cpt.FloatingBody(mesh=hull, lid_mesh=lid,
                           dofs=cpt.rigid_body_dofs(rotation_center=(0, 0, 0)),
                           center_of_mass=(0, 0, kg - T), name="barge")
    m1, k1, mass = box_matrices(L, B, T, kg)
    if gap_m is None:
        bodies, names, y0 = one, [""], [0.0]
    else:
        dy = (B + gap_m) / 2
        a = one.translated_y(dy, name=PAIR_NAMES[0])
        b = one.translated_y(-dy, name=PAIR_NAMES[1])
        bodies, names, y0 = a + b, list(PAIR_NAMES), [dy, -dy]
    n = 6 * len(names)
    dofs = capytaine_dof_names(names)
    inertia = np.kron(np.eye(len(names)), m1)
    stiffness = np.kron(np.eye(len(names)), k1)
    import xarray as xr
    problems = xr.Dataset(coords={"omega": omegas, "wave_direction": np.radians(headings),
                                  "radiating_dof": dofs, "water_depth": [np.inf],
                                  "rho": [RHO_KG_M3], "g": [GRAVITY_M_S2]})
    solver = cpt.BEMSolver()
    start = time.perf_counter()
    data = solver.fill_dataset(problems, bodies, n_threads=threads, progress_bar=False)
    elapsed = time.perf_counter() - start
    added = data["added_mass"].squeeze().transpose("omega", "influenced_dof", "radiating_dof")
    damping = data["radiation_damping"].squeeze().transpose("omega", "influenced_dof",
                                                             "radiating_dof")
    force = data["excitation_force"].squeeze().transpose("omega", "wave_direction",
                                                         "influenced_dof")
    A = added.sel(influenced_dof=dofs, radiating_dof=dofs).values
    Bd = damping.sel(influenced_dof=dofs, radiating_dof=dofs).values
    F = force.sel(influenced_dof=dofs).values        # (n_w, n_h, n) complex, e^{-iwt}
    # linear roll damping, zeta of critical at the roll natural frequency (see the docstring)
    a44 = A[:, 3, 3]
    wn = np.sqrt(k1[3, 3] / (m1[3, 3] + a44))
    i_n = int(np.argmin(np.abs(omegas - wn)))
    b44 = 2 * roll_damping * math.sqrt(k1[3, 3] * (m1[3, 3] + a44[i_n]))
    viscous = np.zeros((n, n))
    for body in range(len(names)):
        viscous[6 * body + 3, 6 * body + 3] = b44
    x = np.empty((len(headings), n, omegas.size), dtype=complex)
    for i, w in enumerate(omegas):
        # e^{-iwt}: (-w^2 (M + A) - i w (B + B_visc) + C) X = F
        z = -w ** 2 * (inertia + A[i]) - 1j * w * (Bd[i] + viscous) + stiffness
        x[:, :, i] = np.linalg.solve(z, F[i].T).T
    if gap_m is None:
        # one port-starboard symmetric hull in head or following seas: sway, roll and yaw are
        # exactly zero (the solver leaves ~1e-16 of rounding, which would read as motion)
        for j, hd in enumerate(headings):
            if hd in (0.0, 180.0):
                x[j, [1, 3, 5]] = 0.0
    # mirror 0..180 onto 180..360: heading 360 - b is heading b seen with y -> -y, which
    # flips sway, roll and yaw and swaps the two barges of a pair (body k takes N-1-k's RAOs)
    extra = [j for j, hd in enumerate(headings) if 0 < hd < 180][::-1]
    swap = [6 * (len(names) - 1 - k) + d for k in range(len(names)) for d in range(6)]
    flip = np.tile(MIRROR, len(names))[None, :, None]
    h = np.concatenate([x, flip * x[extra][:, swap]], axis=0)
    hd = np.concatenate([headings, 360 - headings[extra]])
    if 0.0 in headings and 180.0 in headings:
        h = np.concatenate([h, h[[list(headings).index(0.0)]]], axis=0)  # 360 is 0 again
        hd = np.concatenate([hd, [360.0]])
    # Capytaine's e^{-iwt} -> +iwt: the conversion load_capytaine_dataset uses too
    by_body = tables_from_capytaine(omegas, hd, h, dofs,
                                    {nm: (0.0, y, 0.0) for nm, y in zip(names, y0)},
                                    source="capytaine")
    tables = [by_body[nm] for nm in names]
    panels = int(hull.nb_faces) * len(names)
    figures = {"seconds": elapsed, "hull_panels": panels, "lid_panels": int(lid.nb_faces)
               * len(names), "omegas": int(omegas.size), "headings_computed": int(headings.size),
               "mass_kg": mass, "roll_natural_rad_s": float(wn[i_n]), "b44": b44,
               "capytaine": cpt.__version__, "threads": threads}
    return tables, figures


def main_rao(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="bench rao", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    c = sub.add_parser("compute", help="compute a box barge's RAO table with Capytaine")
    c.add_argument("--barge", required=True, help="L,B,T: length, beam, draught in m")
    c.add_argument("--out", help="write the table here (default: stdout)")
    c.add_argument("--pair", type=float, metavar="GAP_M",
                   help="two barges side by side, GAP_M apart, in one multibody run")
    c.add_argument("--panel-m", type=float, default=3.0, help="panel size in m (default 3)")
    c.add_argument("--kg-m", type=float, help="centre of gravity above the keel (default: T)")
    c.add_argument("--roll-damping", type=float, default=0.05,
                   help="linear roll damping, fraction of critical (default 0.05)")
    c.add_argument("--threads", type=int, help="threads for the BEM solver (default: all)")
    sub.add_parser("list", help="list the bundled RAO tables")
    args = p.parse_args(argv)
    if args.command == "list":
        from seabench.controllers.rao import bundled_names
        for name in bundled_names():
            print(f"{name}: {_source_of(name)}")
        return 0
    L, B, T = _triple(args.barge, "--barge")
    if args.pair is not None and not (math.isfinite(args.pair) and args.pair > 0):
        raise ConfigError(f"wants a gap > 0 m (got {args.pair})", field="--pair")
    if not (math.isfinite(args.panel_m) and 0 < args.panel_m <= max(L, B)):
        raise ConfigError(f"must be > 0 m and at most the barge's length or beam, "
                          f"{max(L, B):g} m (got {args.panel_m})", field="--panel-m")
    if not 0 <= args.roll_damping < 1:
        raise ConfigError(f"must be a fraction of critical, at least 0 and below 1 "
                          f"(got {args.roll_damping})", field="--roll-damping")
    from seabench.controllers.rao import format_rao_csv
    tables, fig = compute(L, B, T, gap_m=args.pair, panel_m=args.panel_m, kg_m=args.kg_m,
                          roll_damping=args.roll_damping, threads=args.threads)
    kg = T if args.kg_m is None else args.kg_m
    if args.pair is not None:
        dy = (B + args.pair) / 2
        what = (f"two identical barges side by side in one multibody run (interaction "
                f"included), gap {args.pair:g} m between the hulls: body a centred at "
                f"(0,{dy:g}) m (port), body b at (0,{-dy:g}) m (starboard), parallel, bows "
                f"towards +x; wave phase at the origin midway between them")
        flags = f" --pair {args.pair:g}"
    else:
        what, flags = "one barge", ""
    source = (f"Capytaine {fig['capytaine']} BEM (e^-iwt, conjugated to +iwt), bench rao "
              f"compute --barge {L:g},{B:g},{T:g}{flags} --panel-m {args.panel_m:g}: {what}, "
              f"box L={L:g} m B={B:g} m T={T:g} m, "
              f"KG={kg:g} m, radii of gyration 0.35B/0.25L/0.25L, free floating, deep water, "
              f"rho {RHO_KG_M3:g}, {fig['hull_panels']} hull panels ({args.panel_m:g} m) + "
              f"{fig['lid_panels']} lid, "
              f"roll damping {args.roll_damping:g} of critical added; headings 180-360 "
              f"mirrored from 0-180" + ("" if args.pair is not None else
                                         "; sway/roll/yaw 0 at 0 and 180 deg by symmetry"))
    notes = {"water_depth_m": "inf", "hull": f"box {L:g} x {B:g} x {T:g} m" + (
        f" (two: a and b, gap {args.pair:g} m)" if args.pair is not None else "")}
    text = format_rao_csv(tables if args.pair is not None else tables[0], source=source,
                          notes=notes)
    if args.out:
        Path(args.out).write_text(text, encoding="utf-8")
    else:
        sys.stdout.write(text)
    print(f"bench rao: {fig['hull_panels']} hull + {fig['lid_panels']} lid panels, "
          f"{fig['omegas']} frequencies x {fig['headings_computed']} headings solved in "
          f"{fig['seconds']:.1f} s (roll natural frequency {fig['roll_natural_rad_s']:.3f} "
          f"rad/s){', written to ' + args.out if args.out else ''}", file=sys.stderr)
    return 0


def _source_of(name: str) -> str:
    from seabench.controllers import rao
    try:
        bodies = rao._bundled_bodies(name)
    except rao.MotionError as err:  # a list shows a broken table, it does not stop
        return f"cannot load: {err}"
    names = [b for b in bodies if b]
    first = next(iter(bodies.values()))
    return first.meta.get("source", "") + (f" (bodies: {', '.join(names)})" if names else "")
