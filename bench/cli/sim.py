"""``bench sim``: the simulated bench on pseudo-terminals, and the arm twin's modes.

    bench sim serve [--config FILE] [--factory] [--no-wire-timing] [--link-dir DIR]
                    [--until-stdin-closes]
        prints ``bus NAME PATH`` per configured bus, then serves until interrupted (or, with
        ``--until-stdin-closes``, until its standard input closes: a parent that dies in any
        way takes its simulated devices with it); any Modbus RTU master can open PATH
        (e.g. serial://PATH?baudrate=115200&stopbits=2). The twins live for as long as it runs,
        across any number of bench sessions. With ``--link-dir`` it also serves the fault
        control socket DIR/control.sock (mode 0600) for ``bench sim fault``, and writes
        DIR/bench.toml, printed as ``config PATH`` after the bus and control lines: the
        served configuration with each bus's port the link DIR/NAME
        (serial://DIR/NAME?baudrate=..&parity=..&stopbits=..) and ``simulated = false``, so
        a bench runs against the twins as against hardware:
        ``bench play moderate --config DIR/bench.toml``.
    bench sim fault --link-dir DIR DEVICE ACTION [VALUE] [--for S]
        rehearse a fault against a running ``bench sim serve --link-dir DIR``. DEVICE is a
        configured device (leg1, load, attitude, ...), a bus for ``unplug``, or ``all`` for
        ``clear``. Prints the resulting status as JSON. Actions:
          silent [--for S]     the device stops answering (for S seconds, or until clear)
          crc-errors RATE      that fraction (0..1) of its replies has a bad CRC
          delay MS             its replies come MS milliseconds later
          exception CODE       it refuses every request with Modbus exception CODE (1..255)
          alarm ALnnn          an ASD-B2 raises that alarm (AL006 or 6)
          power-cycle          power-on state: an ASD-B2 reverts RAM to EEPROM (P2-30 = 0,
                               factory monitors, its address and baud kept); a WT901 reloads
                               flash and locks
          unplug [--for S]     (DEVICE is a bus) its pty vanishes and comes back at the same
                               link path after S seconds or on clear; the twins live on
          clear                remove every injected fault (of DEVICE, a bus, or all)
          status               every bus and device: faults, alarm, servo, P2-30, position
        Examples:
          bench sim serve --link-dir /tmp/bench &
          bench sim fault --link-dir /tmp/bench leg3 silent --for 2
          bench sim fault --link-dir /tmp/bench leg1 crc-errors 0.2
          bench sim fault --link-dir /tmp/bench leg2 alarm AL006
          bench sim fault --link-dir /tmp/bench legs-b unplug --for 5
          bench sim fault --link-dir /tmp/bench all clear
    bench sim modes
        the lifting-arm twin's natural frequencies beside the paper's Table 4 scaled to the model.
    bench sim calibrate [--hold-out slight|moderate|rough] [--all [--save]] [--json]
        fit the arm twin's contact stiffness, contact preload and telescopic height to the
        paper's section 5.3 results, leaving one sea state out and predicting it.
"""
from __future__ import annotations

import argparse
import io
import json
import os
import re
import sys
import textwrap
import threading
from pathlib import Path
from typing import TextIO

from seabench.drivers.errors import ConfigError
from seabench.drivers.link import parse_url

from seabench.bench.config import BenchConfig, load_config, parse_config


