"""Outer polygons of a robot: their sides, which polygon lies beyond a side, lookup by nodes."""

from __future__ import annotations

import functools

from ..errors import TenslabError


def polygon_sides(poly) -> list[tuple[int, int]]:
    """The sides of a polygon given in cyclic vertex order."""
    return [(poly[i], poly[(i + 1) % len(poly)]) for i in range(len(poly))]


@functools.lru_cache(maxsize=None)
def side_neighbours(robot) -> dict[frozenset, tuple[tuple[str, tuple[int, ...]], ...]]:
    """Side {a, b} -> the outer polygons (type, nodes) that have it as a side."""
    out: dict[frozenset, list] = {}
    for kind, polys in robot.polygons.items():
        for poly in polys:
            for side in polygon_sides(poly):
                out.setdefault(frozenset(side), []).append((kind, tuple(poly)))
    return {side: tuple(polys) for side, polys in out.items()}


def beyond(robot, poly, side) -> tuple[str, tuple[int, ...]] | None:
    """The outer polygon on the other side of `side` of `poly` (type, nodes), or None."""
    others = [p for p in side_neighbours(robot).get(frozenset(side), ()) if frozenset(p[1]) != frozenset(poly)]
    return others[0] if others else None


def find_polygon(robot, nodes, numbering=None) -> tuple[int, ...]:
    """The robot's own (cyclic) vertex order of the polygon with these nodes (messages in `numbering`)."""
    want = frozenset(nodes)
    for polys in robot.polygons.values():
        for p in polys:
            if frozenset(p) == want:
                return tuple(p)
    raise TenslabError(f"{labels(robot, nodes, numbering)} is not an outer polygon of {robot.name} "
                       f"(polygon types: {', '.join(robot.polygons)})")


def labels(robot, nodes, numbering=None) -> list[int]:
    """Node indices -> labels in `numbering` (default: the robot's own)."""
    return [robot.label(int(v), numbering) for v in nodes]


def a_kind(kind: str) -> str:
    """ "an open_triangle", "a closed_triangle": for messages."""
    return ("an " if kind[:1] in "aeiou" else "a ") + kind
