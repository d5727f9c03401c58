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

from ..checks import outside
from ..errors import TenslabError
from ..relax.scene import ground_frame
from .model import PlantOptions
from .plant import TOUCH_M, Plant, polygon_table, stance
from .statics import rest_shape, statics_options

DEFAULT_FRICTION = 0.8
DEFAULT_RAMP_S = 5.0  # s, the outside model's ramp; docs/rolling.md compares 1 s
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


# The physical range of a roll's settings (inclusive): a ramp of at least one plant step, at
# most 10 simulated minutes (a ramp of 1e9 s would simulate for days). (low, high, unit).
ROLL_RANGES = {"--friction": (0.0, 10.0, ""), "--ramp-s": (0.01, 600.0, "s"), "--settle-s": (0.0, 600.0, "s"),
               "--recover-s": (0.01, 600.0, "s")}


def check_roll_inputs(friction: float, ramp_s: float, settle_s: float, recover_s: float | None = None) -> None:
    values = {"--friction": friction, "--ramp-s": ramp_s, "--settle-s": settle_s, "--recover-s": recover_s}
    for name, value in values.items():
        problem = None if value is None else outside(value, *ROLL_RANGES[name])
        if problem:
            raise TenslabError(f"{name} {problem}")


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
    stage (docs/paper.md "Steps"): as soon as it leaves the start base (it tips: fewer than three
    nodes on the floor, or another face held STAND_S), the actuation goes
    back linearly to the neutral over recover_s seconds (recovering on landing is too late:
    the momentum carries it on, docs/rolling.md)."""
    t0 = time.perf_counter()
    plant, base, options = _dropped(policy, base, friction, ramp_s, settle_s, options, neutral_positions, recover_s)
    track = _Track(policy, base, plant.time, ramp_s, settle_s, recover_s, plant.centre_of_mass)
    while not track.done(plant.time):
        plant.set_actuation(track.actuation(plant.time, plant.d))
        plant.step(SAMPLE_S)
        if not np.isfinite(plant.data.qpos).all():
            raise TenslabError(f"the plant blew up at t = {plant.time:.3f} s (time step "
                               f"{options.timestep:g} s too large for {policy.robot.name}?)")
        if track.sample(plant.time, plant.base(), float(plant.tensions.max()), plant.positions, plant.d) and progress:
            progress(plant.time - track.ramp_start)
    return track.result(plant.time, plant.heights, plant.centre_of_mass, time.perf_counter() - t0)


def _dropped(policy, base, friction, ramp_s, settle_s, options, neutral_positions, recover_s):
    """The plant with the policy's neutral shape set on `base`, DROP_S after being set down."""
    check_roll_inputs(friction, ramp_s, settle_s, recover_s)
    robot = policy.robot
    base = tuple(base if base is not None else policy.base)
    options = dataclasses.replace(options or PlantOptions(), friction=float(friction), gravity=True, floor=True)
    neutral = neutral_positions if neutral_positions is not None else \
        plant_neutral(robot, policy.neutral_d, policy.start_positions, options.rod_contact)
    rotation, origin = ground_frame(neutral, base)
    standing = (neutral - origin) @ rotation + [0.0, 0.0, robot.rod_radius + 1e-4]
    plant = Plant(robot, policy.neutral_d, options, standing)
    plant.step(DROP_S)
    return plant, base, options


