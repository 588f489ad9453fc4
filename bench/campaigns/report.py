"""Self-contained HTML reports of a run or a campaign (``bench report RUN|CAMPAIGN``).

A run report (``<runs>/<run_id>/report.html``) has the time histories (commanded vs measured
deck motion, lifting-end displacement and deformation, stresses at A and B with the allowable
lines), the spectra of commanded vs achieved motion, the tracking metrics, the stresses at
model and prototype scale (Table 5: σ_p = C_E σ_m), the comparison with the paper's section 5.3
measurements (``controllers.constants``: the deformation per sea state, the rough sea's tension
at A and compression at B) with deviations, the PASS/FAIL table when the run is a campaign step, and
the manifest. A campaign report (``<runs>/campaigns/<name>/report.html``) has the PASS/FAIL
table of every step, the paper comparison across steps and each step's figures. PNG figures
(matplotlib, Agg backend) are embedded as base64 data URIs, so one file is the whole report.
"""
from __future__ import annotations

import argparse
import base64
import html
import io
import json
import re
from pathlib import Path
from typing import Any

import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy.interpolate import CubicSpline  # noqa: E402

from seabench.controllers.constants import PAPER_DEFORMATION_MM, PAPER_STRESS_MPA  # noqa: E402
from seabench.controllers.seastate import DOFS, UNITS  # noqa: E402
from seabench.sim.arm_calibration import load_validation  # noqa: E402

from seabench.bench.store.dhdas import imported_stress_channels  # noqa: E402
from seabench.bench.analysis.metrics import (BAND_SHARE_OF_PEAK, STILL_HS, spectra, stroke_phase_profile,  # noqa: E402
                      uniform_window)
from seabench.bench.store.run_record import METRICS_FILE, arm_of, measure_run, recorded_rate_hz  # noqa: E402
from seabench.bench.store.runread import RecordingError, RunReader  # noqa: E402
from seabench.bench.store.strain import laser_lag_s, rigid_lifting_end_mm  # noqa: E402

#: the run measurement that stands for each of the paper's rough-sea stresses
PAPER_STRESS_MEASUREMENT = {"A": "max_tensile_stress_mpa", "B": "max_compressive_stress_mpa"}
PAPER_BAND_PCT = 20.0
_CSS = """body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}
table{border-collapse:collapse;margin:.5em 0 1.5em}td,th{border:1px solid #bbb;padding:3px 8px;
text-align:right}th{background:#eee}td.l,th.l{text-align:left}.PASS{background:#cfc}
.FAIL{background:#fcc}.ERROR{background:#fc9}.INFO{background:#eef}img{max-width:100%}
pre{background:#f6f6f6;padding:.6em;overflow-x:auto;font-size:85%}"""


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def _img(uri: str, alt: str) -> str:
    return f'<p><img src="{uri}" alt="{html.escape(alt)}"></p>'


def _table(head: list[str], rows: list[list[Any]], classes: list[str] | None = None) -> str:
    def cell(v: Any) -> str:
        if isinstance(v, float):
            return f"<td>{v:.4g}</td>"
        return f'<td class="l">{html.escape("" if v is None else str(v))}</td>'
    out = ["<table><tr>" + "".join(f'<th class="l">{html.escape(h)}</th>' for h in head) + "</tr>"]
    for i, r in enumerate(rows):
        cls = f' class="{classes[i]}"' if classes and classes[i] else ""
        out.append(f"<tr{cls}>" + "".join(cell(v) for v in r) + "</tr>")
    return "\n".join(out) + "</table>"


