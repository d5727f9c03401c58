"""What the executor needs of a robot, on top of the drivers' `RobotDriver` (tenslab.drivers).

The executor only ever commands an actuation, reads the sensors, and puts the robot in its
safe state; this module adapts the robot-level driver to exactly that, in SI units and the
robot model's edge order.
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass
class Reading:
    """One reading of the robot's sensors; NaN where an edge has no sensor."""

    lengths: np.ndarray  # [E] node-to-node edge lengths, m
    actuator: np.ndarray | None = None  # [E] actuator / string lengths, m
    tension: np.ndarray | None = None  # [E] N, if the firmware estimates it
    moving: bool | None = None  # the firmware's own "still moving" flag, if it has one


class DriverRobot:
    """A robot reached through tenslab.drivers (any pyserial URL: sim://, socket://, /dev/tty...)."""

    def __init__(self, driver):
        self.driver = driver

    @classmethod
    def open(cls, url: str, robot) -> "DriverRobot":
        from ..drivers import connect
        return cls(connect(url, robot))

    @property
    def info(self) -> dict:
        """The firmware's handshake (protocol version, robot type, serial, channels, limits)."""
        info = self.driver.handshake.as_dict()
        channels = info.pop("channels")
        return info | {"n_channels": len(channels)}

    def prepare(self, resumed: bool) -> None:
        """Resuming: clear the emergency stop the interrupted attempt latched to leave the robot safe.

        A new run clears nothing: a latch someone else set (an e-stop pressed) refuses the
        first command, and the run stops saying so.
        """
        if resumed and self.driver.status().latches:
            self.driver.clear()

    def check(self, d: np.ndarray) -> None:
        """LengthOutOfRange if the driver would refuse d (its calibrated ranges); sends nothing."""
        self.driver.units(np.asarray(d, dtype=float))

    def command(self, d: np.ndarray, ramp_speed: float) -> None:
        """Ramp to d (the driver checks every limit first); the executor's settle loop waits."""
        self.driver.command(np.asarray(d, dtype=float), ramp_speed=ramp_speed, wait=False)

    def read(self) -> Reading:
        from ..drivers import DriverError
        m = self.driver.measure()
        if m.status.latches or m.status.faults.any():  # an e-stop, a watchdog trip or a stall
            raise DriverError(self.driver._latch_message(m.status))
        return Reading(lengths=m.edge_lengths, actuator=m.d, tension=m.tensions,
                       moving=bool(m.status.moving.any()))

    def safe_state(self) -> str:
        """Emergency stop: the firmware halts every actuator and refuses motion until cleared."""
        self.driver.estop()
        return "emergency stop latched (actuators halted; --resume clears it)"

    def stats(self) -> dict:
        return dataclasses.asdict(self.driver.link.stats)

    def close(self) -> None:
        self.driver.close()
