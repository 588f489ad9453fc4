"""``bench sweep``: Monte-Carlo sweeps of simulated cases on Dask, and their extreme values.

    bench sweep FILE [--scheduler tcp://HOST:PORT | --workers N] [--limit N] [--out DIR] [--json]
    bench sweep report OUT [--json] [--confidence 0.9]

FILE is a sweep file (``campaigns/sweeps/example.toml`` explains every field). The cases are
written to ``OUT/manifest.json`` first; a rerun into the same OUT skips the finished cases and
runs the failed ones again. Default OUT: ``sweeps/<sweep name>``. Before any worker starts,
the first case of each sea state is pre-flighted (``runner.check_seas``): a sea it rejects
stops the sweep (exit 2), its warnings are printed. Without ``--scheduler`` the
cases run on a local Dask cluster of ``--workers`` processes (default: the CPUs). An external
cluster:

    dask scheduler --host 127.0.0.1 --port 8786
    dask worker tcp://127.0.0.1:8786 --nthreads 1 --nworkers 2

(started where ``import seabench`` works, e.g. with the project's virtual environment active).

``report`` fits Gumbel and GEV distributions to the per-case maxima of each kept measurement,
per sea state and controller (at least 10 completed cases each), with bootstrap intervals,
and writes an exceedance plot per measurement into ``OUT/report``.

Exit status: 0 all cases completed, 1 some case failed (its row says why), 2 bad arguments or
a bad sweep file.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any


def main_sweep(argv: list[str]) -> int:
    if argv and argv[0] == "report":
        return _main_report(argv[1:])
    p = argparse.ArgumentParser(prog="bench sweep", description=__doc__.split("\n\n")[0])
    p.add_argument("file", help="the sweep file (TOML)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--scheduler", help="an existing Dask scheduler, tcp://HOST:PORT")
    where.add_argument("--workers", type=int, help="local cluster size (default: the CPUs)")
    p.add_argument("--limit", type=int, help="run at most the first N cases of the sweep")
    p.add_argument("--out", help="output folder (default: sweeps/<name>)")
    p.add_argument("--config", help="bench configuration (default: the simulated bench's)")
    p.add_argument("--json", action="store_true", help="print the rows of this run as JSON")
    args = p.parse_args(argv)
    if args.workers is not None and args.workers < 1:
        p.error(f"--workers must be at least 1 (got {args.workers})")
    if args.limit is not None and args.limit < 0:
        p.error(f"--limit must be >= 0 (got {args.limit})")

    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    from seabench.bench.sweep.runner import run_sweep
    from seabench.bench.sweep.spec import load_sweep

    import logging
    logging.getLogger("distributed").setLevel(logging.WARNING)   # the cluster's chatter
    spec = load_sweep(args.file)
    out = Path(args.out or Path("sweeps") / spec.name)
    err = sys.stderr
    progress = Progress(TextColumn("{task.description}"), BarColumn(),
                        TextColumn("{task.completed}/{task.total} cases, {task.fields[failed]} "
                                   "failed"), TimeRemainingColumn(), transient=args.json,
                        console=None if not args.json else None)
    task: list[Any] = []

    def started(n: int, dashboard: str | None, warnings: list[str]) -> None:
        for line in warnings:
            print(f"sweep {spec.name}: pre-flight warning: {line}", file=err)
        print(f"sweep {spec.name}: {n} cases to run into {out}; Dask dashboard: {dashboard}",
              file=err)
        progress.start()
        task.append(progress.add_task(spec.name, total=n, failed=0))

    failed = 0

    def row(r: dict[str, Any]) -> None:
        nonlocal failed
        failed += r["outcome"] != "completed"
        progress.update(task[0], advance=1, failed=failed)

    try:
        result = run_sweep(spec, out, scheduler=args.scheduler, workers=args.workers,
                           limit=args.limit, config=args.config, on_start=started, on_row=row)
    finally:
        progress.stop()
    if args.json:
        print(json.dumps({"sweep": spec.name, "out": str(out), "cases": result.cases,
                          "skipped": result.skipped, "failures": result.failures,
                          "dashboard": result.dashboard, "workers": result.workers,
                          "warnings": result.warnings,
                          "rows": result.ran}, indent=2))
    else:
        print(f"{len(result.ran)} cases run, {result.failures} failed, {result.skipped} "
              f"finished before; {result.cases} in the sweep; rows in {out / 'rows'}, "
              f"Parquet parts in {out / 'parts'}")
        for r in result.ran:
            if r["outcome"] != "completed":
                print(f"  {r['case_id']}: {r['outcome']}: {r['error']}")
    return 1 if result.failures else 0


def _main_report(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="bench sweep report",
                                description="extreme-value fits of a sweep's per-case maxima")
    p.add_argument("out", help="the sweep's output folder")
    p.add_argument("--json", action="store_true")
    p.add_argument("--confidence", type=float, default=0.90)
    args = p.parse_args(argv)
    if not 0.5 <= args.confidence < 1.0:
        p.error(f"--confidence must be in [0.5, 1) (got {args.confidence})")
    from seabench.bench.sweep.report import sweep_report
    report = sweep_report(Path(args.out), confidence=args.confidence)
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    for g in report["groups"]:
        what = g.get("name") or g["sea_state"]
        print(f"{what} / {g['controller']}: {g['cases']} completed cases"
              + (f" (sea state {g['sea_state']})" if what != g["sea_state"] else ""))
        for name, m in g["measurements"].items():
            if "error" in m:
                print(f"  {name}: {m['error']}")
                continue
            gu, ge = m["gumbel"], m["gev"]
            lo, hi = gu["intervals"]["mpm"]
            print(f"  {name}: Gumbel MPM {gu['mpm']:.4g} [{lo:.4g}, {hi:.4g}], GEV MPM "
                  f"{ge['mpm']:.4g} (xi {ge['xi']:+.3f}); plot {m.get('plot')}")
            if m.get("prototype"):
                pg = m["prototype"]["gumbel"]
                plo, phi = pg["intervals"]["mpm"]
                print(f"    prototype ({m['prototype']['quantity']} x "
                      f"{m['prototype']['ratio']:.4g}): Gumbel MPM {pg['mpm']:.4g} "
                      f"[{plo:.4g}, {phi:.4g}], GEV MPM {m['prototype']['gev']['mpm']:.4g}")
        for name, r in g.get("responses", {}).items():
            if "error" in r:
                print(f"  {name}: {r['error']}")
                continue
            sp = r["spectral"]
            print(f"  {name}: Gumbel MPM {r['mpm_gumbel']:.4g}, GEV MPM {r['mpm_gev']:.4g}; "
                  f"spectral sigma*sqrt(2 ln N) {sp['mpm']:.4g} (sigma {sp['sigma']:.4g}, "
                  f"N {sp['n_peaks']:.1f}), expected max {sp['expected_max']:.4g}; "
                  f"Gumbel/spectral {r['ratio_mpm_gumbel_to_spectral']:.3f}")
    return 0
