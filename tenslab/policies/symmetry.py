"""The robot's symmetry group, and mapping a policy to another base polygon and axis.

A symmetry is a permutation of the nodes that maps rods onto rods, cables onto cables and
every outer polygon onto a polygon of the same type (docs/paper.md "Steps": policies for other
bases and directions follow from the robot's symmetry). Found by backtracking over node
images: the six-rod has 24 (the orthogonal icosahedron's T_h), the twelve-rod 48 (those of
the regular rhombicuboctahedron; its "initial" start geometry keeps only 24 of them).

Mapping a policy by a symmetry g: edge e = (a, b) of the source carries its length to edge
(g(a), g(b)); base, axis and landing are mapped node by node.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from ..errors import TenslabError
from .files import Policy
from .polygons import a_kind as _a
from .polygons import find_polygon, labels


@functools.lru_cache(maxsize=None)
def symmetries(robot) -> np.ndarray:
    """All symmetries as an array [G, n_nodes] (row g: node i -> g[i]); the identity first."""
    n = robot.n_nodes
    cable = np.zeros((n, n), bool)
    cable[robot.edges[:, 0], robot.edges[:, 1]] = cable[robot.edges[:, 1], robot.edges[:, 0]] = True
    partner = np.empty(n, int)
    partner[robot.rods[:, 0]], partner[robot.rods[:, 1]] = robot.rods[:, 1], robot.rods[:, 0]
    order = _search_order(cable, partner)
    found = []
    _extend({}, order, cable, partner, found)
    kinds = {frozenset(p): kind for kind, polys in robot.polygons.items() for p in polys}
    keep = [g for g in found
            if all(kinds.get(frozenset(int(g[v]) for v in poly)) == kind for poly, kind in kinds.items())]
    keep.sort(key=lambda g: (not np.array_equal(g, np.arange(n)), g.tolist()))
    return np.array(keep)


def _search_order(cable, partner) -> list[int]:
    """Nodes in breadth-first order, so each new node is adjacent to an assigned one."""
    order, seen = [0], {0}
    for node in order:
        for nb in [int(partner[node]), *np.flatnonzero(cable[node]).tolist()]:
            if nb not in seen:
                seen.add(nb)
                order.append(nb)
    return order


def _extend(image, order, cable, partner, found):
    if len(image) == len(order):
        found.append(np.array([image[i] for i in range(len(order))]))
        return
    node = order[len(image)]
    used = set(image.values())
    for target in range(len(order)):
        if target in used:
            continue
        ok = all(cable[node, other] == cable[target, img] and (partner[node] == other) == (partner[target] == img)
                 for other, img in image.items())
        if ok:
            image[node] = target
            _extend(image, order, cable, partner, found)
            del image[node]


def edge_permutation(robot, g) -> np.ndarray:
    """Edge e -> index of the edge (g(a), g(b))."""
    return np.array([robot.edge_index(int(g[a]), int(g[b])) for a, b in robot.edges])


def find_symmetry(robot, base, axis, new_base, new_axis) -> np.ndarray:
    """The symmetry taking base polygon -> new_base and axis (a, b) -> new_axis (a', b').

    The base and the ordered axis fix the symmetry: on both robots only the identity fixes
    a polygon's nodes (tests check it), and a symmetry of a polygon that fixes two adjacent
    vertices fixes them all. If no symmetry maps a -> a' and b -> b', the reversed axis
    (b', a') is tried; where both exist (an open triangle's missing edge: the two policies
    are mirror images) the order given chooses. Mapping back with the arguments swapped
    gives the inverse.
    """
    base, new_base = frozenset(base), frozenset(new_base)
    for target in (tuple(new_axis), tuple(new_axis)[::-1]):
        for g in symmetries(robot):
            if frozenset(int(g[v]) for v in base) == new_base and (int(g[axis[0]]), int(g[axis[1]])) == target:
                return g
    raise TenslabError(_no_symmetry_message(robot, base, axis, new_base, new_axis))


def _no_symmetry_message(robot, base, axis, new_base, new_axis) -> str:
    kind, new_kind = robot.polygon_type(base), robot.polygon_type(new_base)
    if new_kind is None:
        return f"{sorted(labels(robot, new_base))} is not an outer polygon of {robot.name}"
    if kind != new_kind:
        return (f"no symmetry of {robot.name} maps {_a(kind)} onto {_a(new_kind)} "
                f"({sorted(labels(robot, new_base))})")
    return (f"no symmetry of {robot.name} maps axis {labels(robot, axis)} of its base onto "
            f"{labels(robot, new_axis)} of {sorted(labels(robot, new_base))}: "
            f"is the new axis an edge of the new base leading to the same kind of polygon?")


def map_policy(policy: Policy, new_base, new_axis, name: str | None = None) -> Policy:
    """The policy moved by symmetry so that its base and axis become new_base, new_axis."""
    if policy.base is None or policy.axis is None:
        raise TenslabError(f"policy {policy.name}: needs a base and an axis to be mapped")
    g = find_symmetry(policy.robot, policy.base, policy.axis, new_base, new_axis)
    mapped = apply_symmetry(policy, g, name)
    # the symmetry may take the axis onto the asked edge reversed: an axis is an edge, kept as asked
    return dataclasses.replace(mapped, axis=tuple(int(v) for v in new_axis))


def apply_symmetry(policy: Policy, g, name: str | None = None) -> Policy:
    robot = policy.robot
    perm = edge_permutation(robot, g)
    d = np.empty_like(policy.d)
    d[perm] = policy.d
    neutral = None
    if policy.neutral is not None:
        neutral = np.empty_like(policy.neutral)
        neutral[perm] = policy.neutral

    def nodes(poly):
        return None if poly is None else tuple(int(g[v]) for v in poly)

    return dataclasses.replace(
        policy, name=name or f"{policy.name}-mapped", d=d, neutral=neutral, base=_polygon(robot, nodes(policy.base)),
        axis=nodes(policy.axis), landing=_polygon(robot, nodes(policy.landing)),
        description=f"{policy.name} mapped by a symmetry of {robot.name}", source="",
        citation=f"{policy.citation or policy.name}, mapped by symmetry")


def _polygon(robot, poly):
    return None if poly is None else find_polygon(robot, poly)
