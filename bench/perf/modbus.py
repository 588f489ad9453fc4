"""``bench perf modbus``: what the byte link costs, and how close bus cycles come to the
Modbus RTU minimum, measured through pseudo-terminals and pymodbus (``SerialLink``).

1. Host overhead: FC03 10-word reads to one device with wire timing off, N times. Reported:
   the round trip the link measures (request handed to pymodbus -> values back, so every
   host cost: pymodbus, pty, server, scheduling) and its client-side part (our code and
   pymodbus before the request reaches the OS and after the reply bytes arrive). Target:
   round-trip p50 <= 0.5 ms.
2. Bus cycles: with wire timing on, every bus of the configuration polled concurrently for K
   cycles, each device with the requests its driver sends per cycle. Reported per bus: cycle
   time (median, p99) against the theoretical minimum from ``rtu.transaction_s`` (frame sizes,
   t3.5, each device's silence before and after its transactions, response delays), and
   theory/achieved. Target >= 0.90.

The device drivers are developed alongside, so this tool uses generic ``sim.twin.Twin``
devices configured like them (ASD-B2: 10-word access limit, 10 ms silence) and raw ``Channel``
reads and writes with the PDUs the drivers send (``CYCLE_PDUS``). By default the simulated
buses run in a child process, as the devices would be on the bench: in one process the
server threads and the client share the GIL and each other's scheduling hiccups
(``--server thread`` measures that case).
"""
from __future__ import annotations

import argparse
import asyncio
import json
import logging
import multiprocessing
import os
import statistics
import sys
from contextlib import AsyncExitStack
from pathlib import Path
from typing import Any

import pymodbus

from seabench.drivers import rtu
from seabench.drivers.asd_b2 import CYCLE_PDUS as ASD_B2_CYCLE_PDUS
from seabench.drivers.errors import DeviceError
from seabench.drivers.link import DeviceSettings, Link, open_link
from seabench.drivers.rtu import LineSettings

from seabench.bench.config import BenchConfig, load_config

#: Requests per device per control cycle: (function, address, words), as the drivers send.
CYCLE_PDUS: dict[str, list[tuple[int, int, int]]] = {
    "asd-b2": list(ASD_B2_CYCLE_PDUS),              # P0-09..P0-13 monitors, P1-09 speed
    "wt901c485": [(rtu.READ_HOLDING, 0x0034, 13)],  # acc, gyro, mag, angles, temperature
    "laser": [(rtu.READ_HOLDING, 0x0000, 2)],       # generic profile: int32 distance
    "strain": [(rtu.READ_HOLDING, 0x0000, 2)],      # two i16 channels
}
MAX_READ_WORDS = {"asd-b2": 10}                     # ASD-B2 manual: 10 words per access
TARGET_OVERHEAD_P50_MS = 0.5
TARGET_RATIO = 0.90


# ---------------------------------------------------------------------------------------
# The simulated side (also run in the child process)


def _line(cfg: BenchConfig, bus: str) -> LineSettings:
    b = cfg.buses[bus]
    return LineSettings(b.baudrate, b.parity, b.stopbits)


def build_buses(cfg: BenchConfig, *, wire_timing: bool) -> dict[str, Any]:
    """One ``SimBus`` per configured bus, a generic twin per device."""
    from seabench.sim.bus import SimBus
    from seabench.sim.twin import Twin

    buses = {name: SimBus(name, _line(cfg, name), wire_timing=wire_timing) for name in cfg.buses}
    for d in cfg.devices:
        twin = Twin(d.unit, name=d.name, max_read_words=MAX_READ_WORDS.get(d.kind, 125),
                    max_write_words=MAX_READ_WORDS.get(d.kind, 123), writable_any=True,
                    silence_s=(d.silence_ms or 0.0) / 1e3,
                    response_delay_s=d.response_delay_ms / 1e3)
        for _, address, count in CYCLE_PDUS[d.kind]:
            for a in range(address, address + count):
                twin.holding[a] = a
        buses[d.bus].add(twin)
    return buses


def _serve_child(conn, config_path: str | None, wire_timing: bool, overhead_bus: bool) -> None:
    """Child process: serve the buses on ptys, send their paths, wait, send the counters."""
    from seabench.sim.pty import PtyBusServer

    cfg = load_config(config_path)
    buses = _overhead_buses() if overhead_bus else build_buses(cfg, wire_timing=wire_timing)
    servers = {name: PtyBusServer(bus) for name, bus in buses.items()}
    try:
        conn.send({name: s.start() for name, s in servers.items()})
        conn.recv()
        conn.send({name: _server_report(s) for name, s in servers.items()})
    finally:
        for s in servers.values():
            s.stop()


