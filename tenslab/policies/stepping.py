"""Step prediction: the relaxed shape on the ground, tipping quasi-statically (docs/paper.md "Steps").

The scene adds a ground to form-finding: the shape (rigid, with the actuation held) rests
on its base polygon. While the GCoM lies outside the polygon it rests on, it rolls about
the side the GCoM is furthest beyond onto the outer polygon on the other side of that side,
and the GCoM is found again on the new ground plane (`heuristic.axis_frames`). Where the
GCoM lies inside (every side's signed distance >= 0) the shape comes to rest.

Dynamics are left out: no momentum carries the shape over a side (the strike), so a
prediction is the quasi-static sequence. A six-rod CO policy typically rolls on over the
open triangle into a closed one (a "COC step").
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .heuristic import Candidates, axis_frames
from .polygons import beyond, find_polygon, polygon_sides


@dataclasses.dataclass(frozen=True)
class Landing:
    """Predicted polygon sequence from the base to where the shape comes to rest."""

    polygons: tuple[tuple[int, ...], ...]  # base first, then each polygon rolled onto
    kinds: tuple[str, ...]
    axes: tuple[tuple[int, int], ...]  # the side rolled over before each next polygon
    margins: tuple[float, ...]  # smallest signed GCoM distance on each polygon, m
    at_rest: bool  # False: it kept rolling (cycle, or no polygon beyond a side)
    message: str

    @property
    def rest(self) -> tuple[int, ...]:
        return self.polygons[-1]

    def step_name(self, robot) -> str:
        """e.g. "COC": the letters the robot's step types give the polygon kinds visited."""
        return step_letters(robot, self.kinds)


def step_letters(robot, kinds) -> str:
    """Polygon kinds -> the letters the robot's step types give them ("closed", "open" -> "CO")."""
    letters = {}
    for name, (base, landing) in robot.steps.items():
        letters.setdefault(base, name[0])
        letters.setdefault(landing, name[-1])
    return "".join(letters.get(kind, kind[:1].upper()) for kind in kinds)


def sides_of(poly) -> Candidates:
    """Every side of one polygon as a heuristic candidate set."""
    sides = polygon_sides(poly)
    return Candidates(np.array([poly], dtype=np.int64), np.zeros(len(sides), dtype=np.int64),
                      np.array(sides, dtype=np.int64))


def predict_landing(robot, positions: np.ndarray, base, max_rolls: int | None = None) -> Landing:
    """Roll the relaxed shape `positions` [N, 3] from `base` until it comes to rest."""
    poly = find_polygon(robot, base)
    kind = robot.polygon_type(poly)
    max_rolls = sum(len(p) for p in robot.polygons.values()) if max_rolls is None else max_rolls
    polys, kinds, axes, margins = [poly], [kind], [], []
    x = np.asarray(positions, dtype=float)[None]
    while True:
        _, inward = axis_frames(x, sides_of(poly))
        worst = int(np.argmin(inward[0]))
        margins.append(float(inward[0, worst]))
        if inward[0, worst] >= 0.0:
            return Landing(tuple(polys), tuple(kinds), tuple(axes), tuple(margins), True,
                           f"comes to rest on the {kind} after {len(axes)} roll(s)")
        side = polygon_sides(poly)[worst]
        nxt = beyond(robot, poly, side)
        if nxt is None:
            return Landing(tuple(polys), tuple(kinds), tuple(axes), tuple(margins), False,
                           "no outer polygon beyond the side the GCoM crossed")
        if len(axes) >= max_rolls or (axes and frozenset(side) == frozenset(axes[-1])):
            return Landing(tuple(polys), tuple(kinds), tuple(axes), tuple(margins), False,
                           f"does not come to rest (balanced on a side or rolling on after {len(axes)} rolls)")
        kind, poly = nxt
        axes.append(tuple(side))
        polys.append(poly)
        kinds.append(kind)
