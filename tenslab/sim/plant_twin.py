"""The simulated robot on the MuJoCo plant (`sim://six-rod?physics=mujoco`).

`PlantTwin` is `Twin` (sim/twin.py: hidden springs, sensor noise, motor currents from
tension) with the shape read from the plant instead of tenslab's solver: the robot, with
its hidden springs inside the plant's tendons, stands on the floor under its weight
(friction 0.8, rod contact) on its start base (sim option `base=`, else the robot's first
polygon). At power-on it settles there with heavy drag (a person setting it down); from
then on the plant runs dynamically, with no drag beyond the tendons' damping, on the
firmware's clock: `advance(t, true_d)` steps it up to the firmware time t, every STEP_S with
the actuators' true lengths of that moment, so the robot tips and rolls on with its
momentum between readings as a real one does. Each call steps at most CATCH_UP_S of
simulated time (so the firmware never keeps its host waiting long): when the plant costs
more than the clock gives (a loaded machine, a large timescale=) it lags behind, its readings
are of a moment ago, and it catches up while the host polls, following the actuators' true
history; more than MAX_LAG_S behind, it skips ahead in that history (a reading long stale
and steady would look settled to a host waiting for a move).
Which nodes touch the floor is the sim's ground-contact reading (STAT `gnd=`). Between two
readings the twin also keeps the stances it stood in (three or more nodes down, held STAND_S
as `policy roll` counts them: STAT `gndh=`), so a host polling every 50 ms still sees a
stance of 70 ms: rolling over a polygon, the six-rod stands on it about that long.
"""

from __future__ import annotations

import collections

import numpy as np

from ..errors import TenslabError
from ..physics import Plant, PlantOptions
from ..physics.plant import TOUCH_M
from ..physics.rolling import STAND_S, plant_neutral
from ..physics.statics import STATICS_DRAG_PER_KG, plant_batch
from ..relax.scene import ground_frame
from .twin import Twin

FRICTION = 0.8
FORCE_TOL = 1e-3  # N: rest at power-on (the sensors' noise is ~1 mm, i.e. ~0.6 N of tension)
BOOT_S = 5.0  # simulated seconds to come to rest at power-on (with heavy drag)
SPEED_TOL = 1e-4  # m/s: rest at power-on (0.1 mm in a second, far below the sensors' noise)
STEP_S = 0.01  # s: the actuation is updated this often while the plant catches up (policy roll's SAMPLE_S)
MAX_LAG_S = 0.3  # s: a plant further behind the firmware's clock skips ahead (a steady stale reading would look settled)
CATCH_UP_S = 0.02  # simulated seconds one call steps at most (~20 ms of wall time on a loaded core)
STANCES_KEPT = 8  # stances STAT gndh= lists (a host polling every 50 ms reads one or two between polls)