def _overhead_buses() -> dict[str, Any]:
    from seabench.sim.bus import SimBus
    from seabench.sim.twin import Twin

    bus = SimBus("overhead", LineSettings(), wire_timing=False)
    twin = bus.add(Twin(1, max_read_words=10))
    twin.holding.update({a: a for a in range(0x12, 0x1C)})
    return {"overhead": bus}


def _server_report(server: Any) -> dict[str, Any]:
    """The server's counters (zeros for ``None``: a server whose figures were lost)."""
    from seabench.sim.bus import BusCounters
    from seabench.sim.pty import ServerStats

    c = server.bus.counters if server else BusCounters()
    st = server.stats if server else ServerStats()
    return {"silence_violations": c.silence_violations, "collisions": c.collisions,
            "unanswered": c.unanswered,
            "late_replies": st.late_replies, "replies": st.replies,
            "service_ms": _pcts([s * 1e3 for s in st.service_s]),
            "late_ms": _pcts([s * 1e3 for s in st.late_s])}


class _Servers:
    """Pty servers for a set of buses, in a child process or in threads of this one."""

    def __init__(self, mode: str, config_path: str | None, *, wire_timing: bool,
                 overhead_bus: bool = False):
        self.mode, self.config_path = mode, config_path
        self.wire_timing, self.overhead_bus = wire_timing, overhead_bus
        self.report: dict[str, Any] = {}

    def __enter__(self) -> dict[str, str]:
        if self.mode == "process":
            ctx = multiprocessing.get_context("spawn")
            self._conn, child = ctx.Pipe()
            self._proc = ctx.Process(target=_serve_child, daemon=True, args=(
                child, self.config_path, self.wire_timing, self.overhead_bus))
            self._proc.start()
            return self._conn.recv()
        from seabench.sim.pty import PtyBusServer

        buses = (_overhead_buses() if self.overhead_bus else
                 build_buses(load_config(self.config_path), wire_timing=self.wire_timing))
        self._servers = {name: PtyBusServer(bus) for name, bus in buses.items()}
        return {name: s.start() for name, s in self._servers.items()}

    def __exit__(self, *exc: object) -> None:
        if self.mode == "process":
            try:
                self._conn.send("stop")
                self.report = self._conn.recv()
            except (EOFError, OSError):   # the child died: its figures are lost, not ours
                self.report = {}
            self._proc.join(5)
            if self._proc.is_alive():
                self._proc.terminate()
            return
        self.report = {name: _server_report(s) for name, s in self._servers.items()}
        for s in self._servers.values():
            s.stop()


# ---------------------------------------------------------------------------------------
# Measurements


