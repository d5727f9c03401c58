"""What the executor needs of a robot, on top of the drivers' `RobotDriver` (tenslab.drivers).

The executor only ever commands an actuation, reads the sensors, and puts the robot in its
safe state; this module adapts the robot-level driver to exactly that, in SI units and the
robot model's edge order.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np


@dataclasses.dataclass
class Reading:
    """One reading of the robot's sensors; NaN where an edge has no sensor."""

    t: float  # host clock (time.monotonic), s
    lengths: np.ndarray  # [E] node-to-node edge lengths, m
    actuator: np.ndarray | None = None  # [E] actuator / string lengths, m
    tension: np.ndarray | None = None  # [E] N, if the firmware estimates it
    moving: bool | None = None  # the firmware's own "still ramping" flag, if it has one


class DriverRobot:
    """A robot reached through tenslab.drivers (any pyserial URL: sim://, socket://, /dev/tty...)."""

    def __init__(self, driver, robot):
        self.driver, self.robot = driver, robot

    @classmethod
    def open(cls, url: str, robot) -> "DriverRobot":
        from ..drivers import RobotDriver
        return cls(RobotDriver.open(url, robot), robot)

    @property
    def info(self) -> dict:
        """The firmware's handshake (protocol version, robot type, channels, limits)."""
        return dict(getattr(self.driver, "info", {}) or {})

    def prepare(self) -> None:
        """Clear a latched emergency stop left by an earlier, interrupted attempt of the run."""
        self.driver.clear_estop()

    def command(self, d: np.ndarray, ramp_speed: float) -> None:
        self.driver.command(np.asarray(d, dtype=float), ramp_speed=ramp_speed)

    def read(self) -> Reading:
        m = self.driver.measure()
        return Reading(t=time.monotonic(), lengths=_array(_get(m, "lengths")),
                       actuator=_maybe(_get(m, "positions", "actuator")), tension=_maybe(_get(m, "tensions")),
                       moving=_get(m, "moving"))

    def safe_state(self) -> str:
        """Emergency stop: the firmware halts every actuator and refuses motion until cleared."""
        self.driver.estop()
        return "emergency stop latched (actuators halted; cleared when the run is resumed)"

    def stats(self) -> dict:
        stats = getattr(self.driver, "stats", None)
        if stats is None and hasattr(self.driver, "link"):
            stats = self.driver.link.stats
        return dataclasses.asdict(stats) if dataclasses.is_dataclass(stats) else dict(stats or {})

    def close(self) -> None:
        self.driver.close()


def _get(obj, *names):
    for name in names:
        if isinstance(obj, dict) and name in obj:
            return obj[name]
        if hasattr(obj, name):
            return getattr(obj, name)
    return None


def _array(values) -> np.ndarray:
    return np.asarray(values, dtype=float)


def _maybe(values):
    return None if values is None else _array(values)