class PlantTwin(Twin):
    def __init__(self, robot, hidden, rng, *, start=None, base=None, **noise):
        super().__init__(robot, hidden, rng, start=start, **noise)
        true = self.true_robot
        neutral = plant_neutral(true, true.d_neutral, start)
        base = tuple(base) if base else next(iter(robot.polygons.values()))[0]
        known = {frozenset(p) for group in robot.polygons.values() for p in group}
        if frozenset(base) not in known:
            names = ",".join(str(robot.label(n)) for n in base)
            raise TenslabError(f"sim option base={names}: not a polygon of {robot.name!r} (robot numbering)")
        self.start_base = base
        rotation, origin = ground_frame(neutral, base)
        standing = (neutral - origin) @ rotation + [0.0, 0.0, true.rod_radius + 1e-4]
        options = PlantOptions(friction=FRICTION, drag=STATICS_DRAG_PER_KG * true.rod_mass)
        self.plant = Plant(true, true.d_neutral, options, standing)
        self._booted = False
        self._clock = None  # firmware time at which the plant's time was 0 (set at the first call after booting)
        self._read_at = None  # plant time of the cached reading
        self._history: collections.deque = collections.deque()  # (firmware t, true lengths) not yet simulated
        self.stances: collections.deque = collections.deque(maxlen=STANCES_KEPT)  # [N] bool masks, oldest first
        self.stance_count = 0  # stances counted since power-on (the newest in `stances` is this one)
        self._down, self._down_since = None, 0.0  # the nodes down now (3 or more), since when (plant time)

    def advance(self, t: float, true_d) -> None:
        """Step the plant to firmware time t; true_d(t) gives the actuators' true lengths then."""
        plant = self.plant
        if not self._booted:  # power-on: set down on the start base, at rest, then no drag
            plant.set_actuation(true_d(t))
            plant.settle(BOOT_S, force_tol=FORCE_TOL, speed_tol=SPEED_TOL)
            plant.model.dof_damping[:] = 0.0
            self._booted = True
            self.start_centre = plant.centre_of_mass  # where it was set down: the truth a travel estimate is checked against
            self._note_stance()
            return
        if self._clock is None:  # the first call after power-on: setting it down took no robot time
            self._clock = t - plant.time
        # the actuators' history since the plant's present (piecewise linear between calls, as
        # Motion is between commands, which always arrive through a call)
        self._history.append((t, true_d(t)))
        lag = t - self._clock - plant.time
        if lag > MAX_LAG_S:  # never readings staler than this: skip ahead in the actuators' history
            self._clock += lag - MAX_LAG_S
        end = min(t - self._clock, plant.time + CATCH_UP_S)
        while end - plant.time > 1e-9:
            plant.set_actuation(self._actuation(self._clock + plant.time))
            plant.step(min(STEP_S, end - plant.time))
            self._note_stance()
        while len(self._history) > 1 and self._history[1][0] <= self._clock + plant.time:
            self._history.popleft()

    def _note_stance(self) -> None:
        """Count the nodes down as a stance once they have stayed down STAND_S (shorter: chatter)."""
        down = self.ground
        if down.sum() < 3:
            self._down = None
            return
        if self._down is None or not np.array_equal(down, self._down):
            self._down, self._down_since = down, self.plant.time
        counted = self.stances and np.array_equal(self.stances[-1], down)
        if not counted and self.plant.time - self._down_since >= STAND_S - 1e-9:
            self.stances.append(down)
            self.stance_count += 1

    def _actuation(self, t: float) -> np.ndarray:
        """True lengths at firmware time t, interpolated in the recorded history."""
        times = np.array([h[0] for h in self._history])
        k = int(np.clip(np.searchsorted(times, t), 1, len(times) - 1)) if len(times) > 1 else 0
        (ta, da), (tb, db) = self._history[max(k - 1, 0)], self._history[k]
        share = 0.0 if tb <= ta else float(np.clip((t - ta) / (tb - ta), 0.0, 1.0))
        return da + share * (db - da)

    def equilibrium(self, d_true: np.ndarray):
        """The plant's present state as a RelaxResult (the firmware advanced it to now)."""
        if not self._booted:
            raise TenslabError("the plant twin is read before the firmware powered it on")
        if self._read_at != self.plant.time:
            at_rest = self.plant.speed < SPEED_TOL and self.plant.residual < FORCE_TOL
            self._result = plant_batch(self.plant, at_rest, FORCE_TOL, 0.0)[0]
            self._read_at = self.plant.time
            self.relaxations += 1
        return self._result

    def imu(self, d_true: np.ndarray):
        """The IMU read from the plant (sim/imu.py): its nodes' rotation and its centre of mass's acceleration."""
        from .imu import imu_reading
        self.equilibrium(d_true)
        return imu_reading(self.robot, self.plant.positions, self.plant.acceleration)

    @property
    def ground(self) -> np.ndarray:
        """[N] bool: the nodes touching the floor (the rod end within TOUCH_M of it)."""
        return self.plant.heights < TOUCH_M

    @property
    def base(self) -> tuple[int, ...] | None:
        """Node indices of the polygon the robot stands on (from the plant's contacts)."""
        return self.plant.base()
