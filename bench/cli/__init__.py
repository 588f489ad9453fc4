"""The command line: `bench COMMAND` dispatch (main) and the commands that open their own bench."""
from __future__ import annotations

import signal

#: the signal ending the running command as an interrupt (SIGTERM, SIGHUP: see
#: ``main._end_as_interrupt``); here, not in ``main``, which may run as ``__main__`` (python -m)
#: while the commands import it under its name: one state for both
ended_by: signal.Signals | None = None


def interrupted_by() -> signal.Signals:
    """The signal that is ending this command: SIGTERM or SIGHUP when one came (they are
    handled as Ctrl-C), else SIGINT."""
    return ended_by or signal.SIGINT
