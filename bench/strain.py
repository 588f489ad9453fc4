"""Strain gauges to stress, the allowable check, the lifting-end deformation, DHDAS import.

Strain. A bridge of ``N`` active arms (quarter 1, half 2, full 4; a bending half bridge with a
gauge on each face counts 2) with gauge factor ``GF`` gives ``Vo/Vex = N·GF·ε/4`` (small
strains, linearised). A logger that shows "indicated" strain assumes its own bridge and gauge
factor (the DH5902N defaults to a quarter bridge and GF 2.00); ``true_strain_ue`` corrects it.
Stress is ``E·ε`` with E of the PMMA model (``config/arm.toml`` ``[material]``); the allowable
stresses are strength / safety factor (75.8/1.5 = 50.53 MPa tension, 135.9/1.5 = 90.6 MPa
compression); prototype stresses are model stresses × C_E (Table 5, ``bench.similitude``).

Deformation. ``deformation_from_signal`` is the section 5.3 reading of Figure 20: half the
peak-to-peak of (laser − the deck-carried rigid motion of the lifting end) over a window.
It lives in ``controllers.signals`` so that ``sim.arm_calibration`` calibrates the twin on the
very reading the campaigns report.

DHDAS import. The paper's DH5902N logger has no Modbus; its records reach seabench as DHDAS
text exports after the run. ``read_dhdas`` reads them (accepted layouts: ``DHDAS_FORMATS``),
``merge_into_run`` aligns the logger's time base to the run's (cross-correlation of a logger
channel with the run's own strain or laser channel, or a given offset) and writes the
channels into the run's ``samples.sqlite`` as a table ``dhdas`` (``seq``, ``t_s`` on the run's
time base, one REAL column per channel, ``dhdas_<name>_<unit>``) with an ``import`` event.
``main_import`` is ``bench runs import RUN FILE``.
"""
from __future__ import annotations

import argparse
import json
import math
import re
import sqlite3
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.interpolate import CubicSpline

from controllers.signals import deformation_from_signal  # one reading for bench and sim

from drivers.errors import ConfigError

from .similitude import Similitude

ARM_CONFIG = Path(__file__).resolve().parent.parent / "config" / "arm.toml"
BRIDGE_ARMS = {"quarter": 1, "half": 2, "full": 4}
LAG_SEARCH_S = 0.1   # the laser-to-pose time-stamp skew searched, ± s
_TILT = {"+x": (4, -1.0), "-x": (4, 1.0), "+y": (3, 1.0), "-y": (3, -1.0)}  # as sim.arm


@dataclass(frozen=True)
class Material:
    """Model material and scales (SI): E, strengths, safety factor, prototype E and C_L."""

    e_pa: float = 3.2e9
    tensile_strength_pa: float = 75.8e6
    compressive_strength_pa: float = 135.9e6
    safety_factor: float = 1.5
    prototype_e_pa: float = 206.0e9
    length_scale: float = 50.0

    def allowable_mpa(self, safety_factor: float | None = None) -> tuple[float, float]:
        """(tension, compression) allowable stresses, MPa (positive magnitudes)."""
        sf = self.safety_factor if safety_factor is None else safety_factor
        if not sf > 0:
            raise ConfigError(f"safety factor must be positive (got {sf})", field="safety_factor")
        return self.tensile_strength_pa / sf / 1e6, self.compressive_strength_pa / sf / 1e6

    @property
    def similitude(self) -> Similitude:
        return Similitude.from_materials(self.prototype_e_pa, self.e_pa, self.length_scale)


@dataclass(frozen=True)
class ArmGeometry:
    """Where the lifting end sits on the deck: lever about the tilt axis (m), tilt DOF, sign."""

    lever_m: float = 1.13
    tilt_index: int = 4
    tilt_sign: float = 1.0