class _Track:
    """One roll's schedule (the ramp, a recovery) and what it reads every SAMPLE_S: the stances
    held, the tip, the largest tension, frames. `roll` and `roll_batch` share it, so a batch
    reads each simulation exactly as a roll on its own does."""

    def __init__(self, policy, base, t, ramp_s, settle_s, recover_s, start_com, stop_at_rest=False):
        self.policy, self.base, self.ramp_s, self.recover_s = policy, base, ramp_s, recover_s
        self.start_com = start_com
        self.bases, self.times, self.frames, self.max_tension = [base], [], [], 0.0
        self.stance, self.since = base, t  # what it stands on now, and since when
        self.ramp_start, self.end = t, t + ramp_s + settle_s
        self.recovery = None  # (start time, actuation then)
        self.tip = None  # s from the ramp's start when it left the start base
        self.stop_at_rest, self.stopped = stop_at_rest, False

    def done(self, t) -> bool:
        return self.stopped or t >= self.end - 1e-9

    def actuation(self, t, d_now) -> np.ndarray:
        pol = self.policy
        if self.recovery is None:
            share = min(1.0, (t - self.ramp_start) / self.ramp_s)
            return pol.neutral_d + share * (pol.d - pol.neutral_d)
        share = min(1.0, (t - self.recovery[0]) / self.recover_s)
        return self.recovery[1] + share * (pol.neutral_d - self.recovery[1])

    def sample(self, t, now, max_tension, positions, d_now) -> bool:
        """Note the reading at time t (stance `now`); True when a frame was kept."""
        self.max_tension = max(self.max_tension, max_tension)
        if _key(now) != _key(self.stance):
            self.stance, self.since = now, t
        held = t - self.since >= STAND_S - 1e-9
        tipping = now is None or (held and _key(self.stance) != _key(self.base))  # on a side, or on another face
        if tipping and self.tip is None:  # on a side now, or since `since` on another face
            self.tip = (t if now is None else self.since) - self.ramp_start
        if self.recover_s is not None and self.recovery is None and tipping:
            self.recovery = (t, np.array(d_now, dtype=float))
        if self.stance is not None and held and _key(self.stance) != _key(self.bases[-1]):
            self.bases.append(tuple(self.stance))
        if self.stop_at_rest and self._settled(t):
            self.stopped = True
        if not self.times or t - self.times[-1] >= FRAME_S - 1e-9:
            self.times.append(t)
            self.frames.append(positions)
            return True
        return False

    def _settled(self, t) -> bool:
        """At rest for good: the actuation holds still (the ramp and any recovery are over) and
        it has stood on one polygon for REST_HOLD_S since then."""
        still_from = self.ramp_start + self.ramp_s if self.recovery is None else self.recovery[0] + self.recover_s
        if self.recover_s is not None and self.recovery is None:
            still_from = max(still_from, self.end)  # a recovery may still come
        return self.stance is not None and t - max(self.since, still_from) >= REST_HOLD_S - 1e-9

    def result(self, t, heights, com, wall) -> Roll:
        travel = com - self.start_com
        held = self.stance is not None and t - self.since >= STAND_S - 1e-9
        rest = self.stance if held else None
        return Roll(start_base=self.base, bases=self.bases, rest_base=rest,
                    at_rest=bool(rest is not None and t - self.since >= REST_HOLD_S - (1e-9 if self.stopped else 0.0)),
                    final_contact=tuple(int(n) for n in np.flatnonzero(heights < TOUCH_M)),
                    distance_m=float(np.hypot(travel[0], travel[1])), sim_seconds=float(t),
                    wall_seconds=wall, max_tension_N=self.max_tension,
                    frame_times=np.array(self.times), frames=np.array(self.frames),
                    tip_s=None if self.tip is None else round(float(self.tip), 4))


