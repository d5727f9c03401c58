"""Scenes: what the solver models, each term switched on explicitly (issue 7).

* ``Scene()``: free-floating form-finding, no gravity, no ground: PAPER.md's scheme and the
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
    for r, (a, b) in enumerate(robot.rods):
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
    """The shape rigidly moved to stand on `polygon` (node indices) on the ground z = 0.

    The polygon's best-fit plane becomes the ground, its outward normal (away from the
    centroid of all nodes) pointing down; its lowest vertex touches z = 0.
    """
    x = np.asarray(positions, float)
    poly = x[list(polygon)]
    centre = poly.mean(axis=0)
    normal = np.linalg.svd(poly - centre)[2][-1]
    if np.dot(normal, x.mean(axis=0) - centre) > 0:
        normal = -normal  # outward
    rot = _rotation_onto(normal, np.array([0.0, 0.0, -1.0]))
    placed = (x - centre) @ rot.T
    placed[:, 2] -= placed[list(polygon), 2].min()
    return placed


def _rotation_onto(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The rotation taking unit vector a onto unit vector b (Rodrigues)."""
    v, c = np.cross(a, b), float(np.dot(a, b))
    if c < -1.0 + 1e-12:  # opposite: half a turn about any axis normal to a
        axis = np.linalg.svd(a[None])[2][-1]
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)