def _arm_toml(path: str | Path | None) -> tuple[dict, str]:
    p = Path(path) if path else ARM_CONFIG
    try:
        return tomllib.loads(p.read_text(encoding="utf-8")), str(p)
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise ConfigError(f"cannot read the arm configuration: {err}", file=str(p)) from None


def load_material(path: str | Path | None = None) -> Material:
    """``[material]`` and ``[prototype]`` of ``config/arm.toml``; raises ConfigError."""
    d, src = _arm_toml(path)
    try:
        m, p = d["material"], d["prototype"]
        return Material(m["e_pa"], m["tensile_strength_pa"], m["compressive_strength_pa"],
                        m.get("safety_factor", 1.5), p["e_pa"], p.get("length_scale", 50.0))
    except KeyError as err:
        raise ConfigError(f"missing key {err}", file=src, field="material") from None


def load_geometry(path: str | Path | None = None) -> ArmGeometry:
    """Lifting-end lever and tilt axis from ``[geometry]`` of ``config/arm.toml``."""
    d, src = _arm_toml(path)
    g = d.get("geometry", {})
    heading = g.get("arm_heading", "-x")
    if heading not in _TILT:
        raise ConfigError(f"arm_heading {heading!r}: want one of {', '.join(_TILT)}", file=src,
                          field="geometry.arm_heading")
    i, sign = _TILT[heading]
    return ArmGeometry(float(g.get("lifting_end_m", 1.13)) + float(g.get("support_offset_m", 0.0)),
                       i, sign)


# -- strain and stress ----------------------------------------------------------------------
def strain_from_bridge_ue(output_mv_per_v: Any, *, bridge: str = "quarter",
                          gauge_factor: float = 2.0) -> np.ndarray:
    """Strain (µε) from a bridge output in mV/V: ε = 4·(Vo/Vex) / (N·GF).

    Raises ConfigError for an unknown bridge or a non-positive gauge factor."""
    n = _arms(bridge, gauge_factor)
    return 4.0 * np.asarray(output_mv_per_v, float) * 1e-3 / (n * gauge_factor) * 1e6


def true_strain_ue(indicated_ue: Any, *, bridge: str = "quarter", gauge_factor: float = 2.0,
                   logger_bridge: str = "quarter", logger_gauge_factor: float = 2.0) -> np.ndarray:
    """Correct a logger's indicated strain (µε) computed for ``logger_bridge`` and
    ``logger_gauge_factor`` to the bridge and gauges actually wired. Raises ConfigError."""
    n, n_log = _arms(bridge, gauge_factor), _arms(logger_bridge, logger_gauge_factor)
    return np.asarray(indicated_ue, float) * (n_log * logger_gauge_factor) / (n * gauge_factor)


def _arms(bridge: str, gauge_factor: float) -> int:
    if bridge not in BRIDGE_ARMS:
        raise ConfigError(f"bridge {bridge!r}: want one of {', '.join(BRIDGE_ARMS)}",
                          field="bridge")
    if not gauge_factor > 0:
        raise ConfigError(f"gauge factor must be positive (got {gauge_factor})",
                          field="gauge_factor")
    return BRIDGE_ARMS[bridge]


def stress_mpa(strain_ue: Any, e_pa: float) -> np.ndarray:
    """Uniaxial stress E·ε in MPa (tension positive) from strain in µε and E in Pa."""
    return np.asarray(strain_ue, float) * 1e-6 * e_pa / 1e6


def prototype_stress_mpa(model_stress_mpa: Any, material: Material) -> np.ndarray:
    """Prototype stress, MPa: model stress × C_σ = C_E (Table 5)."""
    return np.asarray(model_stress_mpa, float) * material.similitude.ratio("stress")