# -- figures --------------------------------------------------------------------------------
def figure_deck(a: dict, t0: float) -> str:
    """Commanded vs measured heave and pitch, and the measured-minus-commanded error."""
    t = a["t_s"] - t0
    fig, axes = plt.subplots(2, 1, figsize=(10, 5.2), sharex=True)
    for ax, dof, unit in ((axes[0], "heave", "mm"), (axes[1], "pitch", "deg")):
        ax.plot(t, a[f"{dof}_cmd_{unit}"], lw=2.2, color="#bbb", label="commanded")
        ax.plot(t, a[f"{dof}_meas_{unit}"], lw=0.9, color="C0", label="measured (legs, FK)")
        if dof == "pitch" and "attitude_pitch_deg" in a:
            ax.plot(a["attitude_t_s"] - t0, a["attitude_pitch_deg"], lw=0.6, color="C1",
                    label="attitude sensor", alpha=0.8)
        ax.set_ylabel(f"{dof} ({unit})")
        ax.grid(alpha=0.3)
        err = ax.twinx()
        err.plot(t, a[f"{dof}_meas_{unit}"] - a[f"{dof}_cmd_{unit}"], lw=0.6, color="C3",
                 alpha=0.7)
        err.set_ylabel(f"measured − commanded ({unit})", color="C3", fontsize=8)
        err.tick_params(axis="y", colors="C3", labelsize=7)
        lines = ax.get_legend_handles_labels()
        ax.legend(lines[0] + [err.lines[0]], lines[1] + ["error (right axis)"],
                  loc="upper left", fontsize=7, ncol=4)
    axes[1].set_xlabel("time from motion start (s)")
    axes[0].set_title("Deck motion: commanded vs measured")
    return _png(fig)


def figure_lifting_end(a: dict, t0: float, geom,
                       window_s: tuple[float, float] | None = None) -> str:
    """Laser (lifting-end displacement from rest), the deck's rigid share, and their difference."""
    tl = a["laser_t_s"] - t0
    rest = np.nanmedian(a["laser_mm"][: max(3, int(np.sum(a["t_s"] < t0)))])
    disp = a["laser_mm"] - rest
    rigid = rigid_lifting_end_mm(a["heave_meas_mm"], a[("pitch" if geom.tilt_index == 4 else
                                                         "roll") + "_meas_deg"], geom)
    ok = np.isfinite(a["laser_t_s"]) & np.isfinite(a["laser_mm"])
    lo, hi = window_s or (5.0, float(np.nanmax(a["laser_t_s"])) - t0 - 5.0)
    lag = laser_lag_s(a["laser_t_s"][ok], a["laser_mm"][ok], a["pose_t_s"], rigid, t0 + lo,
                      t0 + hi)   # the same lag as the lifting_end_deformation_mm reading
    rigid_l = CubicSpline(a["pose_t_s"], rigid)(a["laser_t_s"] - lag)
    fig, axes = plt.subplots(2, 1, figsize=(10, 5.2), sharex=True,
                             gridspec_kw={"height_ratios": [3, 2]})
    axes[0].plot(a["pose_t_s"] - t0, rigid, lw=2.2, color="#bbb", label="deck-carried (rigid)")
    axes[0].plot(tl, disp, lw=0.9, color="C2", label="laser (from rest)")
    axes[0].set_ylabel("displacement (mm)")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title("Lifting-end vertical displacement")
    axes[1].plot(tl, disp - rigid_l, lw=0.8, color="C3",
                 label=f"laser − rigid (laser time stamps shifted by {1e3 * lag:.1f} ms)")
    axes[1].set_ylabel("deformation (mm)")
    axes[1].legend(loc="lower right", fontsize=7, framealpha=0.9)
    axes[1].set_xlabel("time from motion start (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
    return _png(fig)


def figure_stress(a: dict, t0: float, material) -> str:
    """Stresses at every gauge, with the allowable lines (left) and zoomed (right)."""
    allow_t, allow_c = material.allowable_mpa()
    cols = [c for c in a if c.startswith("stress_") and c.endswith("_mpa")]
    t = (a["strain_t_s"] if "strain_t_s" in a else a["t_s"]) - t0
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), gridspec_kw={"width_ratios": [1, 2]})
    for i, c in enumerate(cols):
        sec = c.split("_")[1].upper()
        for ax in axes:
            ax.plot(t, a[c], lw=0.9, color=f"C{i}", label=f"section {sec}")
    axes[0].axhline(allow_t, color="r", ls="--", lw=1, label=f"allowable tension {allow_t:.2f}")
    axes[0].axhline(-allow_c, color="r", ls=":", lw=1,
                    label=f"allowable compression −{allow_c:.1f}")
    axes[0].set_ylim(-allow_c * 1.1, allow_t * 1.2)
    axes[0].set_title("Stress vs allowable (MPa)")
    axes[1].set_title("Stress, zoomed (tension +)")
    for ax in axes:
        ax.set_xlabel("time from motion start (s)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    axes[0].set_ylabel("stress (MPa)")
    return _png(fig)


def figure_spectra(a: dict, t0: float, duration_s: float) -> str:
    """Amplitude spectra of commanded vs measured heave and pitch over the motion."""
    keep = (a["t_s"] >= t0) & (a["t_s"] <= t0 + duration_s)
    t = a["t_s"][keep]
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.5))
    for ax, dof, unit in ((axes[0], "heave", "mm"), (axes[1], "pitch", "deg")):
        for kind, style in (("cmd", dict(lw=2.2, color="#bbb")),
                            ("meas", dict(lw=0.9, color="C0"))):
            y = a[f"{dof}_{kind}_{unit}"][keep]
            if len(y) < 8:
                continue
            grid = np.linspace(t[0], t[-1], len(t))
            yy = np.interp(grid, t, y)
            spec = 2 * np.abs(np.fft.rfft((yy - yy.mean()) * np.hanning(len(yy)))) / (len(yy) / 2)
            f = np.fft.rfftfreq(len(yy), grid[1] - grid[0])
            ax.semilogy(f, np.maximum(spec, 1e-6), label="commanded" if kind == "cmd"
                        else "measured", **style)
        ax.set_xlim(0, 2.0)
        ax.set_ylim(1e-5, None)
        ax.set_xlabel("frequency (Hz)")
        ax.set_ylabel(f"{dof} amplitude ({unit})")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Spectra of commanded vs achieved motion (Hann window)")
    return _png(fig)


