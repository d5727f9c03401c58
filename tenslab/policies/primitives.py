"""Motion primitives: forward, turn left, turn right as chains of steps (docs/paper.md "Steps").

A primitive step goes from a polygon of the base type to the next one of the same type
through one intermediate polygon: on the six-rod closed -> open -> closed (a COC step), on
the twelve-rod perpendicular -> diagonal -> perpendicular. It is made of the given
policies mapped by symmetry (`symmetry.map_policy`): the first (e.g. a CO policy) onto the
current base and the chosen side; if that comes to rest on the intermediate polygon and a
second policy is given (e.g. an OC policy), it is mapped onto the intermediate polygon and
its side that leads on. Each mapped policy is replayed and its landing predicted.

Directions: the primitive's first step is the first policy as it is (its base and axis
define the heading). Each later step picks, among the sides of the current base that do
not lead back, by the direction from the current base to the polygon it would reach, seen
on the robot's neutral shape from above (the ground side is the base):

* left / right: the option turning left / right of the heading (the sharpest such turn
  is avoided: the one closest to the heading on that side);
* forward: an option within 15 degrees of the heading if there is one (twelve-rod);
  otherwise (six-rod: the two options lie at +-60 degrees) left and right alternately,
  starting with left, which keeps the heading on average.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..errors import TenslabError
from ..relax import SolverOptions
from .files import Policy
from .polygons import beyond, find_polygon, polygon_sides
from .replay import Replay, replay
from .symmetry import map_policy

KINDS = ("forward", "left", "right")
STRAIGHT_DEG = 15.0


@dataclasses.dataclass
class PrimitiveStep:
    direction: str  # "given", "forward", "left", "right"
    parts: list[tuple[Policy, Replay]]  # the mapped policies of this step, replayed

    @property
    def rest(self) -> tuple[int, ...]:
        return self.parts[-1][1].landing.rest


@dataclasses.dataclass
class Primitive:
    kind: str
    steps: list[PrimitiveStep]
    complete: bool
    message: str


def primitive(policies: list[Policy], kind: str, n_steps: int = 3,
              options: SolverOptions | None = None) -> Primitive:
    """Chain `n_steps` steps: the first as `policies[0]` is, the rest going `kind`."""
    if kind not in KINDS:
        raise TenslabError(f"unknown motion primitive {kind!r} (known: {', '.join(KINDS)})")
    first = policies[0]
    robot = first.robot
    if first.base is None or first.axis is None:
        raise TenslabError(f"policy {first.name}: a primitive needs a policy with a base and an axis")
    for p in policies[1:]:
        if p.robot is not robot and p.robot.name != robot.name:
            raise TenslabError(f"policy {p.name} is for {p.robot.name}, not {robot.name}")
    base_type = robot.polygon_type(first.base)
    shape = first.start_positions
    steps, previous, base, side, zigzags = [], None, find_polygon(robot, first.base), tuple(first.axis), 0
    for n in range(n_steps):
        if n > 0:
            ways_on = _options(robot, shape, base, previous)
            if not ways_on:
                return Primitive(kind, steps, False, f"no way on from {_names(robot, base)}")
            direction, side = _choose(ways_on, kind, zigzags)
            zigzags += kind == "forward" and direction != "forward"
        else:
            direction = "given"
        parts = _step(policies, base, side, options)
        steps.append(PrimitiveStep(direction, parts))
        rest = steps[-1].rest
        if robot.polygon_type(rest) != base_type:
            return Primitive(kind, steps, False,
                             f"step {n + 1} comes to rest on a {robot.polygon_type(rest)} {_names(robot, rest)}, "
                             f"not a {base_type}: give a second policy for the {robot.polygon_type(rest)}")
        previous, base = base, rest
    return Primitive(kind, steps, True, f"{n_steps} steps, each landing on a {base_type}")


def _names(robot, poly):
    return [robot.label(v) for v in poly]


def _step(policies, base, side, solver_options) -> list[tuple[Policy, Replay]]:
    """One primitive step: the first policy mapped onto (base, side), the second if needed."""
    robot = policies[0].robot
    mapped = map_onto(policies[0], base, side)
    parts = [(mapped, replay(mapped, solver_options))]
    landing = parts[-1][1].landing
    if robot.polygon_type(landing.rest) != robot.polygon_type(base) and len(policies) > 1 and landing.axes:
        on = _onward_side(robot, landing.rest, landing.axes[-1], robot.polygon_type(base))
        if on is not None:
            mapped = map_onto(policies[1], landing.rest, on)
            parts.append((mapped, replay(mapped, solver_options)))
    return parts


def map_onto(policy: Policy, base, side) -> Policy:
    """The policy mapped onto base polygon `base` with its axis on `side` (either orientation)."""
    name = f"{policy.name}-on-{'-'.join(map(str, _names(policy.robot, base)))}"
    return map_policy(policy, base, side, name=name)


def _onward_side(robot, poly, crossed, goal_type):
    """The side of the intermediate polygon, other than the one crossed, leading to goal_type."""
    for side in polygon_sides(poly):
        nxt = beyond(robot, poly, side)
        if frozenset(side) != frozenset(crossed) and nxt is not None and nxt[0] == goal_type:
            return side
    return None


def _options(robot, shape, base, previous) -> list[tuple[float, tuple[int, int]]]:
    """(signed turn angle in degrees, side) for every side of `base` not leading back."""
    kind = robot.polygon_type(base)
    centre = shape.mean(axis=0)
    c_base = shape[list(base)].mean(axis=0)
    up = centre - c_base  # from the ground into the robot
    up /= np.linalg.norm(up)
    heading = _tangent(c_base - shape[list(previous)].mean(axis=0), up)
    out = []
    for side in polygon_sides(base):
        nxt = beyond(robot, base, side)
        if nxt is None:
            continue
        on = _onward_side(robot, nxt[1], side, kind)
        goal = beyond(robot, nxt[1], on) if on is not None else None
        if goal is None or frozenset(goal[1]) == frozenset(previous):
            continue
        direction = _tangent(shape[list(goal[1])].mean(axis=0) - c_base, up)
        angle = np.degrees(np.arctan2(np.dot(np.cross(heading, direction), up), np.dot(heading, direction)))
        out.append((float(angle), tuple(side)))
    return out


def _tangent(v, up):
    v = v - np.dot(v, up) * up
    return v / np.linalg.norm(v)


def _choose(options, kind, zigzags) -> tuple[str, tuple[int, int]]:
    """The direction taken and the side to roll over; zigzags: forward's left/right steps so far."""
    straight = [o for o in options if abs(o[0]) <= STRAIGHT_DEG]
    if kind == "forward" and straight:
        return "forward", min(straight, key=lambda o: abs(o[0]))[1]
    want = kind if kind != "forward" else ("left" if zigzags % 2 == 0 else "right")
    side = [o for o in options if (o[0] > STRAIGHT_DEG if want == "left" else o[0] < -STRAIGHT_DEG)]
    if not side:
        raise TenslabError(f"no option turns {want} here (turn angles {[round(o[0]) for o in options]} degrees)")
    return want, min(side, key=lambda o: abs(o[0]))[1]

