"""The simulated robot on the MuJoCo plant (`sim://six-rod?physics=mujoco`).

`PlantTwin` is `Twin` (sim/twin.py: hidden springs, sensor noise, motor currents from
tension) with the shape read from the plant instead of tenslab's solver: the robot, with
its hidden springs inside the plant's tendons, stands on the floor under its weight
(friction 0.8, rod contact), first on the robot's first polygon. Each reading advances the
plant, with heavy drag, by at most READING_S towards its rest at the actuators' present
true lengths (so a reading never keeps the firmware from its host for long, and a robot
takes its time to settle, as a real one does; a fast step with momentum is `tenslab
policy roll`). So a run on this twin measures the robot standing under gravity against
whichever prediction scene the experiment chose.
"""

from __future__ import annotations

import time

import numpy as np

from ..physics import Plant, PlantOptions
from ..physics.rolling import plant_neutral
from ..physics.statics import STATICS_DRAG_PER_KG, plant_batch
from ..relax.scene import ground_frame
from .twin import Twin

FRICTION = 0.8
FORCE_TOL = 1e-3  # N: rest, for a reading (the sensors' noise is ~1 mm, i.e. ~0.6 N of tension)
READING_S = 0.1  # simulated seconds a reading advances the plant at most (a few ms of wall time)
BOOT_S = 5.0  # simulated seconds to come to rest at power-on
SPEED_TOL = 1e-4  # m/s: rest, for a reading (0.1 mm in a second, far below the sensors' noise)


class PlantTwin(Twin):
    def __init__(self, robot, hidden, rng, *, start=None, **noise):
        super().__init__(robot, hidden, rng, start=start, **noise)
        true = self.true_robot
        neutral = plant_neutral(true, true.d_neutral, start)
        base = next(iter(robot.polygons.values()))[0]
        rotation, origin = ground_frame(neutral, base)
        standing = (neutral - origin) @ rotation + [0.0, 0.0, true.rod_radius + 1e-4]
        options = PlantOptions(friction=FRICTION, drag=STATICS_DRAG_PER_KG * true.rod_mass)
        self.plant = Plant(true, true.d_neutral, options, standing)
        self._settled = False

    def equilibrium(self, d_true: np.ndarray):
        """The plant's rest at true lengths d_true as a RelaxResult (cached while d_true holds)."""
        d_true = np.asarray(d_true, float)
        changed = self._d is None or not np.array_equal(d_true, self._d)
        if changed or not self._settled:
            t0 = time.perf_counter()
            self.plant.set_actuation(d_true)
            budget = BOOT_S if self._d is None else READING_S
            self._settled = self.plant.settle(budget, force_tol=FORCE_TOL, speed_tol=SPEED_TOL)
            self.relaxations += changed
            self._d = d_true.copy()
            self._result = plant_batch(self.plant, self._settled, FORCE_TOL, time.perf_counter() - t0)[0]
        return self._result

    def imu(self, d_true: np.ndarray):
        """The IMU read from the plant (sim/imu.py): its nodes' rotation and its centre of mass's acceleration."""
        from .imu import imu_reading
        self.equilibrium(d_true)
        return imu_reading(self.robot, self.plant.positions, self.plant.acceleration)

    @property
    def base(self) -> tuple[int, ...] | None:
        """Node indices of the polygon the robot stands on (from the plant's contacts)."""
        return self.plant.base()