@dataclass(frozen=True)
class AllowableCheck:
    """Peak stresses (MPa, magnitudes) against the allowables; ``ok`` when both are within."""

    max_tensile_stress_mpa: float
    max_compressive_stress_mpa: float
    allowable_tension_mpa: float
    allowable_compression_mpa: float

    @property
    def ok(self) -> bool:
        return (self.max_tensile_stress_mpa <= self.allowable_tension_mpa
                and self.max_compressive_stress_mpa <= self.allowable_compression_mpa)

    @property
    def utilisation(self) -> float:
        """Largest stress / allowable ratio (1 = at the limit)."""
        return max(self.max_tensile_stress_mpa / self.allowable_tension_mpa,
                   self.max_compressive_stress_mpa / self.allowable_compression_mpa)


def check_allowable(stresses_mpa: Any, material: Material | None = None, *,
                    safety_factor: float | None = None) -> AllowableCheck:
    """Largest tension (positive) and compression (negative, as a magnitude) in any of the
    given stress arrays (MPa, NaN ignored) against strength / safety factor."""
    material = material or Material()
    arrays = [np.asarray(s, float).ravel() for s in (stresses_mpa if isinstance(
        stresses_mpa, (list, tuple)) else [stresses_mpa])]
    values = np.concatenate(arrays) if arrays else np.array([])
    values = values[np.isfinite(values)]
    tension = float(max(values.max(), 0.0)) if values.size else 0.0
    compression = float(max(-values.min(), 0.0)) if values.size else 0.0
    a_t, a_c = material.allowable_mpa(safety_factor)
    return AllowableCheck(tension, compression, a_t, a_c)


# -- lifting-end deformation ----------------------------------------------------------------
def rigid_lifting_end_mm(heave_mm: Any, tilt_deg: Any, geometry: ArmGeometry) -> np.ndarray:
    """Vertical motion the deck alone gives the lifting end, mm: heave + lever·tilt (the tilt
    signed so that positive raises the lifting end; small angles, as the arm twin)."""
    return (np.asarray(heave_mm, float)
            + geometry.tilt_sign * geometry.lever_m * 1e3 * np.radians(np.asarray(tilt_deg, float)))


def lifting_end_deformation_mm(t_laser_s, laser_mm, t_pose_s, heave_mm, tilt_deg, *,
                               settle_s: float, end_s: float, period_s: float | None = None,
                               geometry: ArmGeometry | None = None,
                               max_lag_s: float = LAG_SEARCH_S, freqs_hz=None) -> float:
    """The deformation of a recorded run (mm): the laser minus the deck-carried rigid motion
    of the lifting end computed from the measured pose, interpolated to the laser's sample
    times, then ``deformation_from_signal`` over ``[settle_s, end_s]``.

    A reading's time stamp is when its reply arrived, some milliseconds after the sensor
    sampled (and the sensor's and legs' delays differ); at 80 mm of rigid motion every 10 ms
    of skew would add about 0.5 mm. So the laser's lag behind the pose is estimated first, as
    the shift within ``±max_lag_s`` that minimises the residual's variance (the quasi-static
    deformation is in phase with the deck motion, so it does not bias the shift), and the
    rigid motion is taken at the shifted times. ``freqs_hz``: the deck motion's frequencies
    (see ``deformation_from_signal``). NaN and repeated laser samples are dropped.
    Raises ValueError for too few samples."""
    geometry = geometry or load_geometry()
    tl, lm = np.asarray(t_laser_s, float), np.asarray(laser_mm, float)
    tp = np.asarray(t_pose_s, float)
    rigid = rigid_lifting_end_mm(heave_mm, tilt_deg, geometry)
    ok, okp = np.isfinite(tl) & np.isfinite(lm), np.isfinite(tp) & np.isfinite(rigid)
    if ok.sum() < 4 or okp.sum() < 4:
        raise ValueError("too few laser or pose samples for a deformation reading")
    tl, lm = _unique_times(tl[ok], lm[ok])
    tp, rigid = _unique_times(tp[okp], rigid[okp])
    lag = laser_lag_s(tl, lm, tp, rigid, settle_s, end_s, max_lag_s) if max_lag_s > 0 else 0.0
    return deformation_from_signal(tl, lm, _interp(tp, rigid, tl - lag), settle_s=settle_s,
                                   end_s=end_s, period_s=period_s, freqs_hz=freqs_hz)


