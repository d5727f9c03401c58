"""Scenes: what the solver models, each term switched on explicitly (issue 7).

* ``Scene()``: free-floating form-finding, no gravity, no ground: PAPER.md's scheme and the
  default everywhere.
* ``ground=True``: the floor z = 0 as a frictionless unilateral contact (nodes may touch
  it, never cross it, and leave it when nothing pushes them down).
* ``gravity=True``: the weight of every node (the robot's mass shared equally), along -z.
  Without a ground the robot falls: the solver reports that as diverged.
* ``rod_contact=True``: rods are capsules of the robot file's `rod_radius` that cannot pass
  through each other: two rods whose axes come closer than two radii are pushed apart by a
  stiff penalty spring (CONTACT_K_PER_K_EFF x the robot's stiffest edge) at their closest
  points. Off in relax()'s default scene (the paper's model, Tables 1-4); `with_rod_contact`
  turns it on where the robot needs it (`needs_rod_contact`: the twelve-rod, whose rods pass
  through each other without it) and the calibration fit, the simulated robot and `tenslab
  relax` use that; the six-rod's rods stay 63 mm apart or more. Not with mirror_half.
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


CONTACT_K_PER_K_EFF = 1000.0  # rod contact's penalty stiffness, per N/m of the stiffest edge's k_eff


@dataclasses.dataclass(frozen=True)
class Scene:
    gravity: bool = False
    ground: bool = False
    mirror_half: bool = False
    rod_contact: bool = False

    def __post_init__(self):
        if self.rod_contact and self.mirror_half:
            raise TenslabError("scene: rod_contact with mirror_half is not supported (solve the full model)")

    @property
    def name(self) -> str:
        terms = [t for t in ("gravity", "ground", "mirror_half", "rod_contact") if getattr(self, t)]
        return "+".join(terms) or "form-finding"


@functools.lru_cache(maxsize=32)
def rod_pairs(robot) -> np.ndarray:
    """[P, 2] every pair of rods that share no node (those that may touch), read-only."""
    rods = robot.rods
    pairs = [(i, j) for i in range(len(rods)) for j in range(i + 1, len(rods)) if not set(rods[i]) & set(rods[j])]
    out = np.array(pairs, np.int64).reshape(-1, 2)
    out.flags.writeable = False  # cached: shared by every caller
    return out


def rod_gaps(robot, positions) -> np.ndarray:
    """[..., P] surface-to-surface distance of every rod pair of `rod_pairs` (axis distance minus
    two radii, m): negative where the rods overlap (pass through each other)."""
    x = np.asarray(positions, dtype=float)
    pairs, rods = rod_pairs(robot), robot.rods
    a0, a1 = x[..., rods[pairs[:, 0], 0], :], x[..., rods[pairs[:, 0], 1], :]
    b0, b1 = x[..., rods[pairs[:, 1], 0], :], x[..., rods[pairs[:, 1], 1], :]
    return _segment_distance(a0, a1 - a0, b0, b1 - b0) - 2.0 * robot.rod_radius


def closest_rod_gap(robot, positions) -> tuple[float, tuple[int, int]]:
    """(smallest surface-to-surface rod distance in m, the two rods' indices) of one shape [N, 3]."""
    gaps = rod_gaps(robot, positions)
    k = int(np.argmin(gaps))
    return float(gaps[k]), tuple(int(r) for r in rod_pairs(robot)[k])


def _segment_distance(a, u, b, v) -> np.ndarray:
    """Distance between segments a + s u and b + t v (s, t in [0, 1]), vectorised (as the kernel's)."""
    return np.linalg.norm(closest_points(a, u, b, v)[2], axis=-1)


def closest_points(a, u, b, v):
    """(s, t, a + s u - b - t v) at the closest points of segments a + s u and b + t v (Ericson 5.1.9)."""
    r = a - b
    aa, ee = np.sum(u * u, -1), np.sum(v * v, -1)
    f, c, bb = np.sum(v * r, -1), np.sum(u * r, -1), np.sum(u * v, -1)
    denom = aa * ee - bb * bb
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(denom > 1e-18 * aa * ee, np.clip((bb * f - c * ee) / denom, 0.0, 1.0), 0.0)
        t = (bb * s + f) / ee
        low, high = t < 0.0, t > 1.0
        s = np.where(low, np.clip(-c / aa, 0.0, 1.0), np.where(high, np.clip((bb - c) / aa, 0.0, 1.0), s))
        t = np.clip(t, 0.0, 1.0)
    return s, t, a + s[..., None] * u - b - t[..., None] * v


FORM_FINDING = Scene()


@functools.lru_cache(maxsize=32)
def needs_rod_contact(robot) -> bool:
    """Whether a scene of this robot should keep its rods apart (rod_contact): True when two rods
    that share no node overlap (surface gap < 0, the robot file's rod radius) in one of the robot
    file's geometries or in its neutral shape relaxed without rod contact. The twelve-rod: its
    `regular` and `neutral_12cm` geometries have rods crossing exactly (gap -20 mm); the
    six-rod's closest rods are 142 mm apart in its geometry and neutral shape, 63 mm in its
    shipped policies' shapes (table1-co; 83 mm axis to axis): off."""
    if len(rod_pairs(robot)) == 0:
        return False
    shapes = list(robot.geometries.values())
    from .solver import relax  # solver imports this module
    neutral = relax(robot, robot.d_neutral, robot.initial_positions)
    if neutral.converged.all():
        shapes.append(neutral.positions[0])
    return any(float(rod_gaps(robot, x).min()) < 0.0 for x in shapes)


def with_rod_contact(scene: Scene, robot, rod_contact: bool | None = None) -> Scene:
    """`scene` with rod contact on or off: `rod_contact`, or None for the robot's need
    (needs_rod_contact); never with mirror_half (the half-model has no rod contact)."""
    on = needs_rod_contact(robot) if rod_contact is None else bool(rod_contact)
    if scene.mirror_half:
        return scene
    return dataclasses.replace(scene, rod_contact=on)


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
