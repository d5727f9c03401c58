"""Scenes: what the solver models, each term switched on explicitly (issue 7).

* ``Scene()``: free-floating form-finding, no gravity, no ground: docs/paper.md's scheme and the
  default everywhere.
* ``ground=True``: the floor z = 0 as a frictionless unilateral contact (nodes may touch
  it, never cross it, and leave it when nothing pushes them down).
* ``gravity=True``: the weight of every node (the robot's mass shared equally), along -z.
  Without a ground the robot falls: the solver reports that as diverged.
* ``mirror_half=True``: solve only the mirror-symmetric subspace of a robot with a mirror
  map (one node of each pair; the other is its image in the plane x = 0). The actuation
  and the start must be mirror-symmetric; the result equals the full solve.

The step prediction's ground and tipping (placing the relaxed shape on a polygon and
rolling it) works on the free-floating shape: that is tenslab.policies, not a solver term.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from ..errors import TenslabError

GRAVITY = 9.81  # m/s^2


@dataclasses.dataclass(frozen=True)
class Scene:
    gravity: bool = False
    ground: bool = False
    mirror_half: bool = False

    @property
    def name(self) -> str:
        terms = [t for t in ("gravity", "ground", "mirror_half") if getattr(self, t)]
        return "+".join(terms) or "form-finding"


FORM_FINDING = Scene()


def tables(robot, scene: Scene):
    """Kernel tables for a scene: (rods [R,3], edges [E',3], edge index of each row, nodes kept)."""
    if scene.mirror_half:
        return _half_tables(robot)
    return _full_tables(robot)


@functools.lru_cache(maxsize=32)
def _full_tables(robot):
    zeros = np.zeros((len(robot.rods), 1), np.int64)
    rods = np.hstack([robot.rods, zeros])
    edges = np.hstack([robot.edges, np.zeros((robot.n_edges, 1), np.int64)])
    return rods, edges, np.arange(robot.n_edges), np.arange(robot.n_nodes)


@functools.lru_cache(maxsize=32)
def _half_tables(robot):
    """One node of each mirror pair ("kept"), renumbered 0..n/2-1; see kernel.py on rows."""
    mirror = robot.mirror
    if mirror is None:
        raise TenslabError(f"scene mirror_half: robot {robot.name!r} has no mirror map")
    if np.any(mirror == np.arange(robot.n_nodes)):
        raise TenslabError(f"scene mirror_half: robot {robot.name!r} has nodes on its mirror plane; "
                           "the half-model supports mirror maps without fixed nodes (as the twelve-rod's)")
    kept = []
    for a, b in robot.rods:  # keep whole rods: the rod of each mirror pair met first
        if a not in kept and mirror[a] not in kept:
            kept += [a, b] if mirror[a] != b else [a]
    kept = np.array(sorted(kept))
    index = {int(n): i for i, n in enumerate(kept)}
    rods = []
    for a, b in robot.rods:
        if a in index and b in index:
            rods.append((index[a], index[b], 0))
        elif a in index and mirror[a] == b:
            rods.append((index[a], index[a], 1))
    edges, source = [], []
    for e, (a, b) in enumerate(robot.edges):
        ends = [(a, b), (b, a)]
        if a in index and b in index:
            edges.append((index[a], index[b], 0))
            source.append(e)
            continue
        for near, far in ends:  # a kept node and an image: the kept end feels it
            if near in index and far not in index:
                edges.append((index[near], index[int(mirror[far])], 1))
                source.append(e)
    return np.array(rods, np.int64), np.array(edges, np.int64), np.array(source), kept


def reflect(x: np.ndarray) -> np.ndarray:
    """Mirror image in the plane x = 0."""
    return x * np.array([-1.0, 1.0, 1.0])


def mirror_symmetric_start(robot, d, x0) -> bool:
    """Can the half-model run: a mirror map without fixed nodes, symmetric d and start?"""
    try:
        _half_tables(robot)
        check_mirror_symmetric(robot, np.atleast_2d(d), x0)
    except TenslabError:
        return False
    return True


def check_mirror_symmetric(robot, d, x0):
    mirror_e = robot.mirror_edges()
    if np.max(np.abs(d - d[:, mirror_e])) > 1e-12:
        raise TenslabError("scene mirror_half: the actuation is not mirror-symmetric "
                           "(an edge and its mirror image must have the same d)")
    gap = np.max(np.abs(np.asarray(x0)[..., robot.mirror, :] - reflect(np.asarray(x0))))
    if gap > 1e-6:
        raise TenslabError(f"scene mirror_half: the start geometry is not symmetric about the plane x = 0 "
                           f"(off by {gap:.2e} m)")


def unfold(robot, x_half: np.ndarray) -> np.ndarray:
    """Full positions [B, N, 3] from the kept nodes' [B, N/2, 3]."""
    _, _, _, kept = _half_tables(robot)
    full = np.empty(x_half.shape[:-2] + (robot.n_nodes, 3))
    full[..., kept, :] = x_half
    full[..., robot.mirror[kept], :] = reflect(x_half)
    return full


def place_on(positions: np.ndarray, polygon) -> np.ndarray:
    """The shape rigidly moved to stand on `polygon` (node indices) on the ground z = 0."""
    rotation, origin = ground_frame(positions, polygon)
    return (np.asarray(positions, float) - origin) @ rotation


def ground_frame(x, base, axis=None) -> tuple[np.ndarray, np.ndarray]:
    """(rotation [3, 3], origin [3]) putting polygon `base` on the plane z = 0, the robot above it.

    Newell's normal of the base (as the heuristic's), turned towards the centre of mass,
    becomes +z; the x axis runs along `axis` (default: the polygon's first side).
    World = (x - origin) @ rotation.
    """
    x = np.asarray(x, dtype=float)
    poly = x[list(base)]
    normal = np.cross(poly, np.roll(poly, -1, axis=0)).sum(axis=0)
    normal /= np.linalg.norm(normal)
    origin = poly.mean(axis=0)
    if np.dot(x.mean(axis=0) - origin, normal) < 0:
        normal = -normal
    a, b = axis if axis is not None else (base[0], base[1])
    along = x[b] - x[a]
    along -= np.dot(along, normal) * normal
    along /= np.linalg.norm(along)
    rotation = np.stack([along, np.cross(normal, along), normal], axis=1)
    # the plane sits on the lowest base node, so warped rectangles do not sink into the ground
    origin = origin + normal * min(np.dot(p - origin, normal) for p in poly)
    return rotation, origin