def _steady(sea: dict, t0: float, dur: float) -> tuple[float, float]:
    """The steady window (after the taper in, before the taper out), loop time."""
    taper = float(sea.get("taper_s") or 0.0)
    if dur <= 2 * taper:
        return t0, t0 + dur
    return t0 + taper, t0 + dur - taper


def figure_reversals(a: dict, window: tuple[float, float], legs: list[str]) -> str | None:
    """Each leg's following error against the phase of its stroke over the steady window:
    the paper's "relatively large displacement change at the highest point and the lowest
    point" shows as peaks at 0° (top) and 180° (bottom), where the leg reverses."""
    keep = (a["t_s"] >= window[0]) & (a["t_s"] <= window[1])
    if keep.sum() < 32:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6), sharex=True)
    for k, leg in enumerate(legs):
        target = a[f"{leg}_target_mm"][keep]
        error = a[f"{leg}_following_error_mm"][keep]
        ok = np.isfinite(target) & np.isfinite(error)
        if ok.sum() < 32 or np.ptp(target[ok]) == 0:
            continue
        centres, mean, peak = stroke_phase_profile(target[ok], error[ok])
        axes[0].plot(centres, mean, lw=1.0, color=f"C{k}", label=leg)
        axes[1].plot(centres, peak, lw=1.0, color=f"C{k}", label=leg)
    for ax, what in ((axes[0], "mean"), (axes[1], "max")):
        for x, name in ((0, "top"), (180, "bottom"), (360, "top")):
            ax.axvline(x, color="#999", lw=0.8, ls="--")
            ax.text(x, 1.0, name, transform=ax.get_xaxis_transform(), ha="center",
                    va="bottom", fontsize=7, color="#666")
        ax.set_xlim(0, 360)
        ax.set_xticks(range(0, 361, 45))
        ax.set_xlabel("phase of the leg's stroke (°)")
        ax.set_ylabel(f"{what} |following error| (mm)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, ncol=3)
    fig.suptitle("Following error vs phase of the stroke (steady window): peaks at the reversals")
    return _png(fig)


def figure_fidelity(a: dict, window: tuple[float, float], rate_hz: float) -> str | None:
    """Welch PSDs of commanded vs measured motion per commanded DOF, and the transfer
    function (H1: gain and phase) over the band where the command has its energy: what the
    fidelity figures (hs, Tp, coherence, gain, phase) are computed from."""
    shown = []
    for dof, unit in zip(DOFS, UNITS):
        c, m = a.get(f"{dof}_cmd_{unit}"), a.get(f"{dof}_meas_{unit}")
        if c is None or m is None:
            continue
        both = uniform_window(a["t_s"], np.column_stack([c, m]), *window, rate_hz)
        if len(both) < 32 or not np.all(np.isfinite(both)) or 4 * np.std(both[:, 0]) < STILL_HS:
            continue
        shown.append((dof, unit, spectra(both[:, 0], both[:, 1], rate_hz)))
    if not shown:
        return None
    fig, axes = plt.subplots(3, len(shown), figsize=(5.5 * len(shown), 7.5), squeeze=False,
                             sharex="col")
    for col, (dof, unit, sp) in enumerate(shown):
        psd, gain, phase = axes[:, col]
        psd.semilogy(sp.f, np.maximum(sp.p_cc, 1e-12), lw=2.2, color="#bbb", label="commanded")
        psd.semilogy(sp.f, np.maximum(sp.p_mm, 1e-12), lw=0.9, color="C0", label="measured")
        psd.set_ylabel(f"{dof} PSD ({unit}²/Hz)")
        psd.legend(fontsize=7)
        band = sp.band
        lo, hi = sp.f[band].min(), sp.f[band].max()
        gain.plot(sp.f[band], np.abs(sp.h[band]), "o-", ms=2.5, lw=0.9, color="C2")
        gain.axhline(1.0, color="#999", lw=0.8, ls="--")
        gain.set_ylabel("gain |H1|")
        phase.plot(sp.f[band], np.degrees(np.unwrap(np.angle(sp.h[band]))), "o-", ms=2.5,
                   lw=0.9, color="C3")
        phase.axhline(0.0, color="#999", lw=0.8, ls="--")
        phase.set_ylabel("phase (°, negative: lags)")
        phase.set_xlabel("frequency (Hz)")
        for ax in (psd, gain, phase):
            ax.axvspan(lo, hi, color="C2", alpha=0.06)
            ax.grid(alpha=0.3)
            ax.set_xlim(0, min(rate_hz / 2, max(3 * hi, 0.5)))
        psd.set_title(f"{dof}: band {lo:.3f}-{hi:.3f} Hz (command PSD ≥ "
                      f"{BAND_SHARE_OF_PEAK:.0%} of peak)", fontsize=9)
    fig.suptitle("Fidelity: PSD overlays and transfer function (steady window, Welch/Hann)")
    return _png(fig)


# -- run report -----------------------------------------------------------------------------
def preset_of(manifest: dict) -> str | None:
    """The Table 7 preset a run played (``preset rough`` in its sea state), or None."""
    sea = manifest.get("sea_state") or {}
    m = re.match(r"preset (\w+)", str(sea.get("description") or sea.get("name") or ""))
    return m.group(1) if m else None


def paper_rows(preset: str | None, meas: dict) -> list[list[Any]]:
    """[quantity, paper, this run, deviation %, within ±20 %] for the run's preset."""
    rows = []
    if preset in PAPER_DEFORMATION_MM:
        rows.append(["lifting_end_deformation_mm", PAPER_DEFORMATION_MM[preset]])
    if preset == "rough":
        rows += [[PAPER_STRESS_MEASUREMENT[k], v] for k, v in PAPER_STRESS_MPA.items()]
    out = []
    for name, paper in rows:
        got = meas.get(name)
        dev = None if got is None else 100.0 * (got / paper - 1)
        ok = None if dev is None else ("yes" if abs(dev) <= PAPER_BAND_PCT else "no")
        out.append([name, paper, got, dev, ok])
    return out


#: the comparison table's columns (run report; the campaign report adds "step" in front)
PAPER_HEAD = ["measurement", "paper", "this run", "deviation %", f"within ±{PAPER_BAND_PCT:g} %",
              "this run, full beat", "twin in-sample %", "twin out-of-sample %"]


def twin_columns(preset: str | None, rows: list[list[Any]], meas: dict,
                 validation: dict | None) -> list[list[Any]]:
    """``paper_rows`` with three columns added: the run's deformation over the full beat
    period (``lifting_end_deformation_beat_mm``), and the arm twin's error against the same
    paper number when fitted to all five (in-sample) and when the row's sea state was left
    out of the fit (out-of-sample, ``bench sim calibrate --hold-out``; the stresses have no
    out-of-sample value: the paper gives them for the rough sea only)."""
    out = []
    for r in rows:
        key = preset if r[0] == "lifting_end_deformation_mm" else next(
            (k for k, m in PAPER_STRESS_MEASUREMENT.items() if m == r[0]), None)
        beat = meas.get("lifting_end_deformation_beat_mm") if key == preset else None
        inside = outside = None
        if validation and key:
            inside = (validation["all"]["in_sample"].get(key) or {}).get("error_pct")
            held = (validation.get(preset) or {}).get("held_out") or {}
            outside = held.get("deformation_error_pct") if key == preset else None
        out.append(r + [beat, inside, outside])
    return out


def validation_note(validation: dict | None) -> str:
    """What the twin columns mean, in plain words (or why they are empty)."""
    if validation is None:
        return ("<p>Twin columns empty: no current validation of the arm twin (run "
                "<code>bench sim calibrate --all --save</code> after a recalibration).</p>")
    held = ", ".join(f"{k} {v['held_out']['deformation_error_pct']:+.1f} %"
                     for k, v in validation.items() if k != "all")
    return (f"<p>{html.escape(validation['all']['sentence'])} The in-sample column is the "
            "twin's error with those values (a fit, not a test). The out-of-sample column "
            "refits the twin without the row's sea state and predicts it (held-out errors: "
            f"{html.escape(held)}). This run's full-beat column is the deformation over the "
            "fitted response's full beat period, independent of the run's length "
            "(docs/arm-model.md).</p>")


def _load_run(run_dir: Path) -> tuple[dict, dict, dict, list]:
    """(manifest, arrays, metrics, events) of a run; the manifest's outcome, stop time and
    sample count as the reader finds them (a killed recorder's manifest still says running,
    stopped None: the run is crashed, stopped at its writer's last heartbeat)."""
    with RunReader(run_dir) as run:
        s = run.summary()
        man = {**run.manifest, "outcome": s.outcome, "stopped_utc": s.stopped_utc,
               "sample_count": s.sample_count}
        return man, run.arrays(), _metrics(run_dir), run.events()


def _metrics(run_dir: Path) -> dict:
    try:
        return json.loads((run_dir / METRICS_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}


def run_sections(run_dir: Path, verdicts: dict | None = None, *, figures: bool = True) -> str:
    """The HTML body of one run's report."""
    man, a, metrics, events = _load_run(run_dir)
    sea = man.get("sea_state") or {}
    t0 = metrics.get("motion_t0_s", float(a["t_s"][0]) if len(a["t_s"]) else 0.0)
    dur = float(sea.get("duration_s") or 0.0)
    meas = measure_run(run_dir, sea, metrics) if metrics and "duration_s" in sea else {}
    material, geom = arm_of(man.get("arm_overrides"))   # the arm the run was recorded with
    a.update(imported_stress_channels(run_dir, a["t_s"], material.e_pa, existing=list(a)))
    out = [f"<h2>Run {html.escape(man['run_id'])}: {html.escape(str(sea.get('name', '')))}</h2>",
           f"<p>operator {html.escape(str(man.get('operator')))}, outcome "
           f"<b>{html.escape(str(man.get('outcome')))}</b>, started {man.get('started_utc')}, "
           f"stopped {man.get('stopped_utc')}, {man.get('sample_count')} samples"
           + (f", campaign {html.escape(str(man['campaign']))} step "
              f"{html.escape(str(man.get('step')))}" if man.get("campaign") else "") + "</p>"]
    if verdicts:
        out.append("<h3>Limits</h3>" + verdict_table(verdicts))
    if figures and len(a["t_s"]) > 4:
        out.append(_img(figure_deck(a, t0), "deck motion"))
        if "laser_mm" in a:
            taper = float(sea.get("taper_s") or 0.0)
            window = (taper, dur - taper) if dur > 2 * taper else None
            out.append(_img(figure_lifting_end(a, t0, geom, window), "lifting-end displacement"))
        if any(c.startswith("stress_") for c in a):
            out.append(_img(figure_stress(a, t0, material), "stresses"))
        if dur:
            out.append(_img(figure_spectra(a, t0, dur), "spectra"))
            window = _steady(sea, t0, dur)
            legs = sorted({c.split("_")[0] for c in a if c.endswith("_following_error_mm")
                           and not c.endswith("_drive_following_error_mm")})
            rate_hz = recorded_rate_hz(man, metrics)
            for uri, alt in ((figure_reversals(a, window, legs), "following error vs phase"),
                             (figure_fidelity(a, window, rate_hz), "fidelity")):
                if uri:
                    out.append(_img(uri, alt))
    out.append("<h3>Tracking</h3>" + tracking_table(metrics))
    if meas:
        c_e = material.similitude.ratio("stress")
        rows = [[k.replace("_mpa", ""), meas.get(k), meas.get("prototype_" + k)]
                for k in ("max_tensile_stress_mpa", "max_compressive_stress_mpa")]
        out.append(f"<h3>Stresses, model and prototype (C_E = {c_e:.4g})</h3>"
                   + _table(["peak stress", "model (MPa)", "prototype (MPa)"], rows)
                   + yield_notes(material, [r[2] for r in rows]))
        pr = paper_rows(preset_of(man), meas)
        if pr:
            validation = load_validation()
            out.append("<h3>Comparison with the paper (section 5.3)</h3>" + _table(
                PAPER_HEAD, twin_columns(preset_of(man), pr, meas, validation),
                ["PASS" if r[4] == "yes" else "FAIL" if r[4] == "no" else "" for r in pr])
                + validation_note(validation))
    notes = [e for e in events if e.kind in ("state", "fault", "command", "note", "import")]
    out.append("<h3>Events</h3>" + _table(["t (s)", "kind", "text"],
               [[e.t_s - t0, e.kind, e.text] for e in notes[:200]]))
    shown = {k: v for k, v in man.items() if k not in ("config_text",)}
    ctl = shown.get("controller")
    if isinstance(ctl, dict) and "fuzzy_rules_toml" in ctl:
        shown["controller"] = {**ctl, "fuzzy_rules_toml": "(below)"}
    out.append("<h3>Manifest</h3><pre>" + html.escape(json.dumps(shown, indent=1)) + "</pre>")
    if isinstance(ctl, dict) and ctl.get("fuzzy_rules_toml"):
        out.append("<details><summary>fuzzy rule tables</summary><pre>"
                   + html.escape(ctl["fuzzy_rules_toml"]) + "</pre></details>")
    out.append("<details><summary>configuration (sha256 "
               f"{man.get('config_sha256')})</summary><pre>"
               + html.escape(man.get("config_text") or "") + "</pre></details>")
    return "\n".join(out)


def yield_notes(material, prototype_mpa: list[float | None]) -> str:
    """Paragraphs for the prototype-scale stresses above the prototype's yield."""
    notes = [n for n in (material.yield_note(x) for x in prototype_mpa) if n]
    return "".join(f"<p class='note'><b>Note:</b> {html.escape(n)}.</p>" for n in notes)


def tracking_table(metrics: dict) -> str:
    rows = []
    for dof, m in (metrics.get("dof") or {}).items():
        if m.get("amplitude_error_pct") is None:
            continue
        rows.append([dof, m.get("unit"), m.get("amplitude_cmd"), m.get("amplitude_meas"),
                     m.get("amplitude_error_pct"), m.get("phase_lag_deg"), m.get("rms_error")])
    return _table(["DOF", "unit", "amplitude cmd", "amplitude meas", "error %", "lag (deg)",
                   "rms error"], rows)


def verdict_table(verdicts: dict) -> str:
    rows, cls = [], []
    for name, v in verdicts.items():
        lim = " ".join(x for x in (f"≥ {v['min']:g}" if v.get("min") is not None else "",
                                   f"≤ {v['max']:g}" if v.get("max") is not None else "") if x)
        verdict = v["verdict"] + (" (informational)" if v.get("informational") else "")
        rows.append([name, v.get("value"), lim, verdict])
        cls.append("INFO" if v.get("informational") and v["verdict"] == "PASS" else v["verdict"])
    return _table(["measurement", "value", "limits", "verdict"], rows, cls)


def _page(title: str, body: str) -> str:
    return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}"
            f"</title><style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1>"
            f"{body}</body></html>\n")