def main_sim(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="bench sim", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="action", required=True)
    s = sub.add_parser("serve", help="serve every configured bus on a pseudo-terminal")
    s.add_argument("--config", help="bench TOML (default: config/bench.sim.toml)")
    s.add_argument("--factory", action="store_true", help="twins in their factory state")
    s.add_argument("--no-wire-timing", action="store_true", help="reply at once")
    s.add_argument("--link-dir", help="also create DIR/NAME symlinks to the ptys")
    s.add_argument("--until-stdin-closes", action="store_true",
                   help="stop when standard input reaches end of file (for a parent process)")
    f = sub.add_parser("fault", help="inject a fault into a running `bench sim serve`",
                       description=_section("bench sim fault --link-dir"),
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    f.add_argument("--link-dir", required=True, help="the --link-dir of `bench sim serve`")
    f.add_argument("device", metavar="DEVICE", help="device name, bus name (unplug) or all")
    f.add_argument("fault", metavar="ACTION", choices=ACTION_VALUES, help=", ".join(ACTION_VALUES))
    f.add_argument("value", metavar="VALUE", nargs="?", help="RATE, MS, CODE or ALnnn")
    f.add_argument("--for", dest="for_s", type=float, metavar="S", help="silent/unplug: seconds")
    sub.add_parser("modes", help="natural frequencies of the lifting-arm twin vs Table 4")
    c = sub.add_parser("calibrate", help="fit the arm twin to the paper, holding a sea state out")
    c.add_argument("--hold-out", metavar="PRESET", choices=("slight", "moderate", "rough"),
                   help="leave this Table 7 sea state out of the fit and predict it")
    c.add_argument("--all", action="store_true",
                   help="the all-presets fit and every hold-out (about 30 s)")
    c.add_argument("--save", action="store_true",
                   help="with --all: store the result for the reports (config/arm_validation.json)")
    c.add_argument("--json", action="store_true", help="print JSON")
    args = p.parse_args(argv)
    if args.action == "fault":
        return _fault(p, args)
    if args.action == "calibrate":
        return _calibrate(p, args)
    if args.action == "modes":
        from seabench.sim.arm import modes_report
        print(modes_report())
        return 0
    from seabench.sim.bench import SimulatedBench
    from seabench.sim.pty import serve_forever
    cfg = load_config(args.config)
    bench = SimulatedBench(cfg, wire_timing=not args.no_wire_timing,
                           commissioned=not args.factory)
    out = sys.stdout
    if args.link_dir:
        config_path = write_pty_config(cfg, _link_dir(args.link_dir))
        out = _AnnounceAfterControl(sys.stdout, f"config {config_path}")
    stop = threading.Event()
    if args.until_stdin_closes:
        def watch() -> None:
            sys.stdin.buffer.read()  # returns at end of file: the parent closed it or died
            stop.set()
        threading.Thread(target=watch, name="stdin-watch", daemon=True).start()
    serve_forever(bench.buses, out=out, link_dir=args.link_dir, stop=stop, faults=bench.faults)
    return 0


def _calibrate(p: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    """``bench sim calibrate``: the fit (config/arm.toml is not changed; ``python -m
    sim.arm_calibration --write`` stores the all-presets fit)."""
    from seabench.sim import arm_calibration as cal
    if args.save and not args.all:
        p.error("--save needs --all")
    if args.all:
        if args.hold_out:
            p.error("--all runs every hold-out: drop --hold-out")
        result = cal.validate_all()
        if args.save:
            print(f"saved {cal.save_validation(result)}", file=sys.stderr)
        print(json.dumps(result, indent=1) if args.json else
              "\n\n".join(_validation_text(v) for v in result.values()))
        return 0
    v = cal.validation(cal.calibrate(hold_out=args.hold_out), args.hold_out)
    print(json.dumps(v, indent=1) if args.json else _validation_text(v))
    return 0


def _validation_text(v: dict) -> str:
    """One fit as text: the sentence, the values, the in-sample and held-out rows."""
    lines = [textwrap.fill(v["sentence"], 96)]
    lines += [f"  {k} = {x:.6g}" for k, x in v["fitted"].items()]
    lines.append(f"  {'target':<10} {'paper':>8} {'twin':>8} {'error':>8}  sample")
    for k, r in v["in_sample"].items():
        lines.append(f"  {k:<10} {r['paper']:8.3f} {r['predicted']:8.3f} "
                     f"{r['error_pct']:+7.1f}%  in ({r['unit']})")
    h = v["held_out"]
    if h:
        lines.append(f"  {h['preset']:<10} {h['paper_mm']:8.3f} {h['predicted_mm']:8.3f} "
                     f"{h['deformation_error_pct']:+7.1f}%  OUT (mm)")
        for k, r in (h.get("stresses") or {}).items():
            lines.append(f"  {k:<10} {r['paper']:8.3f} {r['predicted']:8.3f} "
                         f"{r['error_pct']:+7.1f}%  out, not predicted ({r['unit']})")
        if h.get("stresses_note"):
            lines.append(textwrap.fill("  note: " + h["stresses_note"], 96,
                                       subsequent_indent="  "))
    return "\n".join(lines)


CONFIG_NAME = "bench.toml"
_TABLE = re.compile(r"^\s*\[")
_BUS_TABLE = re.compile(r'^\s*\[\s*buses\.(?:"([^"]+)"|([A-Za-z0-9_-]+))\s*\]\s*(#.*)?$')
_PORT = re.compile(r"^(\s*)port\s*=")
_SIMULATED = re.compile(r"^(\s*)simulated\s*=")


def pty_config_text(cfg: BenchConfig, link_dir: Path) -> str:
    """The TOML of ``cfg`` with every bus's port the link ``link_dir/NAME`` (a serial URL
    with the bus framing) and ``simulated = false``; every other line as written.

    A line-based rewrite of the ``port`` lines of ``[buses.NAME]`` tables and the top-level
    ``simulated`` line, checked by parsing the result: raises ConfigError naming the bus
    whose port it could not rewrite (e.g. a bus written as an inline table)."""
    urls = {name: f"serial://{link_dir.absolute() / name}?baudrate={bus.baudrate}"
                  f"&parity={bus.parity}&stopbits={bus.stopbits}"
            for name, bus in cfg.buses.items()}
    lines, table = [], ""          # table: "" at top level, "buses.NAME" or another table
    for line in Path(cfg.source).read_text(encoding="utf-8").splitlines():
        bus = _BUS_TABLE.match(line)
        if bus:
            table = "buses." + (bus.group(1) or bus.group(2))
        elif _TABLE.match(line):
            table = "other"
        port, simulated = _PORT.match(line), _SIMULATED.match(line)
        if port and table.startswith("buses.") and table[6:] in urls:
            line = f"{port.group(1)}port = {json.dumps(urls[table[6:]])}"
        elif simulated and table == "":
            line = f"{simulated.group(1)}simulated = false"
        lines.append(line)
    text = "\n".join(lines) + "\n"
    served = parse_config(text, str(link_dir / CONFIG_NAME))
    for name, url in urls.items():
        if served.buses[name].port != url or parse_url(url)[1] != str(link_dir.absolute() / name):
            raise ConfigError(f"buses.{name}: cannot point its port at the link "
                              f"{link_dir / name} (write it as a [buses.{name}] table with a "
                              f"port line, in a folder whose path needs no URL escaping)",
                              file=cfg.source)
    if served.simulated:
        raise ConfigError("cannot set simulated = false (write it as a top-level line)",
                          file=cfg.source)
    return text


def _link_dir(text: str) -> Path:
    """``--link-dir``, created (with its parents) when it does not exist; ConfigError naming
    it when it is not a folder or cannot be made."""
    path = Path(text).expanduser()
    if path.exists() and not path.is_dir():
        raise ConfigError("--link-dir: not a folder (the pty links and bench.toml go in one)",
                          file=text)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"--link-dir: cannot create the folder: {err.strerror}",
                          file=text) from None
    return path


def write_pty_config(cfg: BenchConfig, link_dir: Path) -> Path:
    """Write ``pty_config_text`` to ``link_dir/bench.toml`` atomically (a reader sees the
    old file or the new one); returns its path."""
    path = link_dir / CONFIG_NAME
    text = pty_config_text(cfg, link_dir)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
    return path


class _AnnounceAfterControl(io.TextIOBase):
    """``serve_forever``'s output: ``out``, plus ``line`` right after the ``control`` line,
    when every link exists (a parent reading up to it may start a bench at once)."""

    def __init__(self, out: TextIO, line: str):
        self.out, self.line, self._pending = out, line, ""

    def write(self, s: str) -> int:
        n = self.out.write(s)
        if not self.line:               # announced
            return n
        self._pending += s
        while "\n" in self._pending and self.line:
            done, self._pending = self._pending.split("\n", 1)
            if done.startswith("control "):
                self.out.write(self.line + "\n")
                self.line = self._pending = ""
        return n

    def flush(self) -> None:
        self.out.flush()


def _section(start: str) -> str:
    """The part of this module's docstring from ``start`` to the next command."""
    doc = __doc__ or ""
    i = doc.index(start)
    return textwrap.dedent("    " + doc[i:doc.index("\n    bench sim ", i)])


#: action -> the keyword its VALUE is passed as (None: takes no value)
ACTION_VALUES = {"silent": None, "crc-errors": "rate", "delay": "ms", "exception": "code",
                 "alarm": "alarm", "power-cycle": None, "unplug": None, "clear": None,
                 "status": None}


def _fault(p: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    """``bench sim fault``: one request on the control socket; errors exit 2, no traceback."""
    from seabench.sim.control import SOCKET_NAME, send
    key = ACTION_VALUES[args.fault]
    if key is None and args.value is not None:
        p.error(f"{args.device}: {args.fault} takes no value (got {args.value!r})")
    if key is not None and args.value is None:
        p.error(f"{args.device}: {args.fault} needs a value ({key.upper()})")
    if args.for_s is not None and args.fault not in ("silent", "unplug"):
        p.error(f"{args.device}: --for applies to silent and unplug, not {args.fault}")
    request = {} if key is None else {key: args.value}
    if args.for_s is not None:
        request["for_s"] = args.for_s
    path = Path(args.link_dir) / SOCKET_NAME
    try:
        reply = send(path, args.device, args.fault, request)
    except OSError as err:
        print(f"bench sim fault: no `bench sim serve --link-dir {args.link_dir}` answers on "
              f"{path}: {err}", file=sys.stderr)
        return 2
    if not reply.get("ok"):
        print(f"bench sim fault: {reply.get('error')}", file=sys.stderr)
        return 2
    print(json.dumps(reply["status"], indent=2))
    return 0
