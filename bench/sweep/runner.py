"""Running a sweep's cases on Dask distributed, and collecting their rows.

    result = run_sweep(load_sweep("campaigns/sweeps/example.toml"), Path("sweeps/example"),
                       workers=2, limit=8)

Each case is a plain synchronous function, ``run_case``: it opens the simulated bench on
virtual time inside the worker process (a coroutine submitted to Dask would run on the
worker's real-time loop), with the case's plant factors and its calibration stream as the
``[sim]`` seed and its arm factors as the arm twin's config/arm.toml values (``arm_factors``:
for that case only, nothing written; the run's manifest records them and ``measure_run``
reads the arm through them), plays the case's motion into a temporary runs directory of its
own, measures the recording (``measure_run``, as a campaign step) and returns one summary row.
A case that fails returns an error row; a case whose worker died comes back from Dask as an
exception and is written as an error row too: nothing is lost, and a rerun into the same
folder runs the error rows again (``manifest.pending``) and skips the finished ones.

The client writes every row as it completes: ``rows/<case id>.json`` (what resuming reads)
and Parquet parts ``parts/part-NNNNN.parquet`` of up to ``PART_ROWS`` rows (what analysis
reads: ``pyarrow.dataset.dataset(out / "parts")``).

Cluster: a ``distributed.LocalCluster`` by default (``workers`` processes of one thread each,
default the machine's CPUs), or the scheduler at ``scheduler`` (``tcp://HOST:PORT``), started
by hand with ``dask scheduler`` and ``dask worker tcp://HOST:PORT --nthreads 1 --nworkers N``.
"""
from __future__ import annotations

import json
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from seabench.drivers.errors import ConfigError

from .manifest import Case, expand, first, mark_done, pending, write_manifest
from .spec import SweepSpec

#: rows per Parquet part: a part is written when this many rows wait, and at the end
PART_ROWS = 64
#: measured DOFs whose steady-window statistics every completed row carries, for the
#: report's check of the fitted maxima against the spectral estimate sigma * sqrt(2 ln N)
RESPONSES = {"heave": "mm", "pitch": "deg"}


def response_stats(run: Any, metrics: dict[str, Any]) -> dict[str, float | int | None]:
    """Per ``RESPONSES`` DOF, over the steady window of the motion (taper in and out left
    out): the largest excursion of the measured pose above its mean, its standard deviation
    and its number of mean up-crossings, as ``response_<dof>_max_<unit>``,
    ``response_<dof>_sigma_<unit>``, ``response_<dof>_upcrossings``."""
    import numpy as np

    from seabench.bench.analysis.extremes import n_peaks_from_series
    planned = run.manifest["sea_state"]
    t0 = float(metrics["motion_t0_s"])
    lo = t0 + float(planned["taper_s"])
    hi = t0 + float(planned["duration_s"]) - float(planned["taper_s"])
    cols = [f"{d}_meas_{u}" for d, u in RESPONSES.items()]
    data = run.samples(cols, frame=False)
    t = np.asarray(data["t_s"], dtype=float)
    inside = (t >= lo) & (t <= hi)
    out: dict[str, float | int | None] = {}
    for (d, u), col in zip(RESPONSES.items(), cols):
        x = np.asarray(data[col], dtype=float)[inside]
        ok = np.isfinite(x)
        name = f"response_{d}"
        if ok.sum() < 16:
            out.update({f"{name}_max_{u}": None, f"{name}_sigma_{u}": None,
                        f"{name}_upcrossings": None})
            continue
        x, tt = x[ok], t[inside][ok]
        dev = x - x.mean()
        out.update({f"{name}_max_{u}": float(dev.max()), f"{name}_sigma_{u}": float(dev.std()),
                    f"{name}_upcrossings": n_peaks_from_series(tt, x)})
    return out


def _worker_address() -> str:
    try:
        from distributed import get_worker
        return get_worker().address
    except (ImportError, ValueError):
        return f"local:{os.getpid()}"


def arm_factors(factors: dict[str, Any]) -> dict[str, Any]:
    """The case's ``arm.<path>`` factors as config/arm.toml fields by TOML path
    (``{"loads.payload_kg": 10.0}``): what the case's arm twin takes instead of the file's
    (``Bench.simulated(arm_overrides=...)``); empty when the sweep varies no arm field."""
    return {name.partition(".")[2]: value for name, value in factors.items()
            if name.partition(".")[0] == "arm"}


def check_arm_factors(cases: list[Case]) -> None:
    """Refuse, before any worker starts, a case whose arm values config/arm.toml's checks
    refuse together (each value is in its range, the spec saw to that, but a payload whose
    weight is below the jacket's share ``calibration.contact_preload_n`` is not an arm):
    ConfigError naming the case, the replaced fields and the failing field."""
    from seabench.controllers.arm_config import load_arm_params
    seen: set[tuple] = set()
    for c in cases:
        arm = arm_factors(c.factors)
        key = tuple(sorted(arm.items()))
        if not arm or key in seen:
            continue
        seen.add(key)
        try:
            load_arm_params(fields=arm)
        except ConfigError as err:
            raise ConfigError(f"case {c.id}: {err}") from None


