"""The Python API on a running engine (``bench engine``, ``bench serve``): the engine's
client (``bench.engine.client.EngineClient``) behind the same methods as ``LocalBench``.

A play is the engine's ``start`` and a wait until its run is closed; the run is then read
from the bench's runs directory, as the CLI's ``bench play`` does while an engine serves the
bench. Each method returns a ``concurrent.futures.Future`` run on a small thread pool, so an
e-stop never waits behind a play that is being waited for.
"""
from __future__ import annotations

import concurrent.futures
import threading
import time
from pathlib import Path
from typing import Any

from seabench.bench.engine.client import FINISH_MARGIN_S, EngineClient
from seabench.bench.loop.safety import CommandRefused

from .run import CampaignResult, Run

Future = concurrent.futures.Future
POLL_S = 0.2


class RemoteBench:
    """A running engine, driven through its client."""

    simulated = False   # set from the engine's runtime file in ``open``
    fast = False

    def __init__(self, client: EngineClient, runs_dir: str | Path):
        self.client = client
        self.runs_dir = Path(runs_dir)
        self.simulated = bool(client.info.simulated)
        self.simbench = None
        self._pool = concurrent.futures.ThreadPoolExecutor(4, thread_name_prefix="seabench-api")
        self._closing = threading.Event()

    def open(self, timeout_s: float = 10.0) -> None:
        """Check the engine answers; raises EngineError when it does not."""
        self.client.call("ping", timeout_s=timeout_s)

    def close(self) -> None:
        self._closing.set()
        self._pool.shutdown(wait=True, cancel_futures=True)
        self.client.close()

    def _submit(self, fn, *args: Any) -> Future:
        if self._closing.is_set():
            raise CommandRefused("the bench is closed")
        return self._pool.submit(fn, *args)

    # -- commands -------------------------------------------------------------------------
    def enable(self, who: str) -> Future:
        def go() -> None:
            if self.client.state() not in ("enabled", "parked"):
                self.client.enable(who)   # the engine's safety machine refuses in Fault
            self._wait_state("parked", 60.0)
        return self._submit(go)

    def park(self, who: str) -> Future:
        def go() -> None:
            self.client.park(who)
            self._wait_state("parked", 60.0)
        return self._submit(go)

    def stop(self, who: str) -> Future:
        return self._submit(self.client.stop, who)

    def estop(self, who: str) -> Future:
        return self._submit(self.client.estop, who)

    def reset(self, who: str) -> Future:
        return self._submit(lambda: list(self.client.reset(who) or []))

    def status(self) -> Future:
        return self._submit(lambda: {**self.client.status(), "runs_dir": str(self.runs_dir)})

    def preflight(self, spec: dict) -> Future:
        return self._submit(self.client.preflight, spec)

    def campaigns(self) -> list[str]:
        return list(self.client.campaigns())

    def _wait_state(self, want: str, timeout_s: float) -> None:
        self.client.wait_state(want, timeout_s, POLL_S / 2, cancelled=self._closing.is_set)

    # -- motions and campaigns ------------------------------------------------------------
    def play(self, spec: dict, who: str) -> Future:
        return self._submit(self._play, spec, who)

    def _play(self, spec: dict, who: str) -> Run:
        started = self.client.start(spec, who)
        run_id = started["run_id"]
        duration_s = float((started.get("motion") or {}).get("duration_s") or 0.0)
        status = self.client.wait_run_closed(run_id, duration_s + FINISH_MARGIN_S, POLL_S,
                                             cancelled=self._closing.is_set)
        return Run.open(self.runs_dir, run_id, state=str(status.get("state")))

    def run_campaign(self, name: str, text: str | None, who: str, resume: bool) -> Future:
        if not resume:
            raise CommandRefused("the engine always resumes a campaign: resume=False needs a "
                                 "bench of its own (Bench.simulated)")
        return self._submit(self._run_campaign, name, text, who)

    def _run_campaign(self, name: str, text: str | None, who: str) -> CampaignResult:
        since = max([e.get("id", 0) for e in self.client.events.list(0, 1)] or [0])
        self.client.start_campaign(name, who, text=text)
        while not self._closing.is_set():
            c = self.client.status().get("campaign") or {}
            if c.get("name") == name and not c.get("running"):
                result = c.get("result")
                if result is None:
                    return CampaignResult(name, self._campaign_end(since), [], self.runs_dir)
                steps = result.get("steps", [])
                return CampaignResult(result.get("campaign", name), _outcome(steps), steps,
                                      self.runs_dir)
            time.sleep(POLL_S)
        raise CommandRefused(f"campaign {name}: the bench was closed while it ran")

    def _campaign_end(self, since_id: int) -> str:
        """``stopped`` for a campaign cancelled by stop or e-stop; raises CommandRefused with
        the engine's message for one that failed."""
        for event in reversed(self.client.events.list(since_id, 500)):
            if event.get("kind") == "campaign" and " failed: " in event.get("text", ""):
                raise CommandRefused(event["text"])
        return "stopped"


def _outcome(steps: list[dict]) -> str:
    got = {s.get("outcome") for s in steps}
    return "ERROR" if "ERROR" in got else "FAIL" if "FAIL" in got else "PASS"


__all__ = ["RemoteBench"]
