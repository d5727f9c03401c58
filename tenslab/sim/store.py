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
  time the firmware runs here; so does a stop written into the stored state itself
  (`tenslab estop` when no process holds the robot) if this process still has it.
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
        self._stamp = None  # the stored file as this robot last wrote or read it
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
        """Latch the stops another process gave this robot: waiting in its inbox, or written
        into its stored state while no process held it (`tenslab estop` with nobody at the
        port; this robot may still be alive in a process that has closed its link). Two
        stat() calls when there are none."""
        if os.path.exists(self.inbox):
            for sent in simstate.take_stops(self.inbox):
                self._stop(sim, max(now - max(time.time() - sent, 0.0), self._last), now)  # as of when sent
        stamp = _stamp(self.path)
        if stamp != self._stamp:
            self._stamp = stamp
            stored = simstate.load(self.path) or {}
            if "ESTOP" in stored.get("latches", []) and int(stored.get("estops", 0)) > sim.firmware.stats.estops:
                self._stop(sim, max(now, self._last), now)
                sim.firmware.stats.estops = int(stored["estops"])  # that stop was counted where it was written

    def _stop(self, sim, at: float, now: float) -> None:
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
            self._saved, self._stamp = state, _stamp(self.path)


def _stamp(path: str):
    """Which version of the file is there (changed by any write: a rename gives a new inode)."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return None
    return st.st_ino, st.st_mtime_ns, st.st_size