def check_seas(cases: list[Case], config: str | None = None) -> list[str]:
    """Pre-flight, before any worker starts, the first of ``cases`` of each sea state
    against the bench configuration ``config`` (its platform envelope, legs, limits and the
    loop's band): the steady window, the envelope and the bandwidth refusal, as a play does.
    A sea whose first case is refused refuses the sweep (ConfigError naming the sea, the case
    and what pre-flight said): its other realisations are of the same spectrum, and fits over
    the cases that were let through would leave out exactly the largest motions. Returns the
    pre-flight's warnings, a line per sea that has any."""
    from seabench.bench.config import load_config
    from seabench.bench.loop.motionspec import (PREFLIGHT_RATE_HZ, plan_and_check,
                                                steady_window_problem)

    if not cases:
        return []
    cfg = load_config(config)
    seen: set[str] = set()
    warnings: list[str] = []
    for c in cases:
        if c.sea_state in seen:
            continue
        seen.add(c.sea_state)
        what = f"sea state {c.sea or c.sea_state!r} (case {c.id})"
        try:    # what the bench's own pre-flight of a motion does (its worker runs this)
            planned, report = plan_and_check(c.motion, cfg.platform, cfg.limits,
                                             default_taper_s=cfg.loop.taper_s,
                                             rate_hz=PREFLIGHT_RATE_HZ, want_motion=True,
                                             loop=cfg.loop)
        except ConfigError as err:
            raise ConfigError(f"{what}: {err}; no case was started") from None
        problem = steady_window_problem(planned, cfg.limits)
        if problem:
            raise ConfigError(f"{what}: {problem}; no case was started")
        if not report.accepted:
            raise ConfigError(f"{what}: pre-flight {report.message}; no case was started")
        if report.warnings:
            warnings.append(f"{what}: " + "; ".join(report.warnings))
    return warnings


def apply_factors(cfg: Any, factors: dict[str, Any], streams: dict[str, int]) -> Any:
    """``cfg`` (a ``BenchConfig``) with the case's ``plant.<path>`` factors set in its
    ``[sim]`` table, its ``calibration`` stream as ``[sim] seed`` (the legs' speed errors)
    and its ``sensor_noise`` stream as ``[sim] noise_seed`` (the sensors' noise).
    ``arm.*`` factors are not the bench configuration's: ``run_case`` gives them to the arm
    twin (``arm_factors``)."""
    sim = cfg.sim.model_dump()
    for name, value in factors.items():
        group, _, path = name.partition(".")
        if group != "plant":
            continue
        node = sim
        *head, last = path.split(".")
        for key in head:
            node = node[key]
        node[last] = value
    sim["seed"] = int(streams["calibration"])
    sim["noise_seed"] = int(streams["sensor_noise"])
    return cfg.model_copy(update={"sim": type(cfg.sim).model_validate(sim)})


def _base_row(case: Case, keep: list[str]) -> dict[str, Any]:
    return {"case_id": case.id, "slug": case.slug, "sea": case.sea, "digest": case.digest,
            **{f"factor_{k.replace('.', '_')}": v for k, v in case.factors.items()},
            **{f"seed_{k}": v for k, v in case.streams.items()},
            **{m: None for m in keep},
            "outcome": "error", "error": None, "worker": _worker_address(),
            "wall_s": None, "virtual_s": None}


def run_case(case: dict[str, Any], config: str | None, keep: list[str]) -> dict[str, Any]:
    """Play one case on the virtual-time simulated bench in this process; its summary row.

    Never raises for a case that cannot run: the row's ``outcome`` is then ``error`` and
    ``error`` says why (a fault of the bench during the motion is ``fault``)."""
    from seabench.bench.api import Bench
    from seabench.bench.config import load_config
    from seabench.bench.store.run_record import METRICS_FILE, measure_run

    c = Case.model_validate(case)
    row = _base_row(c, keep)
    t0 = time.perf_counter()
    try:
        cfg = apply_factors(load_config(config), c.factors, c.streams)
        with tempfile.TemporaryDirectory(prefix=f"seabench-case-{c.id}-") as tmp:
            with Bench.simulated(cfg, fast=True, runs_dir=tmp,
                                 controller=c.factors.get("controller"),
                                 arm_overrides=arm_factors(c.factors) or None) as bench:
                bench.enable()
                run = bench.play(spec=c.motion)
                metrics = json.loads((run.path / METRICS_FILE).read_text(encoding="utf-8"))
                row["outcome"] = "completed" if run.completed else (run.state or run.outcome)
                row["virtual_s"] = float(run.manifest.get("sea_state", {}).get("duration_s")
                                         or 0.0) or None
                if run.completed:
                    measured = measure_run(run.path, run.manifest["sea_state"], metrics)
                    row.update({m: measured.get(m) for m in keep})
                    row.update(response_stats(run, metrics))
                else:
                    row["error"] = f"bench {run.state}: {metrics.get('fault') or run.outcome}"
    except Exception as err:   # the row says what went wrong; the sweep goes on
        row["outcome"], row["error"] = "error", f"{type(err).__name__}: {err}"
    row["wall_s"] = time.perf_counter() - t0
    return {k: (None if isinstance(v, float) and v != v else v) for k, v in row.items()}


