"""The robot's physical side, shared by every firmware: the plant (docs/firmware.md, "The plant link").

A `Plant` is what a firmware senses and drives: the twin (relax or MuJoCo, sim/twin.py and
sim/plant_twin.py) with its hidden springs and actuator calibration from the seed, the map
from a channel's position in its unit (um, encoder counts) to the actuator's true length,
and the sensors' readings of it: edge lengths, motor currents, the IMU, ground contacts
and the stance history. The jam state (an injected stall) is the plant's too: a jammed
motor makes no progress whatever the firmware drives.

The Python firmware (sim/firmware.py) holds one in-process; sim/plantlink.py serves one
over a Unix socket to the native and AVR firmwares. Positions always come from the
firmware (its own potentiometer or encoder): the plant never decides where an actuator is.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..drivers import protocol
from ..drivers.edges import edge_for
from .config import SimConfig
from .twin import Twin, hidden_parameters


@dataclasses.dataclass(frozen=True)
class Reading:
    """One SENSE: what every sensor reads at once (wire integers, as the protocol carries them)."""

    lengths: list[str]  # um per edge, or "-" where no sensor is fitted
    currents: list[int]  # mA per channel
    jammed: np.ndarray  # [n] bool: channels the plant holds jammed
    imu: list[int] | None  # w x y z (millionths), ax ay az (mm/s^2); None without an IMU
    ground: tuple[str, str] | None  # (gnd, gndh) as STAT carries them; None on the relax twin


class Plant:
    """One simulated robot body. Not thread-safe: callers serialise."""

    def __init__(self, robot, config: SimConfig, channels, t: float = 0.0):
        """channels: the firmware's channel table (sim/firmware.py channel_table): their units."""
        self.robot, self.config, self.channels = robot, config, channels
        self.hidden = hidden_parameters(robot, config.seed)
        # one generator for every noise of this robot (the Python firmware's position sensors
        # draw from it too, so its readings stay what they were before the plant was split out)
        self.rng = np.random.default_rng([config.seed, 7])
        start = robot.geometries.get("neutral_12cm") if robot.edge_kind == "spool" else None
        twin, where = Twin, {}
        if config.physics == "mujoco":  # the MuJoCo plant (tenslab.physics), imported only then
            from .plant_twin import PlantTwin as twin
            where = {"base": [robot.node(int(n)) for n in config.base.split(",")] if config.base else None}
        self.twin = twin(robot, self.hidden, self.rng, length_noise_m=config.noise,
                         current_noise_mA=config.current_noise, start=start, **where)
        true = [self.hidden.calibration(ch) for ch in channels]
        # true d = scale * units + zero (both calibrations are affine in the units)
        self._scale = np.array([c.metres(1.0) - c.metres(0.0) for c in true])
        self._zero = np.array([c.metres(0.0) for c in true])
        self.jam_mask = np.zeros(robot.n_edges, bool)
        self.neutral = neutral_units(robot, channels)
        self.power_on(t, lambda _: self.neutral)

    def power_on(self, t: float, units_at) -> None:
        """Set the robot down at its actuators' positions: relaxing now also compiles the solver
        before any host is waiting (a first compile takes seconds, in which a watchdog would see
        silence); so does the first IMU reading (scipy's rotations load in about a second)."""
        self.advance(t, units_at)
        self.twin.equilibrium(self.true_d(units_at(t)))
        if self.config.imu:
            self.twin.imu(self.true_d(units_at(t)))

    # -- the actuators -----------------------------------------------------------------
    def true_d(self, units) -> np.ndarray:
        """The actuators' true lengths, m, for positions in the channels' units."""
        return self._zero + self._scale * np.asarray(units, float)

    def advance(self, t: float, units_at) -> None:
        """Run the dynamics up to time t (s); units_at(s) gives the positions at time s."""
        self.twin.advance(t, lambda s: self.true_d(units_at(s)))

    def jam(self, channel: int, jammed: bool = True) -> None:
        """Jam (or free) one channel's motor: it makes no progress while jammed."""
        self.jam_mask[channel] = jammed

    # -- the sensors -------------------------------------------------------------------
    def lengths(self, units) -> list[str]:
        """Each edge-length sensor's reading, um ("-" where none is fitted)."""
        if self.config.sensors == "none":
            return [protocol.NO_VALUE] * len(self.channels)
        return [str(int(round(v * 1e6))) for v in self.twin.sensed_lengths(self.true_d(units))]

    def currents(self, units, moving, jammed) -> list[int]:
        """Each motor's current, mA (a spool motor's follows its string's tension)."""
        return [int(round(c)) for c in self.twin.motor_currents(self.true_d(units), np.asarray(moving, bool),
                                                                 np.asarray(jammed, bool))]

    def imu(self, units) -> list[int]:
        """The IMU: quaternion in millionths, specific force in mm/s^2 (the wire's integers)."""
        reading = self.twin.imu(self.true_d(units))
        quaternion = np.round(reading.quaternion * protocol.QUATERNION_SCALE).astype(int)
        force = np.round(reading.specific_force / protocol.ACCELERATION_UNIT).astype(int)
        return [*map(int, quaternion), *map(int, force)]

    def ground(self) -> tuple[str, str] | None:
        """(gnd, gndh) as STAT carries them: the nodes touching the floor and the stance history
        (the MuJoCo plant only; None on the free-floating relax twin)."""
        ground = getattr(self.twin, "ground", None)
        if ground is None:
            return None
        history = ",".join(protocol.mask_to_hex(m) for m in self.twin.stances) or protocol.NO_VALUE
        return protocol.mask_to_hex(ground), f"{self.twin.stance_count}:{history}"

    def sense(self, t: float, moving, units) -> Reading:
        """Everything at once at time t for the positions given (the plant link's SENSE): the
        dynamics advance to t holding these positions since the last call."""
        units = np.asarray(units, float)
        self.advance(t, lambda _: units)
        moving = np.asarray(moving, bool)
        jammed = self.jam_mask & moving
        return Reading(self.lengths(units), self.currents(units, moving, jammed), self.jam_mask.copy(),
                       self.imu(units) if self.config.imu else None, self.ground())


def neutral_units(robot, channels) -> np.ndarray:
    """Where the actuators are at power-on: each edge at its neutral length by the nominal calibration."""
    return np.array([edge_for(ch, limits=(robot.d_min[e], robot.d_max[e])).to_units(robot.d_neutral[e])
                     for e, ch in enumerate(channels)], float)
