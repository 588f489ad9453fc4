"""The extreme-value report of a sweep: per sea state and controller, a Gumbel and a GEV fit of
each kept measurement's per-case maxima (``bench.analysis.extremes``), with bootstrap
intervals and an exceedance plot, from the rows in ``OUT/rows``.

The bootstrap's generator is seeded from the sweep's root seed, so a report repeats. Beside the
kept measurements, each group has the measured platform responses of ``runner.RESPONSES``:
the fitted maxima of their steady-window excursions next to the spectral estimate
σ·√(2 ln N) (and the expected maximum), σ and N the groups' means of the cases' standard
deviation and mean up-crossing count. The check holds for a Gaussian narrow-band response
(an irregular sea on a near-linear plant); a regular motion's maxima all sit near its
amplitude, and the comparison means nothing there."""
from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np

from seabench.bench.analysis import extremes

from .manifest import read_manifest, read_row
from .runner import RESPONSES

MIN_CASES = 10

_UNITS = {"mm": "mm", "mpa": "MPa", "pct": "%", "deg": "deg", "count": "1"}


#: the similitude quantity of a measurement, by its unit (angles and ratios scale by 1)
_KINDS = {"mm": "length", "mpa": "stress"}


def _file_name(text: str) -> str:
    """A portable file name: a sea state's key holds ``:`` and ``=``."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text)


def _unit(name: str) -> str:
    return _UNITS.get(name.rsplit("_", 1)[-1], "")


def _kind(name: str) -> str | None:
    """The similitude quantity a measurement scales as at prototype (``length``, ``stress``);
    None for what similitude leaves alone or what is at prototype scale already."""
    return None if name.startswith("prototype_") else _KINDS.get(name.rsplit("_", 1)[-1])


def sweep_report(out_dir: Path, *, confidence: float = 0.90) -> dict[str, Any]:
    m = read_manifest(out_dir)
    keep = list(m.header.get("measurements") or [])
    rows = [r for c in m.cases if (r := read_row(out_dir, c.id)) is not None
            and r.get("outcome") == "completed"]
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        key = (str(r.get("factor_sea_state")), str(r.get("factor_controller") or "default"))
        groups.setdefault(key, []).append(r)
    rng = np.random.default_rng(int(m.header.get("root_seed") or 0))
    from seabench.bench.store.strain import load_material
    sim = load_material().similitude
    plots = out_dir / "report"
    out: dict[str, Any] = {"sweep": m.header.get("sweep"), "cases": len(m.cases),
                           "completed": len(rows), "confidence": confidence, "groups": []}
    for (sea, ctrl), rs in sorted(groups.items()):
        label = str(rs[0].get("sea") or sea)   # the sea's name (rows before it: its key)
        g: dict[str, Any] = {"sea_state": sea, "name": label, "controller": ctrl,
                             "cases": len(rs), "measurements": {}}
        for name in keep:
            values = np.array([r.get(name) if r.get(name) is not None else np.nan for r in rs],
                              dtype=float)
            try:
                gum = extremes.fit_gumbel(values, rng=rng, confidence=confidence, field=name)
                gev = extremes.fit_gev(values, rng=rng, confidence=confidence, field=name)
            except ValueError as err:
                g["measurements"][name] = {"error": str(err), "n": int(np.isfinite(values).sum())}
                continue
            plots.mkdir(parents=True, exist_ok=True)
            png = extremes.plot_exceedance([gum, gev], values,
                                           plots / _file_name(f"{label}-{ctrl}-{name}.png"),
                                           quantity=name, unit=_unit(name),
                                           title=f"{label}, {ctrl}: {name}")
            kind = _kind(name)
            row = extremes.summary_row(name, gum, gev, unit=_unit(name),
                                       sim=sim if kind else None, quantity_kind=kind)
            row.setdefault("prototype", None)
            row["plot"] = str(png)
            g["measurements"][name] = row
        g["responses"] = {}
        for dof, unit in RESPONSES.items():
            name = f"response_{dof}_max_{unit}"
            maxima = np.array([r[name] if r.get(name) is not None else np.nan for r in rs],
                              dtype=float)
            sig = [r.get(f"response_{dof}_sigma_{unit}") for r in rs]
            ups = [r.get(f"response_{dof}_upcrossings") for r in rs]
            sig_ok = [v for v in sig if v is not None]
            ups_ok = [v for v in ups if v is not None]
            try:
                if not sig_ok or not ups_ok or np.mean(ups_ok) <= 1:
                    raise ValueError(f"{name}: no sigma and up-crossing count in the rows")
                fits = [fit(maxima, rng=rng, confidence=confidence, field=name)
                        for fit in (extremes.fit_gumbel, extremes.fit_gev)]
                row = extremes.summary_row(name, *fits, unit=unit,
                                           sigma=float(np.mean(sig_ok)),
                                           n_peaks=float(np.mean(ups_ok)))
            except ValueError as err:
                g["responses"][name] = {"error": str(err),
                                        "n": int(np.isfinite(maxima).sum())}
                continue
            plots.mkdir(parents=True, exist_ok=True)
            row["plot"] = str(extremes.plot_exceedance(
                fits, maxima, plots / _file_name(f"{label}-{ctrl}-{name}.png"), quantity=name,
                unit=unit, spectral=row["spectral"]["mpm"], title=f"{label}, {ctrl}: {name}"))
            if unit == "mm":   # the platform's excursion at prototype scale
                c = sim.ratio("length")
                row["prototype"] = {"quantity": "length", "ratio": c,
                                    "mpm_gumbel": row["mpm_gumbel"] * c,
                                    "mpm_gev": row["mpm_gev"] * c,
                                    "spectral_mpm": row["spectral"]["mpm"] * c}
            g["responses"][name] = row
        out["groups"].append(g)
    (out_dir / "report.json").write_text(json.dumps(out, indent=2) + "\n", encoding="utf-8")
    return out
