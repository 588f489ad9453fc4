"""``bench sim``: the simulated bench on pseudo-terminals, and the arm twin's modes.

    bench sim serve [--config FILE] [--factory] [--no-wire-timing] [--link-dir DIR]
                    [--until-stdin-closes]
        prints ``bus NAME PATH`` per configured bus, then serves until interrupted (or, with
        ``--until-stdin-closes``, until its standard input closes: a parent that dies in any
        way takes its simulated devices with it); any Modbus RTU master can open PATH
        (e.g. serial://PATH?baudrate=115200&stopbits=2).
    bench sim modes
        the lifting-arm twin's natural frequencies beside the paper's Table 4 scaled to the model.
"""
from __future__ import annotations

import argparse
import sys
import threading

from .config import load_config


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
    sub.add_parser("modes", help="natural frequencies of the lifting-arm twin vs Table 4")
    args = p.parse_args(argv)
    if args.action == "modes":
        from sim.arm import modes_report
        print(modes_report())
        return 0
    from sim.bench import SimulatedBench
    from sim.pty import serve_forever
    cfg = load_config(args.config)
    bench = SimulatedBench(cfg, wire_timing=not args.no_wire_timing,
                           commissioned=not args.factory)
    stop = threading.Event()
    if args.until_stdin_closes:
        def watch() -> None:
            sys.stdin.buffer.read()  # returns at end of file: the parent closed it or died
            stop.set()
        threading.Thread(target=watch, name="stdin-watch", daemon=True).start()
    serve_forever(bench.buses, link_dir=args.link_dir, stop=stop)
    return 0
