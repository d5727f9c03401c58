"""Which simulated robot a sim:// URL names, and what it keeps between processes.

A powered robot keeps its emergency stop, its estop count and its boot counter when the
host's process ends; a sim:// robot lives inside a process, so it keeps them in a file of
the state folder instead (`state_dir()`), one per robot. No numpy here: `tenslab estop`
reads and writes these files and must start fast.

**Identity.** A sim:// URL names a robot by its robot (the URL's host part, or a robot file)
and the options `seed` (its hidden parameters; its serial number `SIM-<robot>-<seed>`) and
`name` (tells apart robots otherwise alike). Every other option (speed, noise, watchdog,
timescale, faults, physics, ...) says how it is simulated, not which robot it is: the
default experiment's `sim://six-rod?seed=1&speed=0.1` and `sim://six-rod?seed=1` are one
robot, with one owner lock and one stored state. Looking a robot up, a URL that leaves out
`seed` or `name` means any: `sim://six-rod` finds every simulated six-rod.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import time
import urllib.parse
from _blake2 import blake2b  # (not hashlib: it loads OpenSSL, 5-50 ms of a person's stop)

from .errors import TenslabError

STATE_FOLDER = "sim-robots"  # under state_dir(): <robot>-<hash>.json and its stop inbox .estop


def digest(text: str, size: int = 10) -> str:
    """A short stable name for `text` (hex, 2 * size characters)."""
    return blake2b(text.encode(), digest_size=size).hexdigest()


@dataclasses.dataclass(frozen=True)
class SimIdentity:
    """robot: a shipped robot's name or a robot file's real path; seed/name None: not given."""

    robot: str
    seed: str | None = None
    name: str | None = None

    @property
    def exact(self) -> "SimIdentity":
        """The robot a process opening the URL gets: seed 0 and no name unless given."""
        return SimIdentity(self.robot, self.seed or "0", self.name or "")

    @property
    def url(self) -> str:
        """The shortest URL of this robot (the exact one)."""
        me = self.exact
        return f"sim://{me.robot}?seed={me.seed}" + (f"&name={urllib.parse.quote(me.name)}" if me.name else "")

    def covers(self, other: "SimIdentity") -> bool:
        """Does this (possibly partial) identity name `other` (an exact one)?"""
        return (self.robot == other.robot and self.seed in (None, other.seed)
                and self.name in (None, other.name))


def identity(url: str) -> SimIdentity:
    parts = urllib.parse.urlsplit(url)
    robot = parts.netloc or parts.path
    if not parts.netloc and robot:
        robot = os.path.realpath(robot)  # a robot file: one name for every spelling of its path
    options = dict(urllib.parse.parse_qsl(parts.query, keep_blank_values=True))
    seed = options.get("seed")
    if seed is not None:
        try:
            seed = str(int(seed))  # "01" and "1" are one robot
        except ValueError:
            pass  # refused by name when the robot is opened (sim/config.py)
    return SimIdentity(robot, seed, options.get("name"))


def state_dir() -> str:
    """What simulated robots keep between processes: $TENSLAB_STATE_DIR, else
    $XDG_STATE_HOME/tenslab, else ~/.local/state/tenslab."""
    path = os.environ.get("TENSLAB_STATE_DIR") or os.path.join(
        os.environ.get("XDG_STATE_HOME") or os.path.join(os.path.expanduser("~"), ".local", "state"), "tenslab")
    os.makedirs(path, exist_ok=True)
    return path


def _base(ident: SimIdentity, folder: str | None = None) -> str:
    me = ident.exact
    name = digest(f"{me.robot}\0{me.seed}\0{me.name}", 6)
    slug = re.sub(r"[^A-Za-z0-9_.-]", "_", os.path.basename(me.robot))[:40]
    folder = folder or os.path.join(state_dir(), STATE_FOLDER)
    os.makedirs(folder, exist_ok=True)
    return os.path.join(folder, f"{slug}-seed{me.seed[:12]}-{name}")


def state_path(ident: SimIdentity, folder: str | None = None) -> str:
    return _base(ident, folder) + ".json"


def inbox_path(ident: SimIdentity, folder: str | None = None) -> str:
    """Stops left for the robot by another process (`tenslab estop` while its process is frozen)."""
    return _base(ident, folder) + ".estop"


def load(path: str) -> dict | None:
    """The stored state ({identity, boot, latches, estops, armed}) or None (never stored, unreadable)."""
    try:
        with open(path) as f:
            state = json.load(f)
    except (OSError, ValueError):
        return None
    return state if isinstance(state, dict) else None


def save(path: str, ident: SimIdentity, *, boot: int, latches, estops: int, armed: bool) -> None:
    from .fileio import write_atomic
    me = ident.exact
    write_atomic(path, json.dumps({"robot": me.robot, "seed": me.seed, "name": me.name, "url": me.url,
                                   "boot": int(boot), "latches": sorted(latches), "estops": int(estops),
                                   "armed": bool(armed), "saved": time.time()}) + "\n")


def stored(pattern: SimIdentity) -> list[SimIdentity]:
    """The robots with a stored state that `pattern` covers."""
    folder = os.path.join(state_dir(), STATE_FOLDER)
    try:
        names = sorted(os.listdir(folder))
    except OSError:
        return []
    found = []
    for name in names:
        state = load(os.path.join(folder, name)) if name.endswith(".json") else None
        if state and {"robot", "seed", "name"} <= state.keys():
            ident = SimIdentity(str(state["robot"]), str(state["seed"]), str(state["name"]))
            if pattern.covers(ident):
                found.append(ident)
    return found


def leave_stop(ident: SimIdentity, folder: str | None = None) -> None:
    """Put a stop in the robot's inbox: the process running it latches ESTOP as of now on its
    next look (every time its firmware runs), or the next process that opens it does."""
    with open(inbox_path(ident, folder), "a") as f:
        f.write(json.dumps({"sent": time.time(), "pid": os.getpid()}) + "\n")


def take_stops(path: str) -> list[float]:
    """The wall-clock times of the stops waiting in an inbox, which is emptied."""
    taken = f"{path}.{os.getpid()}"
    try:
        os.rename(path, taken)  # later stops go to a new inbox, none is lost between read and unlink
    except FileNotFoundError:
        return []
    try:
        with open(taken) as f:
            lines = f.read().splitlines()
    finally:
        os.unlink(taken)
    times = []
    for line in lines:
        try:
            times.append(float(json.loads(line)["sent"]))
        except (ValueError, KeyError, TypeError):
            times.append(time.time())  # a damaged line is still a stop
    return times


def stop_stored(ident: SimIdentity) -> dict:
    """Latch ESTOP in the stored state of a robot no process runs (the caller holds its owner
    lock, so none can start meanwhile); the state read back."""
    path = state_path(ident)
    state = load(path) or {"boot": 0, "latches": [], "estops": 0, "armed": False}
    save(path, ident, boot=state.get("boot", 0), latches=set(state.get("latches", [])) | {"ESTOP"},
         estops=int(state.get("estops", 0)) + 1, armed=bool(state.get("armed")))
    back = load(path)
    if back is None:
        raise TenslabError(f"the simulated robot's stored state {path} cannot be read back")
    return back
