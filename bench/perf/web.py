"""``bench perf web``: does the dashboard disturb the control loop?

    bench perf web [--duration 60] [--clients 10] [--poll-s 1.0] [--config FILE]

Starts ``bench serve --sim`` (the bench service and uvicorn in one process, as on the bench
PC) on a free port, then plays a moderate sea state twice for ``--duration`` seconds: first
with no client (the baseline), then with ``--clients`` WebSocket telemetry clients, each also
polling ``/api/status`` every ``--poll-s`` like a browser. Prints the control loop's period
p50/p99, p99 period error and overruns of both runs side by side, the host's own sleep
lateness over each run (a sibling process, ``loopstats.HostProbe``), and the telemetry rate
the clients received. The dashboard runs as a subprocess because ``bench`` sits below ``web``
in the layer contract; its clients here are plain ``websockets`` and ``urllib``.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import re
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path
from typing import Any

from seabench.bench.loop.loopstats import LOOP_TARGET_P99_ERROR_MS, HostProbe, host_floor_note

TOKEN = "perf-web-token"


class Dashboard:
    """``bench serve --sim`` as a subprocess, holding the control lease; ``url`` once it has
    printed it. The token goes in a 0600 file, never on the command line."""

    def __init__(self, config: str | None, runs_dir: str, clients: int = 0):
        token_file = Path(runs_dir) / "perf-web.token"
        token_file.parent.mkdir(parents=True, exist_ok=True)
        token_file.write_text(TOKEN + "\n", encoding="utf-8")
        token_file.chmod(0o600)
        cmd = [sys.executable, "-m", "seabench.bench.cli.main", "serve", "--sim", "--port", "0",
               "--token-file", str(token_file), "--runs-dir", runs_dir,
               # every client of the benchmark served: the dashboard's own cap (32) would
               # close the ones past it, and a tab beside the benchmark would skew it anyway
               "--max-telemetry-clients", str(max(1, clients))] + (
                   ["--config", config] if config else [])
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True)
        self.url = ""
        self.lease_id = ""
        for line in self.proc.stdout:  # type: ignore[union-attr]
            if m := re.search(r"(http://127\.0\.0\.1:\d+/)", line):
                self.url = m.group(1)
            if line.startswith("operators:"):
                break
        if not self.url:
            raise RuntimeError("bench serve did not start")
        self.lease_id = self.request("POST", "/api/control/acquire")["lease_id"]

    def request(self, method: str, path: str, body: dict | None = None) -> dict[str, Any]:
        data = None if body is None else json.dumps(body).encode()
        headers = {"Authorization": f"Bearer {TOKEN}", "Content-Type": "application/json"}
        if self.lease_id:
            headers["X-Lease"] = self.lease_id
        req = urllib.request.Request(self.url + path.lstrip("/"), data=data, method=method,
                                     headers=headers)
        with urllib.request.urlopen(req, timeout=30) as res:
            return json.loads(res.read())

    def wait_state(self, states: set[str], timeout_s: float = 60.0) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while True:
            s = self.request("GET", "/api/status")
            if s["state"] in states:
                return s
            if s["state"] == "fault" or time.monotonic() > deadline:
                raise RuntimeError(f"bench {s['state']} ({s['fault']}), wanted {states}")
            time.sleep(0.2)

    def close(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


async def _client(url: str, dash: Dashboard, stop: asyncio.Event, poll_s: float) -> int:
    import websockets  # a project dependency (uvicorn's WebSocket protocol)
    frames = 0
    ws_url = url.replace("http://", "ws://") + "ws/telemetry"
    async with websockets.connect(ws_url, max_queue=4) as ws:
        async def poll() -> None:
            while not stop.is_set():
                await asyncio.to_thread(dash.request, "GET", "/api/status")
                await asyncio.sleep(poll_s)
        poller = asyncio.create_task(poll())
        while not stop.is_set():
            try:
                await asyncio.wait_for(ws.recv(), timeout=0.5)
                frames += 1
            except asyncio.TimeoutError:
                continue
        poller.cancel()
    return frames


def _play(dash: Dashboard, duration_s: float, clients: int, poll_s: float) -> dict[str, Any]:
    """One moderate run of ``duration_s`` with ``clients`` attached; the loop statistics."""
    dash.wait_state({"parked"})
    spec = {"preset": "moderate", "duration_s": duration_s + 30.0, "taper_s": 2.0}

    async def run() -> list[int]:
        stop = asyncio.Event()
        tasks = [asyncio.create_task(_client(dash.url, dash, stop, poll_s)) for _ in range(clients)]
        await asyncio.sleep(1.0 if clients else 0.0)  # connected before the motion starts
        await asyncio.to_thread(dash.request, "POST", "/api/start", spec)
        t_end = time.monotonic() + duration_s
        while (left := t_end - time.monotonic()) > 0:  # an operator at the page: renewals
            await asyncio.sleep(min(10.0, left))
            await asyncio.to_thread(dash.request, "POST", "/api/control/renew")
        stats = await asyncio.to_thread(dash.request, "GET", "/api/status")
        stop.set()
        counts = await asyncio.gather(*tasks)
        run.stats = stats  # type: ignore[attr-defined]
        return counts

    with HostProbe() as probe:
        counts = asyncio.run(run())
    status = run.stats  # type: ignore[attr-defined]
    dash.request("POST", "/api/stop")
    dash.wait_state({"parked"})
    loop = status["loop"]
    host = probe.result or {}
    return {**loop, "state": status["state"], "frames_per_s": [c / duration_s for c in counts],
            "host_late_p99_ms": host.get("late_p99_ms"), "host_late_max_ms": host.get("late_max_ms")}


def _table(base: dict, busy: dict, clients: int) -> str:
    rows = [("period p50 ms", "period_p50_ms", 2), ("period p99 ms", "period_p99_ms", 2),
            ("period error p99 ms", "period_error_p99_ms", 3), ("overruns", "overruns", 0),
            ("cycles", "cycles", 0), ("compute p99 ms", "compute_p99_ms", 3),
            ("host sleep late p99 ms", "host_late_p99_ms", 2),
            ("host sleep late max ms", "host_late_max_ms", 1)]
    lines = [f"{'':22} {'no clients':>12} {f'{clients} clients':>12}"]
    for label, key, digits in rows:
        a, b = base.get(key), busy.get(key)
        fa = "—" if a is None else f"{a:.{digits}f}"
        fb = "—" if b is None else f"{b:.{digits}f}"
        lines.append(f"{label:22} {fa:>12} {fb:>12}")
    fps = busy["frames_per_s"]
    if fps:
        lines.append(f"{'telemetry Hz/client':22} {'':>12} {min(fps):>6.1f}–{max(fps):.1f}")
    return "\n".join(lines)


def main_perf_web(argv: list[str]) -> int:
    """Run ``bench perf web``; exit status 0 if the p99 period error target holds, else 1."""
    p = argparse.ArgumentParser(prog="bench perf web", description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, default=60.0, help="seconds per run (60)")
    p.add_argument("--clients", type=int, default=10, help="WebSocket clients (10)")
    p.add_argument("--poll-s", type=float, default=1.0, help="status poll period per client")
    p.add_argument("--config", help="bench TOML (default: config/bench.sim.toml)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    if args.clients < 0:
        p.error(f"--clients: wants 0 or more (got {args.clients})")
    if not args.duration > 0:
        p.error(f"--duration: wants more than 0 s (got {args.duration:g})")
    with tempfile.TemporaryDirectory(prefix="perf-web-runs-") as runs:
        dash = Dashboard(args.config, runs, clients=args.clients)
        try:
            dash.request("POST", "/api/enable")
            base = _play(dash, args.duration, 0, args.poll_s)
            busy = _play(dash, args.duration, args.clients, args.poll_s)
        finally:
            dash.close()
    ok = (busy.get("period_error_p99_ms") or 1e9) <= LOOP_TARGET_P99_ERROR_MS
    if args.json:
        print(json.dumps({"no_clients": base, "clients": busy, "n_clients": args.clients,
                          "target_met": ok, "load_avg": os.getloadavg()}))
    else:
        print(f"bench perf web: moderate sea state, {args.duration:g} s per run, loop "
              f"{base['rate_hz']:g} Hz, simulated bench with wire timing "
              f"(load average {os.getloadavg()[0]:.2f}, {os.cpu_count()} CPUs)")
        print(_table(base, busy, args.clients))
        print(f"target p99 period error <= {LOOP_TARGET_P99_ERROR_MS} ms with {args.clients} "
              f"clients: {'met' if ok else 'NOT met'}")
        if note := host_floor_note(busy.get("host_late_p99_ms"), LOOP_TARGET_P99_ERROR_MS):
            print(note)
    return 0 if ok else 1