def write_run_report(run_dir) -> Path:
    """Write ``run_dir/report.html``; returns its path. Raises RecordingError."""
    run_dir = Path(run_dir)
    verdicts = None
    man = RunReader(run_dir).manifest
    if man.get("campaign"):
        st = _state(run_dir.parent, man["campaign"]) or {}
        verdicts = (st.get("steps", {}).get(str(man.get("step"))) or {}).get("limits")
    out = run_dir / "report.html"
    out.write_text(_page(f"seabench run {run_dir.name}", run_sections(run_dir, verdicts)),
                   encoding="utf-8")
    return out


# -- campaign report ------------------------------------------------------------------------
def _state(runs_dir: Path, name: str) -> dict | None:
    try:
        return json.loads((Path(runs_dir) / "campaigns" / name / "state.json").read_text())
    except (OSError, ValueError):
        return None


def write_campaign_report(runs_dir, name: str) -> Path:
    """Write ``runs_dir/campaigns/<name>/report.html`` from the campaign's state file and its
    runs (each run also gets its own report); returns the path. Raises RecordingError if
    the campaign has no state."""
    runs_dir = Path(runs_dir)
    st = _state(runs_dir, name)
    if st is None:
        raise RecordingError(f"no campaign {name!r} in {runs_dir / 'campaigns'}")
    steps = st.get("steps", {})
    rows, cls, paper, pcls, body = [], [], [], [], []
    validation = load_validation()
    for key, s in steps.items():
        rows.append([key, s["outcome"], s.get("run_id"), s.get("error") or ""])
        cls.append(s["outcome"])
        m = s.get("measurements") or {}
        preset = key.split("#")[0] if key.split("#")[0] in PAPER_DEFORMATION_MM else None
        for r in twin_columns(preset, paper_rows(preset, m), m, validation):
            paper.append([key] + r)
            pcls.append("PASS" if r[4] == "yes" else "FAIL" if r[4] == "no" else "")
        if s.get("run_id") and (runs_dir / s["run_id"]).is_dir():
            section = run_sections(runs_dir / s["run_id"], s.get("limits"))
            (runs_dir / s["run_id"] / "report.html").write_text(
                _page(f"seabench run {s['run_id']}", section), encoding="utf-8")
            body.append(section)
    head = [f"<p>campaign file {html.escape(str(st.get('source')))} (sha256 "
            f"{st.get('sha256')})</p>", "<h2>Steps</h2>",
            _table(["step", "outcome", "run", "error"], rows, cls)]
    if paper:
        head += ["<h2>Comparison with the paper (section 5.3)</h2>",
                 _table(["step"] + PAPER_HEAD, paper, pcls), validation_note(validation)]
    out = runs_dir / "campaigns" / name / "report.html"
    out.write_text(_page(f"seabench campaign {name}", "\n".join(head + body)), encoding="utf-8")
    return out


def main_report(argv) -> int:
    """``bench report RUN|CAMPAIGN [--dir RUNS]``: write the report, print its path."""
    from seabench.bench.store.runread import default_runs_dir, resolve_run
    ap = argparse.ArgumentParser(prog="bench report", description=__doc__.split("\n\n")[0])
    ap.add_argument("target", help="run id / prefix / 'latest' / path, or a campaign name or TOML")
    ap.add_argument("--dir", help="runs directory (default: the bench's [recording] directory)")
    args = ap.parse_args(argv)
    args.dir = args.dir or default_runs_dir()
    name = args.target
    if name.endswith(".toml"):
        from seabench.bench.campaigns.campaign import load_campaign
        name = load_campaign(name).name
    if _state(Path(args.dir), name) is not None:
        print(write_campaign_report(args.dir, name))
    else:
        print(write_run_report(resolve_run(args.target, args.dir)))
    return 0


__all__ = ["write_run_report", "write_campaign_report", "main_report", "paper_rows",
           "PAPER_DEFORMATION_MM"]