def laser_lag_s(t_laser, laser, t_pose, rigid, settle_s: float, end_s: float,
                max_lag_s: float = LAG_SEARCH_S) -> float:
    """Lag (s) of the laser's time stamps behind the pose's that minimises the variance of
    laser(t) − rigid(t − lag) in ``[settle_s, end_s]``: a 1 ms grid, refined by a parabola."""
    keep = (t_laser >= settle_s) & (t_laser <= end_s)
    tl, lm = t_laser[keep], laser[keep]
    if tl.size < 4:
        return 0.0
    lags = np.arange(-max_lag_s, max_lag_s + 5e-4, 1e-3)
    spline = CubicSpline(t_pose, rigid)
    cost = np.array([np.var(lm - spline(tl - g)) for g in lags])
    i = int(np.argmin(cost))
    if 0 < i < len(lags) - 1:
        c0, c1, c2 = cost[i - 1:i + 2]
        den = c0 - 2 * c1 + c2
        if den > 0:
            return float(lags[i] + 0.5 * 1e-3 * (c0 - c2) / den)
    return float(lags[i])


def _interp(t: np.ndarray, y: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Cubic-spline interpolation (a loop-rate pose sampled at 10 Hz is smooth; linear
    interpolation would shave its peaks by ω²h²/8, 0.2 % at 4 s)."""
    return CubicSpline(t, y)(at)


def _unique_times(t: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop repeated readings (a sensor value held over several loop cycles)."""
    keep = np.concatenate([[True], np.diff(t) > 0])
    return t[keep], v[keep]


__all__ = ["Material", "ArmGeometry", "AllowableCheck", "BRIDGE_ARMS", "load_material",
           "load_geometry", "strain_from_bridge_ue", "true_strain_ue", "stress_mpa",
           "prototype_stress_mpa", "check_allowable", "rigid_lifting_end_mm",
           "deformation_from_signal", "lifting_end_deformation_mm", "laser_lag_s"]


# -- DHDAS import ---------------------------------------------------------------------------
# Donghua's DHDAS software exports a DH5902N record as text; no public specification was found,
# so the reader accepts the layouts such exports take (see DHDAS_FORMATS) and says what it
# could not understand instead of guessing.
DHDAS_FORMATS = """\
Accepted DHDAS text exports (.txt, .csv, .tsv):
* encoding UTF-8 (with or without BOM), else GB18030/GBK (Chinese headers), else Latin-1;
* any number of header lines before the data; ``key: value``, ``key = value``, ``key<TAB>value``
  or ``key,value`` lines are kept as metadata; the sample rate is read from a key such as
  采样频率 / 采样率 / 频率 / Sample Rate / Sampling Frequency / SampleRate (value in Hz,
  "Hz" optional), the start time from 开始时间 / 起始时间 / Start Time (kept as text);
* one column-name line directly above the data, optionally followed by a units line (first
  cell 单位 / Unit / Units, or every cell a known unit); a name may carry its unit in
  brackets: ``CH1-1(με)``, ``AI1-01 [ue]``, ``时间(s)``;
* data rows of numbers separated by tabs, commas, semicolons or spaces (decimal point '.');
* an optional time column (name 时间 / Time / t, or unit s); without one, t = i / rate and a
  sample rate must be in the header.
Units: με µε ue microstrain -> ue; MPa; mm; V; mV; anything else is kept as written."""
_RATE_KEYS = ("采样频率", "采样率", "频率", "sample rate", "sampling frequency", "samplerate",
              "sampling rate", "frequency", "fs")
_START_KEYS = ("开始时间", "起始时间", "start time", "starttime", "date/time")
_UNIT_ALIASES = {"με": "ue", "µε": "ue", "ue": "ue", "microstrain": "ue", "mpa": "mpa",
                 "mm": "mm", "v": "v", "mv": "mv", "s": "s",
                 "n": "n", "kn": "kn"}
_NUM = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


@dataclass
class DhdasRecord:
    """One imported logger record: ``t_s`` from the logger's own start, one array per channel
    (``units[name]`` its unit), ``sample_rate_hz``, the header metadata and the encoding."""

    source: str
    t_s: np.ndarray
    channels: dict[str, np.ndarray]
    units: dict[str, str]
    sample_rate_hz: float
    header: dict[str, str]
    encoding: str
    start_time: str | None = None    # as written in the header (开始时间 / Start Time)


def _decode(raw: bytes) -> tuple[str, str]:
    for enc in ("utf-8-sig", "gb18030", "latin-1"):
        try:
            return raw.decode(enc), enc
        except UnicodeDecodeError:
            continue
    raise AssertionError("latin-1 decodes anything")


def _cells(line: str) -> list[str]:
    for sep in ("\t", ",", ";"):
        if sep in line:
            return [c.strip().strip('"') for c in line.split(sep)]
    return line.split()


def _name_cells(line: str) -> list[str]:
    """Column names; with a whitespace delimiter ``CH1 [ue]`` stays one name."""
    if any(sep in line for sep in ("\t", ",", ";")):
        return _cells(line)
    return re.findall(r"\S+?\s*[\(\[（][^\)\]）]*[\)\]）]|\S+", line)


def _unit(text: str) -> str:
    u = text.strip().strip("()[]（）").strip()
    return _UNIT_ALIASES.get(u.lower(), _UNIT_ALIASES.get(u, u))


def _name_unit(cell: str) -> tuple[str, str]:
    m = re.match(r"^(.*?)\s*[\(\[（]([^\)\]）]*)[\)\]）]\s*$", cell)
    return (m.group(1).strip(), _unit(m.group(2))) if m else (cell.strip(), "")


def _is_unit_line(cells: list[str]) -> bool:
    first = cells[0].strip().lower() if cells else ""
    return first in ("单位", "unit", "units") or all(
        _unit(c) in _UNIT_ALIASES.values() for c in cells if c)


def read_dhdas(path, *, encoding: str | None = None) -> DhdasRecord:
    """Read a DHDAS text export (formats: ``DHDAS_FORMATS``). Raises ConfigError naming the
    file and line for anything it cannot read (no data, ragged rows, no sample rate)."""
    src = str(path)
    try:
        raw = Path(path).read_bytes()
    except OSError as err:
        raise ConfigError(f"cannot read: {err.strerror}", file=src) from None
    text, enc = (raw.decode(encoding), encoding) if encoding else _decode(raw)
    lines = text.splitlines()
    first = next((i for i, ln in enumerate(lines)
                  if ln.strip() and all(_NUM.match(c) for c in _cells(ln) if c)), None)
    if first is None or first == 0:
        raise ConfigError("no column-name line followed by numeric data rows", file=src)
    above = [i for i in range(first) if lines[i].strip()]
    names_i, units = above[-1], None
    if len(above) >= 2 and _is_unit_line(_cells(lines[above[-1]])):
        names_i, units = above[-2], _cells(lines[above[-1]])
    names = _name_cells(lines[names_i])
    header = _header(lines[:names_i])
    rows = []
    for k, ln in enumerate(lines[first:], start=first + 1):
        if not ln.strip():
            continue
        cells = [c for c in _cells(ln) if c != ""]
        if len(cells) != len(names) or not all(_NUM.match(c) for c in cells):
            raise ConfigError(f"want {len(names)} numbers, got {ln.strip()[:60]!r}", file=src,
                              line=k)
        rows.append([float(c) for c in cells])
    data = np.array(rows, float)
    return _assemble(src, enc, names, units, header, data)


def _header(lines: list[str]) -> dict[str, str]:
    out = {}
    for ln in lines:
        m = re.match(r"^\s*([^:=\t,：]+?)\s*[:=\t,：]\s*(.*?)\s*$", ln)
        if m and m.group(1):
            out[m.group(1)] = m.group(2).strip().strip(",\t")
    return out


def _assemble(src, enc, names, units, header, data) -> DhdasRecord:
    parsed = [_name_unit(n) for n in names]
    if units is not None:
        if units[0].lower() in ("单位", "unit", "units") and len(units) == len(names) + 1:
            units = units[1:]
        parsed = [(n, _unit(u) if u and u.lower() not in ("单位", "unit", "units") else pu)
                  for (n, pu), u in zip(parsed, units)]
    rate = _rate(header)
    t_col = next((i for i, (n, u) in enumerate(parsed)
                  if n.lower() in ("时间", "time", "t", "time(s)") or u == "s"), None)
    if t_col is not None:
        t = data[:, t_col] - data[0, t_col]
        if rate is None and len(t) > 1:
            rate = 1.0 / float(np.median(np.diff(t)))
    elif rate is None:
        raise ConfigError("no time column and no sample rate in the header", file=src)
    else:
        t = np.arange(len(data)) / rate
    chans = {n: data[:, i] for i, (n, _u) in enumerate(parsed) if i != t_col}
    start = next((v for k, v in header.items() if k.strip().lower() in _START_KEYS), None)
    return DhdasRecord(src, t, chans, {n: u for i, (n, u) in enumerate(parsed) if i != t_col},
                       float(rate), header, enc, start)


def _rate(header: dict[str, str]) -> float | None:
    for key, value in header.items():
        if key.strip().lower() in _RATE_KEYS or any(k in key for k in _RATE_KEYS[:3]):
            m = re.search(r"[-+]?\d+\.?\d*(?:[eE][-+]?\d+)?", value)
            if m and float(m.group()) > 0:
                return float(m.group())
    return None


def _finite(t: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ok = np.isfinite(t) & np.isfinite(v)
    return t[ok], v[ok]


def dhdas_channel_name(name: str, unit: str) -> str:
    """Recorder-style channel name for a logger channel: ``dhdas_<name>_<unit>``."""
    ident = re.sub(r"[^a-z0-9]", "", name.lower()) or "ch"
    u = re.sub(r"[^a-z0-9]", "", unit.lower()) or "raw"
    return f"dhdas_{ident}_{u}"


def align_offset_s(t_run, ref, t_log, log, *,
                   max_offset_s: float | None = None) -> tuple[float, float]:
    """(offset s, normalised correlation) such that run time = logger time + offset, by
    cross-correlating the two signals resampled on the logger's grid (sub-sample peak by a
    parabola). Periodic motions repeat: let the logger record span a taper (start it before
    the motion) so that the envelope makes the peak unique."""
    ok = np.isfinite(t_run) & np.isfinite(ref)
    t_run, ref = np.asarray(t_run)[ok], np.asarray(ref)[ok]
    dt = float(np.median(np.diff(t_log)))
    grid = np.arange(t_run[0], t_run[-1], dt)
    r = np.interp(grid, t_run, ref)
    r, lg = r - r.mean(), np.asarray(log, float) - np.mean(log)
    c = np.correlate(r, lg, mode="full")          # c[m + len(lg) - 1] = sum r[k + m] lg[k]
    lags = np.arange(-len(lg) + 1, len(r))
    if max_offset_s is not None:
        keep = np.abs(grid[0] + lags * dt - t_log[0]) <= max_offset_s
        c, lags = c[keep], lags[keep]
    i = int(np.argmax(c))
    frac = 0.0
    if 0 < i < len(c) - 1:
        den = c[i - 1] - 2 * c[i] + c[i + 1]
        frac = 0.5 * (c[i - 1] - c[i + 1]) / den if den < 0 else 0.0
    norm = float(np.linalg.norm(r) * np.linalg.norm(lg)) or 1.0
    return float(grid[0] + (lags[i] + frac) * dt - t_log[0]), float(c[i] / norm)


def merge_into_run(run_dir, dhdas_file, *, align: str = "cross-correlation",
                   offset_s: float | None = None, channel: str | None = None,
                   reference: str | None = None, replace: bool = False) -> dict:
    """Import a DHDAS export into a finished run: table ``dhdas`` and an ``import`` event.

    ``align="cross-correlation"`` finds the offset (run time = logger time + offset) from
    ``channel`` (default: the first strain channel of the record) against the run's
    ``reference`` (default: the run's first ``strain_*_ue`` channel, else ``laser_mm``);
    ``align="offset"`` uses ``offset_s``. Returns what was done (offset_s, correlation,
    channels...). Raises ConfigError for bad arguments or file, RecordingError if the run is
    still recording, cannot be read, or already has an import (unless ``replace``)."""
    from .runread import RecordingError, RunReader, SAMPLES_FILE, writer_alive
    run_dir = Path(run_dir)
    if align not in ("cross-correlation", "offset"):
        raise ConfigError(f"align {align!r}: want cross-correlation or offset", field="align")
    if align == "offset" and offset_s is None:
        raise ConfigError("align='offset' needs offset_s", field="offset_s")
    if writer_alive(run_dir):
        raise RecordingError(f"run {run_dir.name} is still recording")
    rec = read_dhdas(dhdas_file)
    info: dict[str, Any] = {"file": str(dhdas_file), "align": align, "encoding": rec.encoding,
                            "sample_rate_hz": rec.sample_rate_hz, "header": rec.header}
    if align == "cross-correlation":
        chan = channel or next((n for n, u in rec.units.items() if u == "ue"),
                               next(iter(rec.channels)))
        if chan not in rec.channels:
            raise ConfigError(f"no channel {chan!r} in the record (have {', '.join(rec.channels)})",
                              file=str(dhdas_file), field="channel")
        with RunReader(run_dir) as run:
            ref = reference or next((c for c in run.channels if c.startswith("strain_")
                                     and c.endswith("_ue")), "laser_mm")
            if ref not in run.channels:
                raise ConfigError(f"run has no channel {ref!r}", field="reference")
            stamp = {"strain": "strain_t_s", "laser": "laser_t_s"}.get(ref.split("_")[0])
            a = run.arrays([ref] + ([stamp] if stamp in run.channels else []))
        t_ref = a.get(stamp, a["t_s"]) if stamp else a["t_s"]   # the sensor's own read time
        t_ref, ref_v = _unique_times(*_finite(t_ref, a[ref]))
        offset_s, corr = align_offset_s(t_ref, ref_v, rec.t_s, rec.channels[chan])
        info.update(channel=chan, reference=ref, correlation=corr)
    info["offset_s"] = float(offset_s)
    names = {n: dhdas_channel_name(n, rec.units.get(n, "")) for n in rec.channels}
    info["channels"] = names
    _write_import(run_dir / SAMPLES_FILE, rec, names, float(offset_s), info, replace)
    return info


def _write_import(db: Path, rec: DhdasRecord, names: dict[str, str], offset_s: float,
                  info: dict, replace: bool) -> None:
    from .runread import RecordingError
    cols = "".join(f', "{c}" REAL' for c in names.values())
    rows = [(i + 1, float(t + offset_s), *[float(rec.channels[n][i]) for n in names])
            for i, t in enumerate(rec.t_s)]
    try:
        conn = sqlite3.connect(db, isolation_level=None, timeout=5.0)
    except sqlite3.Error as err:
        raise RecordingError(f"{db}: {err}") from err
    try:
        conn.execute("BEGIN IMMEDIATE")
        exists = conn.execute("SELECT 1 FROM sqlite_master WHERE name = 'dhdas'").fetchone()
        if exists and not replace:
            conn.execute("ROLLBACK")
            raise RecordingError(f"{db.parent.name} already has a DHDAS import (replace=True)")
        conn.execute("DROP TABLE IF EXISTS dhdas")
        conn.execute(f"CREATE TABLE dhdas (seq INTEGER PRIMARY KEY, t_s REAL NOT NULL{cols})")
        conn.executemany(f"INSERT INTO dhdas VALUES (?, ?{', ?' * len(names)})", rows)
        seq = conn.execute("SELECT coalesce(max(seq), 0) + 1 FROM events").fetchone()[0]
        n = conn.execute("SELECT coalesce(max(seq), 0) FROM samples").fetchone()[0]
        text = (f"DHDAS import {Path(info['file']).name}: {len(rows)} samples x {len(names)} "
                f"channels, offset {offset_s:+.4f} s ({info['align']})")
        conn.execute("INSERT INTO events VALUES (?, ?, ?, ?, ?, ?, ?)",
                     (seq, n, offset_s, time.time(), "import", text, json.dumps(info)))
        conn.execute("COMMIT")
    except sqlite3.Error as err:
        if conn.in_transaction:
            conn.execute("ROLLBACK")
        raise RecordingError(f"{db}: cannot import: {err}") from err
    finally:
        conn.close()


def read_import(run_dir) -> dict[str, np.ndarray]:
    """The ``dhdas`` table of a run: ``t_s`` (run time base) and each imported channel
    ({} if there is none)."""
    conn = sqlite3.connect(Path(run_dir) / "samples.sqlite")
    try:
        if not conn.execute("SELECT 1 FROM sqlite_master WHERE name = 'dhdas'").fetchone():
            return {}
        cur = conn.execute("SELECT * FROM dhdas ORDER BY seq")
        cols = [d[0] for d in cur.description]
        data = np.array(cur.fetchall(), float).reshape(-1, len(cols))
    finally:
        conn.close()
    return {c: data[:, i] for i, c in enumerate(cols) if c != "seq"}


def main_import(argv: list[str]) -> int:
    """``bench runs import RUN FILE [--offset S] [--channel NAME] [--reference CHANNEL]
    [--dir RUNS] [--replace] [--json]``; exit 0 when imported."""
    from .runs_cli import DEFAULT_RUNS_DIR, resolve_run
    ap = argparse.ArgumentParser(prog="bench runs import",
                                 description="import a DHDAS text export into a run",
                                 epilog=DHDAS_FORMATS,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", help="run id, unique prefix, 'latest' or a path")
    ap.add_argument("file", help="DHDAS text export")
    ap.add_argument("--offset", type=float, help="run time = logger time + OFFSET s "
                    "(default: found by cross-correlation)")
    ap.add_argument("--channel", help="logger channel to correlate (default: first strain)")
    ap.add_argument("--reference", help="run channel to correlate with (default: strain A)")
    ap.add_argument("--dir", default=DEFAULT_RUNS_DIR, help="runs directory")
    ap.add_argument("--replace", action="store_true", help="replace an earlier import")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    run_dir = resolve_run(args.run, args.dir)
    info = merge_into_run(run_dir, args.file, align="offset" if args.offset is not None
                          else "cross-correlation", offset_s=args.offset, channel=args.channel,
                          reference=args.reference, replace=args.replace)
    if args.json:
        print(json.dumps({k: v for k, v in info.items()}, default=str))
    else:
        corr = f", correlation {info['correlation']:.3f}" if "correlation" in info else ""
        print(f"{run_dir.name}: imported {len(info['channels'])} channel(s) "
              f"({', '.join(info['channels'].values())}), offset {info['offset_s']:+.4f} s"
              f"{corr}")
    return 0
