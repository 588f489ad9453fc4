"""The ``bench`` command line.

    bench live [--sim] [--config FILE]          every device's decoded readings, live
    bench serve [--sim] [--host H] [--port P]   the browser dashboard
    bench play PRESET | --profile CSV | --jonswap HS,TP,GAMMA,SEED [--fast] [--json]
    bench play ... --iterate N | --drive RUN    drive iteration against the target
    bench identify [--sim] [--fast] [--json]    the platform's FRF per DOF, stored with the run
    bench check [CAMPAIGN | PRESET ...]         pre-flight only
    bench run CAMPAIGN [--sim] [--fast] [--json]
    bench report RUN|CAMPAIGN
    bench runs list|show|export ...
    bench devices scan|read|commission ...      commissioning real hardware
    bench sim serve|modes                       the simulated bench
    bench similitude --cl 50 --quantity Q --prototype V | --model V
    bench perf modbus|tracking|sim|web          benchmarks
    bench engine [--sim] | engine stop          the engine that owns the bench (bench serve starts one)
    bench status [--json] | watch               the running engine's state; a live terminal view
    bench enable|park|stop|estop|reset          commands to the running engine
    bench start PRESET | --motion CSV | --campaign NAME|FILE   start on the running engine
    bench init DIR [--force]                    write a bench folder (bench.toml, campaigns/, runs/)

Every command takes ``--config FILE``: by default the bench folder's bench.toml when run in
one (``bench init DIR`` writes one; ``bench --bench-dir DIR COMMAND ...`` runs COMMAND in DIR,
as ``git -C``, so relative paths on its command line are DIR's too), else the packaged
simulated bench (config/bench.sim.toml). A bench.toml's relative folders (``[recording]
directory``, ``[limits] campaigns_dir``) are its own folder's. Bad input (a config
or motion value out of range, a file that cannot be read) is printed as one line
``bench: <message>`` naming the file, field, device or register, without a traceback, and the
command exits with status 2. Anything else is a bug: one line ``bench: internal error: ...``
and status 1 (``bench -v COMMAND ...`` shows the traceback). Output cut short by a closed pipe
(``bench runs list | head``) ends quietly.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import os
import signal
import sys
from typing import Callable

from seabench.bench import cli
from seabench.drivers.errors import SeabenchError

#: command -> (module, function taking the words after the command, help). Each command
#: parses its own arguments (so its --help is complete) and is imported only when used.
COMMANDS: dict[str, tuple[str, str, str]] = {
    "live": ("seabench.bench.cli.live", "main_live", "show every device's decoded readings live in the terminal"),
    "serve": ("seabench.web.serve", "main_serve", "serve the browser dashboard"),
    "play": ("seabench.bench.cli.play", "main_play", "play a sea state on the platform and print tracking metrics"),
    "check": ("seabench.bench.cli.play", "main_check", "pre-flight a motion or a campaign without moving anything"),
    "identify": ("seabench.bench.cli.identify", "main_identify", "measure the platform's frequency response per DOF (for drive iteration)"),
    "run": ("seabench.bench.cli.run", "main_run", "run a test campaign"),
    "rao": ("seabench.bench.cli.rao", "main_rao", "RAO tables for deck motion: compute a box barge's with Capytaine, list the bundled ones"),
    "sweep": ("seabench.bench.cli.sweep", "main_sweep", "Monte-Carlo sweeps of simulated cases on Dask; their extreme values"),
    "report": ("seabench.bench.campaigns.report", "main_report", "write the HTML report of a run or a campaign"),
    "runs": ("seabench.bench.cli.runs", "main_runs", "list, show, export and import recorded runs"),
    "devices": ("seabench.bench.cli.commission", "main_devices", "scan, read and commission devices on a port"),
    "sim": ("seabench.bench.cli.sim", "main_sim", "the simulated bench: serve it on pseudo-terminals, print arm modes"),
    "similitude": ("seabench.bench.analysis.similitude", "main_similitude", "convert quantities between prototype and model scale"),
    "perf": ("seabench.bench.perf.main", "main_perf", "benchmarks: modbus, tracking, sim, loop, web, estop, costs, sweep"),
    "engine": ("seabench.bench.engine.server", "main_engine", "the engine: the one process that owns the bench (bench serve starts one)"),
    "status": ("seabench.bench.cli.attach", "main_status", "the running engine's state (--json)"),
    "enable": ("seabench.bench.cli.attach", "main_enable", "the running engine: servo on and move to neutral"),
    "park": ("seabench.bench.cli.attach", "main_park", "the running engine: move to neutral and hold"),
    "start": ("seabench.bench.cli.attach", "main_start", "the running engine: start a motion or a campaign"),
    "stop": ("seabench.bench.cli.attach", "main_stop", "the running engine: controlled stop"),
    "estop": ("seabench.bench.cli.attach", "main_estop", "the running engine: software e-stop (always allowed)"),
    "reset": ("seabench.bench.cli.attach", "main_reset", "the running engine: clear a latched fault"),
    "watch": ("seabench.bench.cli.attach", "main_watch", "a live terminal view of the running engine"),
    "init": ("seabench.bench.cli.init", "main_init", "write a bench folder: bench.toml, campaigns/, runs/, README.md"),
}


def main(argv: list[str] | None = None) -> int:
    if argv is None:            # this process's command (the ``bench`` script, python -m)
        _end_as_interrupt()
    argv = list(sys.argv[1:] if argv is None else argv)
    # pymodbus logs every timeout at ERROR with a frame dump; seabench reports them itself,
    # naming the bus, unit, device and register
    logging.getLogger("pymodbus").setLevel(logging.CRITICAL)
    try:
        verbose, bench_dir, argv = _global_options(argv)
    except ValueError as err:
        print(f"bench: {err}", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.DEBUG if verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    if bench_dir is not None and argv and argv[0] in COMMANDS:
        status = _guard(lambda: _enter_bench_dir(bench_dir), command=argv[0], verbose=verbose)
        if status:
            return status
    if not argv or argv[0] not in COMMANDS:
        parser = argparse.ArgumentParser(prog="bench", description=__doc__.split("\n\n")[0])
        parser.add_argument("-v", "--verbose", action="store_true", help="log at debug level")
        parser.add_argument("--bench-dir", metavar="DIR",
                            help="run the command in bench folder DIR (as if started there)")
        sub = parser.add_subparsers(dest="command", metavar="COMMAND")
        for name, (_, _, help_text) in COMMANDS.items():
            sub.add_parser(name, help=help_text, add_help=False)
        parser.parse_args(argv)  # prints help or the usage error and exits
        parser.print_help()
        return 0
    module, function, _ = COMMANDS[argv[0]]
    return _guard(lambda: getattr(importlib.import_module(module), function)(argv[1:]),
                  command=argv[0], verbose=verbose)


def _global_options(argv: list[str]) -> tuple[bool, str | None, list[str]]:
    """(verbose, --bench-dir, the rest) from the options before the command, in any order;
    raises ValueError for a --bench-dir without its DIR."""
    verbose, bench_dir = False, None
    while argv and argv[0].startswith("-"):
        head = argv[0]
        if head in ("-v", "--verbose"):
            verbose, argv = True, argv[1:]
        elif head == "--bench-dir":
            if len(argv) < 2 or not argv[1]:
                raise ValueError("--bench-dir needs a DIR (a bench folder: `bench init DIR` writes one)")
            bench_dir, argv = argv[1], argv[2:]
        elif head.startswith("--bench-dir="):
            bench_dir, argv = head.split("=", 1)[1], argv[1:]
        else:
            break
    return verbose, bench_dir, argv


def _enter_bench_dir(bench_dir: str) -> int:
    """Start the command in ``bench_dir``, a bench folder, as if it had been started there.

    A change of working directory rather than an option each command reads: the commands
    that take a runs directory without a config (``bench runs``, ``bench report``), the
    engine ``bench serve`` starts and the simulated devices ``bench sim serve`` serves all
    see the same folder, and no command needs to know about bench folders."""
    from seabench.bench.config import BENCH_FILE
    from seabench.drivers.errors import ConfigError

    folder = os.path.expanduser(bench_dir)
    if not os.path.isdir(folder):
        raise ConfigError("--bench-dir: not a folder (`bench init DIR` writes a bench folder)",
                          file=bench_dir)
    if not os.path.isfile(os.path.join(folder, BENCH_FILE)):
        raise ConfigError(f"--bench-dir: no {BENCH_FILE} in this folder, so it is not a bench "
                          f"folder (`bench init {bench_dir}` writes one)", file=bench_dir)
    os.chdir(folder)
    return 0


def _end_as_interrupt() -> None:
    """SIGTERM and SIGHUP (a ``kill``, a closed terminal, a service manager) end a command as
    Ctrl-C does: a play stops its legs, switches the servos off, disarms the drives' comm
    watchdog and closes its run as stopped, instead of dying with the drives left to trip
    AL020. A signal the process was started ignoring (``nohup``) stays ignored; commands that
    handle them themselves (``bench engine``, ``bench serve``) install their own later."""
    def interrupt(signum: int, frame) -> None:
        cli.ended_by = signal.Signals(signum)
        if signal.getsignal(signal.SIGINT) in (signal.SIG_IGN, signal.SIG_DFL, None):
            raise KeyboardInterrupt    # SIGINT ignored (a background job of a script)
        # whatever handles Ctrl-C now does: asyncio's (cancels the main task), a loop's
        # add_signal_handler (a play's controlled stop), Python's default (KeyboardInterrupt)
        signal.raise_signal(signal.SIGINT)

    for sig in (signal.SIGTERM, getattr(signal, "SIGHUP", None)):
        if sig is not None and signal.getsignal(sig) is signal.SIG_DFL:
            signal.signal(sig, interrupt)


def _guard(fn: Callable[[], int], *, command: str = "", verbose: bool = False) -> int:
    """Run one command: bad input becomes one line and status 2, never a traceback."""
    try:
        status = fn()
        sys.stdout.flush()  # a reader that went away shows here, not at interpreter exit
        return status
    except BrokenPipeError:
        _drop_stdout()
        return 1
    except KeyboardInterrupt:
        if cli.ended_by is not None:
            # with SIGINT ignored (a script's background job) the interrupt was raised inside
            # the main task, which asyncio would report at exit as never retrieved: the stop
            # ran (the command's cleanup did), so that report is noise
            logging.getLogger("asyncio").setLevel(logging.CRITICAL)
            print(f"bench: interrupted by {cli.ended_by.name}", file=sys.stderr)
            return 128 + cli.ended_by.value
        print("bench: interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # noqa: BLE001 - the one place every error becomes a message
        message, status = _user_error(err)
        if message is None:
            if verbose:
                raise
            message = (f"internal error: {type(err).__name__}: {err} "
                       f"(run `bench -v {command} ...` for the traceback)")
        elif verbose:
            logging.getLogger("bench").debug("traceback of the error below", exc_info=True)
        print(f"bench: {message}", file=sys.stderr)
        return status


def _user_error(err: Exception) -> tuple[str | None, int]:
    """(one-line message, exit status) for an error caused by the input; (None, 1) for a bug."""
    from pydantic import ValidationError

    from seabench.bench.store.runread import RecordingError
    from seabench.bench.engine.protocol import EngineError
    from seabench.bench.loop.safety import CommandRefused
    if isinstance(err, SeabenchError):
        return str(err), 2
    if isinstance(err, EngineError):  # no engine, or it went away: status 1
        return str(err), 1
    if isinstance(err, CommandRefused):  # refused by the bench's state: status 4
        return str(err), 4
    if isinstance(err, RecordingError):  # no such run: status 1, as `bench runs` documents
        return str(err), 1
    if isinstance(err, ValidationError):
        from seabench.bench.config import describe_validation_error
        return describe_validation_error(err), 2
    if isinstance(err, UnicodeDecodeError):  # the reader did not say which file: say what
        return (f"not {err.encoding} text: byte 0x{err.object[err.start]:02X} at offset "
                f"{err.start}"), 2
    if isinstance(err, OSError):
        where = f"{err.filename}: " if err.filename else ""
        return f"{where}{err.strerror or err}", 2
    if isinstance(err, ValueError):
        return str(err), 2
    return None, 1


def _drop_stdout() -> None:
    """After a closed pipe, point stdout at /dev/null so the interpreter's final flush does
    not fail a second time (Python docs, "Note on SIGPIPE")."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())


if __name__ == "__main__":
    sys.exit(main())
