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


def stands_on(polygon, down) -> bool:
    """Does a robot with the nodes `down` on the floor stand on `polygon`: all its nodes down, or
    three of a rectangle's four (a deformed rectangle may stand on three)?"""
    return len(set(polygon) & set(down)) >= min(len(polygon), 3)


def polygon_stood_on(polygons, down) -> tuple[int, ...] | None:
    """The polygon (of `polygons`, node-index tuples) a robot with the nodes `down` on the floor
    stands on: the one with the most of them down, the smaller if several; None if it stands on
    none (on a side, rocking, in the air)."""
    down = set(down)
    fits = [tuple(p) for p in polygons if stands_on(p, down)]
    return max(fits, key=lambda p: (len(set(p) & down), -len(p))) if fits else None


def labels(robot, nodes, numbering=None) -> list[int]:
    """Node indices -> labels in `numbering` (default: the robot's own)."""
    return [robot.label(int(v), numbering) for v in nodes]


def a_kind(kind: str) -> str:
    """ "an open_triangle", "a closed_triangle": for messages."""
    return ("an " if kind[:1] in "aeiou" else "a ") + kind
