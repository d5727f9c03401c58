"""The simulated robots of this process, one per sim:// URL.

Opening a URL again reaches the robot it reached before (the firmware kept running, as a
real one does while its cable is out); `discard` forgets one, `discard_all` every one (its
stored state, sim/store.py, stays: the next process or attach continues that robot).
Two URLs that differ only in how the robot is simulated (speed=, noise=, ...) are two
simulations here, sharing the one robot's stored state (tenslab.simstate "Identity").
"""

from __future__ import annotations

import threading
import urllib.parse

from ..simstate import identity
from .config import parse_url
from .hub import SimRobot
from .store import SimStore

_SIMS: dict[str, SimRobot] = {}
_LOCK = threading.Lock()


def _key(url: str) -> str:
    parts = urllib.parse.urlsplit(url)
    query = sorted(urllib.parse.parse_qsl(parts.query, keep_blank_values=True))
    return f"sim://{parts.netloc or parts.path}?{urllib.parse.urlencode(query)}"


def attach(url: str) -> SimRobot:
    """The simulated robot of a sim:// URL, started on first use; TenslabError for a bad URL."""
    key = _key(url)
    with _LOCK:
        sim = _SIMS.get(key)
        if sim is None:
            from ..robots import load_robot
            robot_name, config = parse_url(url)
            sim = SimRobot(load_robot(robot_name), config)
            sim.keep(SimStore(identity(url)))  # its latches and counters, kept between processes
            _SIMS[key] = sim
        return sim


def discard(url: str) -> None:
    with _LOCK:
        _SIMS.pop(_key(url), None)


def discard_all() -> None:
    with _LOCK:
        _SIMS.clear()
