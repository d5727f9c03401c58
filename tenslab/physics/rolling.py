"""Dynamic step prediction: a policy's step simulated on the plant (`tenslab policy roll`).

The robot's neutral shape (the plant's own zero-gravity rest shape, with rod contact) is
set on the start base on the floor, lets its weight settle, then the actuation is ramped
linearly from the neutral to the policy over `ramp_s` (the actuators' finite speed) and held
for `settle_s`. Every SAMPLE_S the polygon standing on the floor is noted: the sequence of
bases touched, where it comes to rest, and the distance its centre of mass travelled. Unlike
the quasi-static landing (tenslab.policies.stepping) momentum can carry it on over a side.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from ..errors import TenslabError
from ..relax.scene import ground_frame
from .model import PlantOptions
from .plant import TOUCH_M, Plant
from .statics import rest_shape, statics_options

DEFAULT_FRICTION = 0.8
DEFAULT_RAMP_S = 5.0  # s, PLANT.md's ramp; docs/rolling.md compares 1 s
DEFAULT_SETTLE_S = 4.0  # s after the ramp
DROP_S = 0.5  # s standing at the neutral before the ramp starts
SAMPLE_S = 0.01  # s between readings of the base
FRAME_S = 0.05  # s between kept frames (for pictures)
STAND_S = 0.05  # s a stance must last to count as a base stood on (shorter: chatter while balancing on a side;
#                 rolling over a polygon, the six-rod stands on it ~70 ms)
REST_HOLD_S = 1.0  # s on the same base at the end: at rest (an elastic sway may go on, ~1 cm/s)


@dataclasses.dataclass(frozen=True)
class RollSettings:
    """How a step is simulated: `tenslab policy roll`'s options, an experiment's `[scene]` keys
    with `scene.model = "dynamic"` (docs/experiment-format.md)."""

    friction: float = DEFAULT_FRICTION
    ramp_s: float = DEFAULT_RAMP_S
    settle_s: float = DEFAULT_SETTLE_S
    recover_s: float | None = None
    rod_contact: bool = True

    def roll(self, policy, base=None, progress=None) -> "Roll":
        """`policy` simulated from `base` (default: the policy's) with these settings."""
        return roll(policy, base, self.friction, self.ramp_s, self.settle_s, PlantOptions(rod_contact=self.rod_contact),
                    progress=progress, recover_s=self.recover_s)

    def record(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass
class Roll:
    """A simulated step. Polygons are node-index tuples; SI units."""

    start_base: tuple[int, ...]
    bases: list[tuple[int, ...]]  # distinct polygons stood on, in order, the start base first
    rest_base: tuple[int, ...] | None  # the polygon stood on at the end (None: rocking on a side, rolling)
    at_rest: bool  # on rest_base for the last REST_HOLD_S
    final_contact: tuple[int, ...]  # nodes touching the floor at the end
    distance_m: float  # horizontal travel of the centre of mass from the start of the ramp
    sim_seconds: float
    wall_seconds: float
    max_tension_N: float
    frame_times: np.ndarray  # [F] s
    frames: np.ndarray  # [F, N, 3] node positions, world frame, m
    tip_s: float | None = None  # s from the start of the ramp to its leaving the start base (None: it never did)

    @property
    def rolls(self) -> int:
        return len(self.bases) - 1

    def summary(self, robot, label) -> dict:
        """What a person reads of the roll (`policy roll --json`, an experiment's dynamic
        landing): polygons as `label(nodes)` gives them (e.g. in a numbering), SI units."""
        return {"start_base": label(self.start_base), "bases": [label(b) for b in self.bases],
                "base_kinds": [robot.polygon_type(b) for b in self.bases],
                "rest_base": None if self.rest_base is None else label(self.rest_base), "at_rest": self.at_rest,
                "rolls": self.rolls, "final_contact": label(self.final_contact), "distance_m": self.distance_m,
                "sim_seconds": self.sim_seconds, "wall_seconds": self.wall_seconds,
                "max_tension_N": self.max_tension_N, "tip_s": self.tip_s}

    def lands_on(self, polygon) -> bool:
        """Is it at rest on `polygon` (node indices) at the end?"""
        return self.at_rest and self.rest_base is not None and set(self.rest_base) == set(polygon)


def check_roll_inputs(friction: float, ramp_s: float, settle_s: float) -> None:
    for value, name, ok in ((friction, "--friction", friction >= 0), (ramp_s, "--ramp-s", ramp_s > 0),
                            (settle_s, "--settle-s", settle_s >= 0)):
        if not (np.isfinite(value) and ok):
            rule = ">= 0" if name != "--ramp-s" else "> 0 s"
            raise TenslabError(f"{name} must be {rule}, got {value!r}")


def plant_neutral(robot, d_neutral, preferred=None, rod_contact=True) -> np.ndarray:
    """The plant's zero-gravity rest shape at the neutral (with rod contact unless off), relaxed
    from the first geometry whose rods are apart: `preferred`, then the robot's own geometries."""
    candidates = ([preferred] if preferred is not None else []) + list(robot.geometries.values())
    problems = []
    for x0 in candidates:
        try:
            batch = rest_shape(robot, d_neutral, x0, statics_options(robot, rod_contact=rod_contact), tol=1e-5)
        except TenslabError as exc:  # rods intersect there
            problems.append(str(exc))
            continue
        return batch.positions[0]
    raise TenslabError(f"no start geometry of {robot.name!r} has its rods apart: {problems[0]}")


def roll(policy, base=None, friction=DEFAULT_FRICTION, ramp_s=DEFAULT_RAMP_S, settle_s=DEFAULT_SETTLE_S,
         options: PlantOptions | None = None, neutral_positions=None, progress=None,
         recover_s: float | None = None) -> Roll:
    """Simulate `policy` from `base` (node indices; default the policy's base). `options`
    overrides the plant (time step, integrator, ...); its friction is replaced by `friction`.
    progress: called with the simulated seconds done after every FRAME_S. recover_s: a recovery
    stage (PAPER.md "Steps"): as soon as it leaves the start base (it tips: fewer than three
    nodes on the floor, or another face held STAND_S), the actuation goes
    back linearly to the neutral over recover_s seconds (recovering on landing is too late:
    the momentum carries it on, docs/rolling.md)."""
    check_roll_inputs(friction, ramp_s, settle_s)
    if recover_s is not None and not (np.isfinite(recover_s) and recover_s > 0):
        raise TenslabError(f"--recover-s must be > 0 s, got {recover_s!r}")
    robot = policy.robot
    base = tuple(base if base is not None else policy.base)
    t0 = time.perf_counter()
    options = dataclasses.replace(options or PlantOptions(), friction=float(friction), gravity=True, floor=True)
    neutral = neutral_positions if neutral_positions is not None else \
        plant_neutral(robot, policy.neutral_d, policy.start_positions, options.rod_contact)
    rotation, origin = ground_frame(neutral, base)
    standing = (neutral - origin) @ rotation + [0.0, 0.0, robot.rod_radius + 1e-4]
    plant = Plant(robot, policy.neutral_d, options, standing)
    plant.step(DROP_S)
    start_com = plant.centre_of_mass
    bases, times, frames, max_tension = [base], [], [], 0.0
    stance, since = base, plant.time  # what it stands on now, and since when
    end = plant.time + ramp_s + settle_s
    ramp_start, recovery = plant.time, None  # recovery: (start time, actuation then)
    tip = None  # s from the ramp's start when it left the start base
    while plant.time < end - 1e-9:
        if recovery is None:
            share = min(1.0, (plant.time - ramp_start) / ramp_s)
            plant.set_actuation(policy.neutral_d + share * (policy.d - policy.neutral_d))
        else:
            share = min(1.0, (plant.time - recovery[0]) / recover_s)
            plant.set_actuation(recovery[1] + share * (policy.neutral_d - recovery[1]))
        plant.step(SAMPLE_S)
        if not np.isfinite(plant.data.qpos).all():
            raise TenslabError(f"the plant blew up at t = {plant.time:.3f} s (time step "
                               f"{options.timestep:g} s too large for {robot.name}?)")
        max_tension = max(max_tension, float(plant.tensions.max()))
        now = plant.base()
        if _key(now) != _key(stance):
            stance, since = now, plant.time
        held = plant.time - since >= STAND_S - 1e-9
        tipping = now is None or (held and _key(stance) != _key(base))  # on a side, or on another face
        if tipping and tip is None:  # on a side now, or since `since` on another face
            tip = (plant.time if now is None else since) - ramp_start
        if recover_s is not None and recovery is None and tipping:
            recovery = (plant.time, plant.d.copy())
        if stance is not None and held and _key(stance) != _key(bases[-1]):
            bases.append(tuple(stance))
        if not times or plant.time - times[-1] >= FRAME_S - 1e-9:
            times.append(plant.time)
            frames.append(plant.positions)
            if progress:
                progress(plant.time - ramp_start)
    travel = plant.centre_of_mass - start_com
    rest = stance if stance is not None and plant.time - since >= STAND_S - 1e-9 else None
    return Roll(start_base=base, bases=bases, rest_base=rest, at_rest=rest is not None and plant.time - since >= REST_HOLD_S,
                final_contact=tuple(int(n) for n in np.flatnonzero(plant.heights < TOUCH_M)),
                distance_m=float(np.hypot(travel[0], travel[1])), sim_seconds=plant.time,
                wall_seconds=time.perf_counter() - t0, max_tension_N=max_tension,
                frame_times=np.array(times), frames=np.array(frames), tip_s=None if tip is None else round(float(tip), 4))


def _key(stance):
    return None if stance is None else frozenset(stance)