class PartWriter:
    """Rows into Parquet parts ``parts/part-NNNNN.parquet``, numbered on from the parts that
    exist (a resumed sweep adds parts); each part is written to a temporary name first."""

    def __init__(self, out_dir: Path, part_rows: int = PART_ROWS):
        self.dir = out_dir / "parts"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.part_rows = part_rows
        self.rows: list[dict[str, Any]] = []
        done = [int(p.stem.split("-")[1]) for p in self.dir.glob("part-*.parquet")
                if p.stem.split("-")[1].isdigit()]
        self.next = max(done, default=0) + 1

    def add(self, row: dict[str, Any]) -> None:
        self.rows.append(row)
        if len(self.rows) >= self.part_rows:
            self.flush()

    def flush(self) -> None:
        if not self.rows:
            return
        import pyarrow as pa
        import pyarrow.parquet as pq
        path = self.dir / f"part-{self.next:05d}.parquet"
        tmp = path.with_suffix(".parquet.tmp")
        pq.write_table(pa.Table.from_pylist(self.rows), tmp)
        os.replace(tmp, path)
        self.next += 1
        self.rows = []


@dataclass
class SweepResult:
    out_dir: Path
    cases: int                      # in the sweep
    ran: list[dict[str, Any]] = field(default_factory=list)   # the rows of this invocation
    skipped: int = 0                # finished before: not run again
    dashboard: str | None = None
    workers: list[str] = field(default_factory=list)
    #: pre-flight's warnings before the start, a line per sea state (``check_seas``)
    warnings: list[str] = field(default_factory=list)

    @property
    def failures(self) -> int:
        return sum(r["outcome"] != "completed" for r in self.ran)


def _client(scheduler: str | None, workers: int | None):
    from distributed import Client, LocalCluster
    if scheduler:
        return Client(scheduler, timeout="10s"), None
    n = workers or os.cpu_count() or 1
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                           dashboard_address="127.0.0.1:0", silence_logs=40)
    return Client(cluster), cluster


def run_sweep(spec: SweepSpec, out_dir: Path, *, scheduler: str | None = None,
              workers: int | None = None, limit: int | None = None, config: str | None = None,
              on_start: Callable[[int, str | None, list[str]], None] | None = None,
              on_row: Callable[[dict[str, Any]], None] | None = None) -> SweepResult:
    """Expand ``spec``, write its manifest into ``out_dir`` (first), and run the cases not
    finished there (at most ``limit`` of the sweep's first cases) on Dask. ``on_start(n,
    dashboard, warnings)`` is called once the cluster is up (``warnings``: pre-flight's, see
    ``check_seas``), ``on_row(row)`` for every row as it completes (progress). A case that
    cannot run (``check_arm_factors``, ``check_seas``) refuses the sweep before any worker
    starts: ConfigError."""
    import importlib.util
    if importlib.util.find_spec("distributed") is None:
        raise ConfigError("bench sweep needs Dask distributed: pip install 'seabench[sweep]'")
    out_dir = Path(out_dir)
    cases = expand(spec)
    write_manifest(cases, out_dir, spec)
    chosen = first(cases, limit) if limit else cases
    todo = pending(out_dir, chosen)
    keep = list(spec.measurements.keep)
    result = SweepResult(out_dir, len(cases), skipped=len(chosen) - len(todo))
    check_arm_factors(todo)   # refuse what cannot run before any worker starts
    result.warnings = check_seas(todo, config)
    if not todo:
        return result
    from distributed import as_completed
    client, cluster = _client(scheduler, workers)
    try:
        result.dashboard = client.dashboard_link
        result.workers = sorted(client.scheduler_info()["workers"])
        if on_start:
            on_start(len(todo), result.dashboard, result.warnings)
        by_key = {f"case-{c.id}": c for c in todo}
        futures = [client.submit(run_case, c.model_dump(), config, keep, key=key, pure=False)
                   for key, c in by_key.items()]
        parts = PartWriter(out_dir)
        try:
            for fut in as_completed(futures):
                case = by_key[fut.key]
                try:
                    row = fut.result()
                except Exception as err:   # the worker died (KilledWorker) or was lost
                    row = _base_row(case, keep)
                    row.update(error=f"{type(err).__name__}: {err}", worker="")
                mark_done(out_dir, case, row)
                parts.add(row)
                result.ran.append(row)
                if on_row:
                    on_row(row)
                fut.release()
        finally:
            parts.flush()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return result
