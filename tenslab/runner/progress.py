"""Progress of a run on the terminal (stderr): steps and stages as lines, settling as a live line.

A sink of the executor like the dashboard. On a terminal the settling line is redrawn in
place; elsewhere (pipes, CI logs) only whole lines are written.
"""

from __future__ import annotations

import sys
import time

from .dashboard import event_text
from .records import Kind


class Progress:
    def __init__(self, n_units: int, stream=None, live: bool | None = None):
        self.stream = stream or sys.stderr
        self.live = self.stream.isatty() if live is None else live
        self.n_units = n_units
        self.t0 = time.monotonic()
        self._line_open = False
        self._settle_start = None

    def _write(self, text: str) -> None:
        if self._line_open:
            self.stream.write("\r\033[K")
            self._line_open = False
        self.stream.write(f"[{time.monotonic() - self.t0:6.1f} s] {text}\n")
        self.stream.flush()

    def _status(self, text: str) -> None:
        if self.live:
            self.stream.write(f"\r\033[K[{time.monotonic() - self.t0:6.1f} s]   {text}")
            self.stream.flush()
            self._line_open = True

    def note(self, text: str) -> None:
        """A line saying what the run is doing before its first step (loading, connecting)."""
        self._write(text)

    def handle(self, r: dict) -> None:
        kind = r["kind"]
        if kind == Kind.UNIT_START:
            self._write(f"step {r['index']}/{self.n_units} [{r['unit']}] {r['name']}: {', '.join(r['parts'])}")
        elif kind == Kind.STAGE:
            self._settle_start = time.monotonic()
            self._write(f"  {r['stage']}" + (f" ({r['policy']})" if r.get("part") else ""))
        elif kind == Kind.SAMPLE and r["phase"] == "settle":
            waited = time.monotonic() - (self._settle_start or self.t0)
            self._status(f"settling: {waited:4.1f} s, poll {r['poll']}")
        elif kind in (Kind.SETTLED, Kind.FAULT, Kind.LINK, Kind.COMPARISON, Kind.EVENT, Kind.STOPPED,
                      Kind.WRONG_BASE):
            text, _level = event_text(r)
            self._write("    " + text.split(": ", 1)[-1] if kind != Kind.STOPPED else text)
        elif kind == Kind.LANDING:
            text = r["text"]
            self._write(f"    WARNING: step {r['unit']}: {text}" if r["agrees"] is False else f"    {text}")
        elif kind == Kind.RUN_END:
            self._write(f"run {r['status']}" + (f": {r['reason']}" if r.get("reason") else ""))
