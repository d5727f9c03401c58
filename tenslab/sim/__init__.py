"""The simulated robot: a firmware speaking wire protocol v1 with a physical twin inside.

    >>> from tenslab.drivers import Link
    >>> link = Link.open("sim://six-rod?seed=1")     # in-process, through real pyserial
    >>> sim = tenslab.sim.attach("sim://six-rod?seed=1")   # the same robot: inject faults, read the truth

Also served on loopback TCP (`SimServer`, ``tenslab sim serve --port 7777``) and on a pty
(`PtyBridge`, ``tenslab sim serve --pty``) for a serial terminal.
"""

from ..drivers.ports import register_sim_handlers
from .config import SimConfig, parse_url
from .firmware import Firmware, channel_table
from .hub import Faults, SimRobot, Unplugged
from .registry import attach, discard, discard_all
from .twin import HiddenParameters, Twin, hidden_parameters

register_sim_handlers()

__all__ = ["Faults", "Firmware", "HiddenParameters", "SimConfig", "SimRobot", "Twin", "Unplugged", "attach",
           "channel_table", "discard", "discard_all", "hidden_parameters", "parse_url"]