def roll_batch(policies, base=None, friction=DEFAULT_FRICTION, ramp_s=DEFAULT_RAMP_S, settle_s=DEFAULT_SETTLE_S,
               options: PlantOptions | None = None, neutral_positions=None, recover_s: float | None = None,
               nthread: int = 0, stop_at_rest: bool = False) -> list[Roll]:
    """`roll` for many policies of one robot, neutral and start base at once: simulation i
    runs policies[i] on MuJoCo's own thread pool (`mujoco.batch.Batch`, one MjData per
    simulation; nthread 0: every CPU). The drop onto the base is the same for all and is
    simulated once; each simulation then steps as `roll` steps its plant and is read by the
    same `_Track`, so a roll here gives what `roll` gives for that policy alone
    (tests/test_search_verify.py). stop_at_rest: stop a simulation once it has stood still
    on a polygon for REST_HOLD_S after the ramp (a screen: `roll`'s full settle may still see
    it move on; its sim_seconds then end early)."""
    import mujoco
    from mujoco.batch import Batch

    policies = list(policies)
    if not policies:
        return []
    first = policies[0]
    for pol in policies[1:]:
        if pol.robot is not first.robot and pol.robot.name != first.robot.name:
            raise TenslabError(f"roll_batch: policies of {first.robot.name!r} and {pol.robot.name!r} in one batch")
        if not np.array_equal(pol.neutral_d, first.neutral_d) or (base is None and set(pol.base) != set(first.base)):
            raise TenslabError(f"roll_batch: {pol.name!r} starts from another neutral or base than {first.name!r}")
    t0 = time.perf_counter()
    plant, start, options = _dropped(first, base, friction, ramp_s, settle_s, options, neutral_positions, recover_s)
    robot, n, E = first.robot, len(policies), first.robot.n_edges
    state = np.empty(mujoco.mj_stateSize(plant.model, mujoco.mjtState.mjSTATE_INTEGRATION))
    mujoco.mj_getState(plant.model, plant.data, state, mujoco.mjtState.mjSTATE_INTEGRATION)
    batch = Batch(plant.model, n, nthread=nthread, persistent=True)
    if batch.nstate != len(state):
        raise TenslabError(f"roll_batch: MuJoCo's batch state has {batch.nstate} numbers, mjSTATE_INTEGRATION "
                           f"{len(state)}")
    batch.state[:] = state
    spring = batch.expand("tendon_lengthspring")
    site_xpos, ten_length, com, qpos = (batch.bind(f) for f in ("site_xpos", "ten_length", "subtree_com", "qpos"))
    sites, tables = plant._sites, polygon_table(robot)
    nstep = max(1, int(round(SAMPLE_S / plant.model.opt.timestep)))
    dt = nstep * plant.model.opt.timestep
    t_start = plant.time
    com0 = plant.centre_of_mass
    tracks = [_Track(pol, start, t_start, ramp_s, settle_s, recover_s, com0, stop_at_rest) for pol in policies]
    d_now = np.repeat(first.neutral_d[None], n, axis=0)
    t = np.full(n, t_start)
    running = np.arange(n)
    while len(running):
        for i in running:
            d_now[i] = tracks[i].actuation(t[i], d_now[i])
        spring[running, :E, 1] = robot.rest_lengths(d_now[running])
        batch.step(running, nstep=nstep)
        before = t[running]
        t[running] = batch.bind("time")[running]
        # MuJoCo resets a state that blew up (its clock too) and carries on: never hand that out
        bad = ~np.isfinite(qpos[running]).all(axis=1) | (t[running] < before + dt - 1e-9)
        if bad.any():
            i = int(running[np.flatnonzero(bad)[0]])
            raise TenslabError(f"the plant blew up at t = {t[i]:.3f} s in simulation {i} ({policies[i].name}; "
                               f"time step {options.timestep:g} s too large for {robot.name}?)")
        x = site_xpos[running][:, sites]  # a copy: frames keep it
        heights = x[..., 2] - robot.rod_radius
        tension = (robot.k_eff * np.maximum(ten_length[running, :E] - spring[running, :E, 1], 0.0)).max(axis=1)
        for k, i in enumerate(running):
            tracks[i].sample(t[i], stance(heights[k], *tables), float(tension[k]), x[k], d_now[i])
        running = np.array([i for i in running if not tracks[i].done(t[i])], dtype=int)
    wall = (time.perf_counter() - t0) / n
    out = []
    for i, track in enumerate(tracks):
        heights = site_xpos[i, sites][:, 2] - robot.rod_radius
        out.append(track.result(float(t[i]), heights, com[i, 0].copy(), wall))
    return out


def _key(stance):
    return None if stance is None else frozenset(stance)