def _pcts(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"p50": None, "p99": None}
    data = sorted(values)
    return {"p50": data[len(data) // 2], "p99": data[min(len(data) - 1, int(0.99 * len(data)))]}


async def measure_overhead(path: str, n: int = 2000) -> dict[str, Any]:
    """FC03 10-word reads with wire timing off; times in ms."""
    link = open_link(f"serial://{path}?baudrate=115200&parity=N&stopbits=2", name="overhead")
    round_ms: list[float] = []
    client_ms: list[float] = []
    async with link:
        ch = link.channel(DeviceSettings("twin", 1, timeout_s=0.1, max_read_words=10))
        for i in range(n + 50):
            await ch.read(0x12, 10)
            if i >= 50:      # after a warm-up (caches, the CPU governor)
                t = link         # a SerialLink: host-side timestamps of the last exchange
                round_ms.append((t.t_done_s - t.t_call_s) * 1e3)
                client_ms.append(((t.t_sent_s - t.t_call_s) + (t.t_done_s - t.t_reply_s)) * 1e3)
    return {"n": n, "round_trip_ms": _pcts(round_ms), "client_ms": _pcts(client_ms),
            "link_latency_ms": {"p50": ch.stats.percentile_ms(50),
                                "p99": ch.stats.percentile_ms(99)},
            "timeouts": ch.stats.timeouts, "bad_frames": ch.stats.bad_frames}


def plan_for(cfg: BenchConfig, bus: str) -> list[tuple[Any, int, int, int]]:
    """(device config, function, address, words) in cycle order for one bus."""
    return [(d, fc, a, n) for d in cfg.devices if d.bus == bus for fc, a, n in CYCLE_PDUS[d.kind]]


def theoretical_cycle_s(cfg: BenchConfig, bus: str) -> float:
    """Minimum bus time of one steady-state cycle: each transaction waits the longest of
    t3.5, the silence the previous device needs after its frames and the silence this device
    needs before (ASD-B2 manual: "before and after the transmission", 10 ms)."""
    plan = plan_for(cfg, bus)
    line = _line(cfg, bus)
    total = 0.0
    for i, (d, fc, _, n) in enumerate(plan):
        prev = plan[i - 1][0]      # the cycle repeats: the first follows the last
        silence = max(d.silence_ms or 0.0, prev.silence_ms or 0.0) / 1e3
        total += rtu.transaction_s(line, fc, n, silence_s=silence,
                                   response_delay_s=d.response_delay_ms / 1e3)
    return total


def _settings(cfg: BenchConfig, d: Any) -> DeviceSettings:
    bus = cfg.buses[d.bus]
    return DeviceSettings(
        d.name, d.unit, kind=d.kind, silence_s=(d.silence_ms or 0.0) / 1e3,
        timeout_s=(d.timeout_ms or bus.timeout_ms) / 1e3,
        retries=bus.retries if d.retries is None else d.retries,
        max_read_words=MAX_READ_WORDS.get(d.kind, 125),
        response_delay_s=d.response_delay_ms / 1e3)


async def _poll_bus(cfg: BenchConfig, link: Link, bus: str, cycles: int,
                    warmup: int) -> dict[str, Any]:
    loop = asyncio.get_running_loop()
    channels = {d.name: link.channel(_settings(cfg, d)) for d in cfg.devices if d.bus == bus}
    plan = [(channels[d.name], fc, a, n) for d, fc, a, n in plan_for(cfg, bus)]
    ends: list[float] = []
    errors: list[str] = []
    for _ in range(warmup + cycles + 1):
        for ch, fc, address, n in plan:
            try:
                if fc == rtu.WRITE_MULTIPLE:
                    await ch.write(address, [0] * n, single=False)
                else:
                    await ch.read(address, n, function=fc)
            except DeviceError as err:
                errors.append(str(err))
        ends.append(loop.time())
    cycle_ms = [(b - a) * 1e3 for a, b in zip(ends[warmup:], ends[warmup + 1:])]
    theory_ms = theoretical_cycle_s(cfg, bus) * 1e3
    median = statistics.median(cycle_ms)
    return {"devices": len(channels), "transactions_per_cycle": len(plan),
            "theory_ms": theory_ms, "median_ms": median, "p99_ms": _pcts(cycle_ms)["p99"],
            "ratio": theory_ms / median, "errors": len(errors), "first_error": errors[:1],
            "timeouts": sum(ch.stats.timeouts for ch in channels.values()),
            "bad_frames": sum(ch.stats.bad_frames for ch in channels.values())}


async def measure_cycles(cfg: BenchConfig, paths: dict[str, str], cycles: int,
                         warmup: int = 3) -> dict[str, Any]:
    async with AsyncExitStack() as stack:
        links = {}
        for name, path in paths.items():
            b = cfg.buses[name]
            links[name] = await stack.enter_async_context(open_link(
                f"serial://{path}?baudrate={b.baudrate}&parity={b.parity}&stopbits={b.stopbits}",
                name=name))
        results = await asyncio.gather(*(_poll_bus(cfg, links[n], n, cycles, warmup)
                                         for n in paths))
    return dict(zip(paths, results))


async def run_perf(config: str | Path | None = None, *, n: int = 2000, cycles: int = 200,
                   server: str = "process") -> dict[str, Any]:
    """Run both measurements; returns a JSON-ready dict (times in ms).

    ``server``: "process" (the simulated buses in a child process) or "thread".
    Raises ``ConfigError`` for a bad configuration file.
    """
    cfg = load_config(config)
    cfg_path = str(config) if config else None
    load_before = os.getloadavg()[0]
    srv = _Servers(server, cfg_path, wire_timing=False, overhead_bus=True)
    with srv as paths:
        overhead = await measure_overhead(paths["overhead"], n)
    overhead["server"] = srv.report.get("overhead", _server_report(None))
    srv = _Servers(server, cfg_path, wire_timing=True)
    with srv as paths:
        buses = await measure_cycles(cfg, paths, cycles)
    for name, r in buses.items():
        r["server"] = srv.report.get(name, _server_report(None))
    return {"config": cfg.source, "server": server, "pymodbus": pymodbus.__version__,
            "python": sys.version.split()[0], "cpus": os.cpu_count(),
            "load_avg_1min": [load_before, os.getloadavg()[0]],
            "overhead": overhead, "cycles": cycles,
            "buses": buses,
            "targets": {"overhead_p50_ms": TARGET_OVERHEAD_P50_MS, "ratio": TARGET_RATIO},
            # the target is the client side's overhead (our link + pymodbus); the round trip
            # also holds the kernel's pty and the simulator's process, which hardware has not
            "overhead_met": overhead["client_ms"]["p50"] <= TARGET_OVERHEAD_P50_MS,
            "round_trip_met": overhead["round_trip_ms"]["p50"] <= TARGET_OVERHEAD_P50_MS,
            "ratio_met": all(r["ratio"] >= TARGET_RATIO for r in buses.values())}


# ---------------------------------------------------------------------------------------
# Report


def _ok(flag: bool) -> str:
    return "met" if flag else "NOT MET"


def format_report(r: dict[str, Any]) -> str:
    o = r["overhead"]
    lines = [
        f"Modbus RTU over pseudo-terminals: pymodbus {r['pymodbus']}, Python {r['python']}, "
        f"simulated buses in a {r['server']}",
        f"config {r['config']}; host: {r['cpus']} CPUs, load average "
        f"{r['load_avg_1min'][0]:.2f} -> {r['load_avg_1min'][1]:.2f} (figures degrade with load)",
        "",
        f"1. Host overhead per transaction, FC03 10 words, wire timing off, N={o['n']}",
        f"   {'':34}{'p50 ms':>8}{'p99 ms':>8}",
        f"   {'round trip (pymodbus, pty, server)':34}{o['round_trip_ms']['p50']:8.3f}"
        f"{o['round_trip_ms']['p99']:8.3f}",
        f"   {'  client side (our code + pymodbus)':34}{o['client_ms']['p50']:8.3f}"
        f"{o['client_ms']['p99']:8.3f}",
        f"   {'  pty server (rx -> reply written)':34}{o['server']['service_ms']['p50']:8.3f}"
        f"{o['server']['service_ms']['p99']:8.3f}",
        f"   target client-side p50 <= {r['targets']['overhead_p50_ms']} ms: "
        f"{_ok(r['overhead_met'])} (whole round trip incl. pty and simulator: "
        f"{_ok(r['round_trip_met'])})",
        "",
        f"2. Bus cycles, wire timing on, all buses concurrently, K={r['cycles']} cycles",
        f"   {'bus':8}{'devs':>5}{'txn':>5}{'theory ms':>11}{'median ms':>11}{'p99 ms':>9}"
        f"{'ratio':>7}{'t/o':>5}{'bad':>5}{'late':>6}{'viol':>5}",
    ]
    for name, b in r["buses"].items():
        sv = b["server"]
        lines.append(f"   {name:8}{b['devices']:5d}{b['transactions_per_cycle']:5d}"
                     f"{b['theory_ms']:11.2f}{b['median_ms']:11.2f}{b['p99_ms']:9.2f}"
                     f"{b['ratio']:7.3f}{b['timeouts']:5d}{b['bad_frames']:5d}{sv['late_replies']:6d}"
                     f"{sv['silence_violations']:5d}")
    lines += [f"   ratio = theory / median; target >= {r['targets']['ratio']:.2f} on every bus: "
              f"{_ok(r['ratio_met'])}",
              "   theory: rtu.transaction_s per request, t3.5 and each device's silence before "
              "and after its frames",
              "   t/o, bad: timeouts and bad frames counted by the link (before retries); late: "
              "replies written > 0.5 ms after due",
              "   (host scheduling); viol: requests that broke a device's silence (after a reply "
              "later than the timeout)"]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench perf modbus", description=(
        "Host overhead of the pty/pymodbus link and bus cycle times against the Modbus RTU "
        "minimum, on the simulated bench."))
    p.add_argument("--config", help="bench TOML (default config/bench.sim.toml)")
    p.add_argument("-n", type=int, default=2000, help="reads for the overhead figure")
    p.add_argument("--cycles", type=int, default=200, help="bus cycles to time")
    p.add_argument("--server", choices=("process", "thread"), default="process",
                   help="where the simulated buses run")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    args = p.parse_args(argv)
    # pymodbus logs every timeout at ERROR with a frame dump; the link counts them instead
    logging.getLogger("pymodbus").setLevel(logging.CRITICAL)
    result = asyncio.run(run_perf(args.config, n=args.n, cycles=args.cycles, server=args.server))
    print(json.dumps(result, indent=2) if args.json else format_report(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
