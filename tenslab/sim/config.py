"""Settings of a simulated robot, from a ``sim://`` URL's query or the `tenslab sim serve` options.

    sim://six-rod?seed=1&speed=0.05&corrupt=0.01&drop=0.01

The robot is the URL's host part (a shipped robot) or path (a robot file:
``sim:///path/to/robot.toml``). Opening the same URL again in one process reaches the same
simulated robot (a cable plugged back in); ``name=`` tells apart robots otherwise alike.
"""

from __future__ import annotations

import dataclasses
import urllib.parse

from ..checks import outside
from ..errors import TenslabError

# The physical range of every numeric option (inclusive; SI): what a simulated robot can be
# asked for and still behave as a robot (a timescale of 1e-6 never gets anywhere, a speed of
# 1e-300 m/s never arrives). (low, high, unit).
RANGES = {
    "seed": (0, 2**32 - 1, ""),  # numpy's seeds are unsigned 32-bit words
    "speed": (1e-4, 1.0, "m/s"), "watchdog": (0.001, 3600.0, "s"), "stall_time": (0.001, 60.0, "s"),
    "noise": (0.0, 0.1, "m"), "position_noise": (0.0, 0.01, "m"), "current_noise": (0.0, 1e4, "mA"),
    "corrupt": (0.0, 1.0, ""), "drop": (0.0, 1.0, ""), "delay": (0.0, 1.0, ""), "delay_s": (0.0, 60.0, "s"),
    "timescale": (0.01, 1000.0, ""),
}


@dataclasses.dataclass(frozen=True)
class SimConfig:
    seed: int = 0  # hidden parameters, noise and faults
    speed: float = 0.02  # m/s: how fast actuators / spools move
    # s (firmware clock) of host silence before the watchdog trips; unset: 1 s of wall clock,
    # i.e. `timescale` s of the firmware's (a real robot's 1 s: a loaded machine's host pauses
    # of tens of ms would trip a 50 ms watchdog at timescale=20; give watchdog= to test it fast)
    watchdog: float | None = None
    watchdog_action: str = "hold"  # what a tripped watchdog does: hold | release
    stall_time: float = 0.2  # s a driven channel may make no progress before it is a FAULT
    noise: float = 1e-3  # m: standard deviation of the edge-length sensors
    position_noise: float = 2e-5  # m: of linear actuators' position sensors
    current_noise: float = 2.0  # mA
    sensors: str = "all"  # edge-length sensors fitted: all | none
    corrupt: float = 0.0  # probability that a byte is corrupted (each direction)
    drop: float = 0.0  # probability that a frame is lost (each direction)
    delay: float = 0.0  # probability that the firmware is slow to answer ...
    delay_s: float = 0.3  # ... by this many seconds
    lenient: bool = False  # accept frames without a checksum (a person typing)
    timescale: float = 1.0  # the firmware's clock runs this many times the wall clock (motion, watchdog)
    name: str = ""
    physics: str = "relax"  # the twin: relax (tenslab's solver) | mujoco (the MuJoCo plant, standing on the floor)
    imu: bool = True  # an IMU is fitted (imu=0: a firmware without one, as before the IMU: HELLO says nothing, IMU is UNKNOWN)
    base: str = ""  # physics=mujoco: the polygon it is set down on, node labels "2,7,9" (default: the first polygon)

    def __post_init__(self):
        if self.watchdog is None:
            valid = outside(self.timescale, *RANGES["timescale"]) is None  # else refused below, by its name
            object.__setattr__(self, "watchdog", float(self.timescale) if valid else 1.0)
        for key, bounds in RANGES.items():
            problem = outside(getattr(self, key), *bounds)
            if problem:
                raise TenslabError(f"sim option {key}={problem}")
        if self.watchdog_action not in ("hold", "release"):
            raise TenslabError(f"sim option watchdog_action={self.watchdog_action!r}: hold or release")
        if self.physics not in ("relax", "mujoco"):
            raise TenslabError(f"sim option physics={self.physics!r}: relax or mujoco")
        if self.base and not all(part.strip().isdigit() for part in self.base.split(",")):
            raise TenslabError(f"sim option base={self.base!r}: node labels separated by commas, e.g. 2,7,9")
        if self.base and self.physics != "mujoco":
            raise TenslabError(f"sim option base={self.base!r}: only with physics=mujoco (the relax twin floats)")
        if self.sensors not in ("all", "none"):
            raise TenslabError(f"sim option sensors={self.sensors!r}: all or none")

    @classmethod
    def from_options(cls, options: dict) -> "SimConfig":
        """From {key: text}; TenslabError naming an unknown key or a bad value."""
        fields = {f.name: f for f in dataclasses.fields(cls)}
        values = {}
        for key, text in options.items():
            if key not in fields:
                raise TenslabError(f"unknown sim option {key!r} (known: {', '.join(fields)})")
            kind = float if fields[key].default is None else type(fields[key].default)
            try:
                if kind is bool:
                    values[key] = str(text).lower() in ("1", "true", "yes", "on")
                else:
                    values[key] = kind(text)
            except ValueError:
                raise TenslabError(f"sim option {key}={text!r}: not a {kind.__name__}") from None
        return cls(**values)


def parse_url(url: str) -> tuple[str, SimConfig]:
    """(robot name or file, SimConfig) of a sim:// URL."""
    parts = urllib.parse.urlsplit(url)
    if parts.scheme.lower() != "sim":
        raise TenslabError(f"{url!r} is not a sim:// URL")
    robot = parts.netloc or parts.path
    if not robot:
        raise TenslabError(f"{url!r}: name a robot, e.g. sim://six-rod?seed=1")
    options = dict(urllib.parse.parse_qsl(parts.query, keep_blank_values=True))
    return robot, SimConfig.from_options(options)
