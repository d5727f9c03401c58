"""The simulated robot's physics: hidden "true" parameters and the relaxed shape they give.

`hidden_parameters(robot, seed)` is a pure function of the robot and the seed, so a
calibration test can compare its fit with the truth:

* every spring's k deviates from nominal by up to +-5 %, its l0 by up to +-2 mm;
* every actuator's zero is off by up to +-2 mm (true d = nominal d + offset);
* spool radii deviate by up to +-1 %, the motor-current constant (mA per N) by +-5 %, the
  current at zero tension by +-5 mA.

`Twin` relaxes the robot with tenslab's own solver (quasi-static: each reading is the
equilibrium at the actuators' present true lengths, warm-started from the previous one;
it relaxes only when the lengths changed) and adds sensor noise from a seeded generator.
"""

from __future__ import annotations

import dataclasses
import math
import zlib

import numpy as np

from ..drivers.edges import (
    NOMINAL_CURRENT_OFFSET_MA,
    NOMINAL_NEWTON_PER_MA,
    NOMINAL_SPOOL_RADIUS_M,
    ChannelInfo,
    LinearCalibration,
    SpoolCalibration,
)
from ..relax import relax
from ..relax.scene import FORM_FINDING, with_rod_contact

K_REL = 0.05
L0_ABS = 0.002
OFFSET_ABS = 0.002
RADIUS_REL = 0.01
CURRENT_REL = 0.05
CURRENT_OFFSET_ABS = 5.0

# Motor current beyond what holding the tension takes (mA): the friction of a moving motor,
# and a motor driving against a jam.
MOVING_EXTRA_MA = 30.0
STALL_EXTRA_MA = 400.0
LINEAR_IDLE_MA = 30.0
LINEAR_MOVING_MA = 250.0


@dataclasses.dataclass(frozen=True, eq=False)
class HiddenParameters:
    """The truth a calibration should find, per edge e (and spring s). SI units, currents in mA."""

    seed: int
    spring_k: np.ndarray  # [E, S] N/m
    spring_l0: np.ndarray  # [E, S] m
    d_offset: np.ndarray  # [E] m: true d - what the nominal calibration says
    spool_radius: np.ndarray  # [E] m (NaN on linear-actuator edges)
    newton_per_mA: np.ndarray  # [E] tension per mA of motor current above the offset (spool)
    current_offset_mA: np.ndarray  # [E] motor current at zero tension (spool)

    def calibration(self, channel: ChannelInfo):
        """The true calibration of a channel: what a perfect calibration would find."""
        e = channel.index
        if channel.kind == "lin":
            return LinearCalibration(metres_per_unit=1e-6, offset_m=float(self.d_offset[e]))
        return SpoolCalibration(radius_m=float(self.spool_radius[e]), zero_m=channel.zero_m + float(self.d_offset[e]),
                                counts_per_rev=channel.counts_per_rev, newton_per_mA=float(self.newton_per_mA[e]),
                                current_offset_mA=float(self.current_offset_mA[e]))


def hidden_parameters(robot, seed: int) -> HiddenParameters:
    """Seeded deviations from the robot's nominal springs and actuators (see module docstring)."""
    rng = np.random.default_rng([int(seed), zlib.crc32(robot.name.encode())])
    shape = robot.spring_k.shape
    n = robot.n_edges
    spool = robot.edge_kind == "spool"
    return HiddenParameters(
        seed=int(seed),
        spring_k=robot.spring_k * (1.0 + rng.uniform(-K_REL, K_REL, shape)),
        spring_l0=robot.spring_l0 + rng.uniform(-L0_ABS, L0_ABS, shape),
        d_offset=rng.uniform(-OFFSET_ABS, OFFSET_ABS, n),
        spool_radius=(NOMINAL_SPOOL_RADIUS_M * (1.0 + rng.uniform(-RADIUS_REL, RADIUS_REL, n)) if spool
                      else np.full(n, math.nan)),
        newton_per_mA=NOMINAL_NEWTON_PER_MA * (1.0 + rng.uniform(-CURRENT_REL, CURRENT_REL, n)),
        current_offset_mA=NOMINAL_CURRENT_OFFSET_MA + rng.uniform(-CURRENT_OFFSET_ABS, CURRENT_OFFSET_ABS, n),
    )


class Twin:
    """The robot's true shape for true actuator lengths, and what its sensors read of it."""

    def __init__(self, robot, hidden: HiddenParameters, rng: np.random.Generator, *,
                 length_noise_m: float = 1e-3, current_noise_mA: float = 2.0, start=None):
        self.robot, self.hidden, self.rng = robot, hidden, rng
        self.true_robot = robot.with_springs(hidden.spring_k, hidden.spring_l0, name_suffix=" (true springs)")
        # the simulated robot's rods cannot pass through each other where the robot's would (the twelve-rod)
        self.scene = with_rod_contact(FORM_FINDING, robot)
        self.length_noise_m, self.current_noise_mA = length_noise_m, current_noise_mA
        self._x = robot.initial_positions if start is None else start
        self._d: np.ndarray | None = None
        self._result = None
        self.relaxations = 0
        self.unconverged = 0

    def advance(self, t: float, true_d) -> None:
        """Nothing happens between readings: the relax twin is quasi-static (see PlantTwin)."""

    def equilibrium(self, d_true: np.ndarray):
        """The RelaxResult for true lengths d_true (cached while d_true does not change)."""
        d_true = np.asarray(d_true, float)
        if self._d is None or not np.array_equal(d_true, self._d):
            result = relax(self.true_robot, d_true, self._x, scene=self.scene)[0]
            self.relaxations += 1
            if result.converged:
                self._x = result.positions  # warm start the next relaxation
            else:
                self.unconverged += 1
            self._d, self._result = d_true.copy(), result
        return self._result

    @property
    def standing_base(self) -> tuple[int, ...]:
        """The polygon the robot stands on: its first (the plant twin starts on it too)."""
        return next(iter(self.robot.polygons.values()))[0]

    def imu(self, d_true: np.ndarray):
        """The IMU's static reading (sim/imu.py): the relaxed shape standing on its base, at rest."""
        from .imu import standing_reading
        return standing_reading(self.robot, self.equilibrium(d_true).positions, self.standing_base)

    def sensed_lengths(self, d_true: np.ndarray) -> np.ndarray:
        """Node-to-node edge lengths as the edge-length sensors read them, m."""
        lengths = self.equilibrium(d_true).lengths
        return lengths + self.rng.normal(0.0, self.length_noise_m, lengths.shape)

    def motor_currents(self, d_true: np.ndarray, moving: np.ndarray, jammed: np.ndarray) -> np.ndarray:
        """Motor current of every channel, mA: a spool motor's follows its string's tension."""
        n = self.robot.n_edges
        if self.robot.edge_kind == "spool":
            tension = self.equilibrium(d_true).tensions
            current = self.hidden.current_offset_mA + tension / self.hidden.newton_per_mA
            current = current + MOVING_EXTRA_MA * moving + STALL_EXTRA_MA * jammed
        else:  # a lead screw holds its load without current
            current = LINEAR_IDLE_MA + LINEAR_MOVING_MA * (moving | jammed)
        return np.maximum(current + self.rng.normal(0.0, self.current_noise_mA, n), 0.0)
