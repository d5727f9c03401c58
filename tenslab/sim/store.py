"""A sim:// robot's non-volatile memory: its latches, estop count and boot counter, kept in
the state folder between processes (tenslab.simstate), as a powered robot keeps them while
the host's process comes and goes.

* Opening a robot that has a stored state continues it: the same boot number, the same
  latches and estop count; a session its last process left without BYE (killed) finds WDOG
  latched, as the robot's watchdog would have tripped in the silence. The actuators start
  at the neutral pose again (positions are not kept).
* Every change of those values is saved at once (a firmware's EEPROM write).
* Stops left in the robot's inbox by another process (`tenslab estop` while the process
  running the robot does not answer) latch ESTOP as of the time they were sent, the next
  time the firmware runs here.
"""

from __future__ import annotations

import math
import os
import time

from .. import simstate
from .firmware import Session

_UNCHECKED_ESTOP = b"$1 ESTOP\n"  # a stop from outside the host's session: counted, never cached


class SimStore:
    def __init__(self, ident: simstate.SimIdentity):
        self.ident = ident.exact
        self.path = simstate.state_path(self.ident)
        self.inbox = simstate.inbox_path(self.ident)
        self._saved = None
        self._last = -math.inf  # wall (monotonic) time the firmware last ran to

    def restore(self, sim) -> None:
        """Continue the robot from its stored state (a new robot keeps its power-on state)."""
        state = simstate.load(self.path)
        fw = sim.firmware
        if state and int(state.get("boot", 0)) > 0:
            fw.boot = int(state["boot"])
            fw.latches = set(state.get("latches", []))
            if state.get("armed"):
                fw.latches.add("WDOG")  # its last host vanished mid-session: the watchdog tripped
        if state:
            fw.latches |= set(state.get("latches", [])) & {"ESTOP"}
            fw.stats.estops = max(fw.stats.estops, int(state.get("estops", 0)))
        now = self._last = sim.clock()  # a stop sent before this robot started acts at its start
        self.before(sim, now)
        self.after(sim, now)

    def before(self, sim, now: float) -> None:
        """Latch the stops waiting in the inbox (one stat() when there are none)."""
        if not os.path.exists(self.inbox):
            return
        for sent in simstate.take_stops(self.inbox):
            at = max(now - max(time.time() - sent, 0.0), self._last)  # as of when it was sent
            t = sim.firmware_time(at)
            sim.deliver(sim.firmware.advance(t), now)
            sim.firmware.feed(_UNCHECKED_ESTOP, t, Session(observer=True))

    def after(self, sim, now: float) -> None:
        """Save what changed."""
        fw = sim.firmware
        state = (fw.boot, frozenset(fw.latches), fw.stats.estops, math.isfinite(fw.last_rx))
        self._last = now
        if state != self._saved:
            simstate.save(self.path, self.ident, boot=state[0], latches=state[1], estops=state[2], armed=state[3])
            self._saved = state
