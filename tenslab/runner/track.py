"""Where the robot is on the floor: its stances in turn, from the ground contacts it reports.

A rolling robot turns over an edge of its base onto the next polygon: the nodes the two
stances share stay where they were on the floor. So the host follows the robot in the
world frame from what it learns on the wire alone (the firmware's ground-contact mask,
STAT `gnd=`, and the shape of the stage): each new stance places the shape on the nodes now
down (tenslab.relax.scene.place_on) and turns and shifts it about z so the shared nodes keep
their floor positions (Kabsch in the plane). The distance travelled is the horizontal
distance of the shape's centre (the centre of mass: the rods weigh alike) from the first
stance. A stance held shorter than a poll is not in the present contacts; the firmware's
stance history (STAT `gndh=`, the stances it counted since the last reading) gives it, fed
in before the present contacts. Where a firmware has none, the stance is skipped; a jump
over it shares fewer than two nodes, and the host then turns the shape over
the robot's polygon that shares an edge with both stances (else, one node shared: kept fixed;
none: the footprints' centres matched).

It is an estimate from rolling kinematics, and says so wherever it is shown:

* a roll turns the shape rigidly about the nodes two stances share (an edge of both
  polygons): the centre moves by what that rotation of the stage's shape gives;
* a change of shape while standing (a new stage: the deformation ramping in, the recovery
  ramping out; `reshape`) keeps the centre of mass above the same point of the floor and
  lets the footprint slide under it: the actuation's forces are internal, and while the robot
  moves slowly the floor's friction forces on its feet sum to about nothing, so they do not
  move its centre of mass (the feet do slide: on the plant, table2-mgmc-co's feet 2 and 9
  slide 10-13 cm during its ramp). Keeping the footprint's nodes in place instead read 1.8x
  long (99.0 cm for forward-roll on the plant against a true 55.3 cm).

Measured on `forward-roll` on the plant (docs/rolling.md): 56.9 cm against the plant's true
55.3, 54.0 and 52.1 cm (seeds 1, 2, 3: +2.9, +5.4, +9.2 %).
"""

from __future__ import annotations

import numpy as np

from ..policies.polygons import polygon_stood_on, stands_on
from ..relax.scene import place_on


class Track:
    def __init__(self, polygons=()):
        """polygons: the robot's outer polygons (node-index tuples), to bridge a stance skipped between polls."""
        self.polygons = [tuple(p) for p in polygons]
        self.stances: list[tuple[int, ...]] = []  # node indices down, in turn (3 or more)
        self.world: np.ndarray | None = None  # [N, 3] the shape at the present stance, world frame, m
        self.start: np.ndarray | None = None  # [2] the centre at the first stance

    def update(self, ground, positions) -> bool:
        """A reading's nodes on the floor and the stage's shape [N, 3]; True if a new stance began."""
        if ground is None or len(ground) < 3 or (self.stances and set(ground) == set(self.stances[-1])):
            return False
        placed = place_on(np.asarray(positions, dtype=float), _ordered(positions, ground))
        if self.world is not None:
            before, world = self.stances[-1], self.world
            bridge = self._skipped(before, ground)
            if bridge is not None:  # rolled over `bridge` between two polls: turn over it too
                step = place_on(np.asarray(positions, dtype=float), _ordered(positions, bridge))
                world = _keep_shared(step, world, set(bridge) & set(before), bridge, before)
                before = bridge
            placed = _keep_shared(placed, world, set(ground) & set(before), ground, before)
        self.stances.append(tuple(int(n) for n in ground))
        self.world = placed
        if self.start is None:
            self.start = self.centre
        return True

    def _skipped(self, before, ground):
        """A polygon sharing an edge with both stances when they share fewer than two nodes."""
        if len(set(before) & set(ground)) >= 2:
            return None
        for p in self.polygons:
            if len(set(p) & set(before)) >= 2 and len(set(p) & set(ground)) >= 2:
                return p
        return None

    def reshape(self, positions) -> None:
        """The robot takes a new shape [N, 3] (a new stage's) on the present stance: placed on the
        nodes down, turned to match their floor positions, its centre of mass kept above the same
        point of the floor (the footprint slides under it; see the module's docstring)."""
        if self.world is None:
            return
        placed = self.place(positions)
        placed[:, :2] += self.world.mean(axis=0)[:2] - placed.mean(axis=0)[:2]
        self.world = placed

    def place(self, positions) -> np.ndarray | None:
        """A shape of the present stage [N, 3] where the robot stands now (None: no stance yet)."""
        if self.world is None:
            return None
        stance = self.stances[-1]
        placed = place_on(np.asarray(positions, dtype=float), _ordered(positions, stance))
        return _keep_shared(placed, self.world, set(stance), stance, stance)

    def stands_on(self, polygon) -> bool | None:
        """Does the present stance stand on `polygon` (all its nodes down, or 3 of a rectangle's
        4: a deformed rectangle may stand on three)? None: no stance yet (no contact sensors)."""
        if not self.stances:
            return None
        return stands_on(polygon, self.stances[-1])

    @property
    def base(self) -> tuple[int, ...] | None:
        """The robot's polygon the present stance stands on (the one with most nodes down; the
        smaller if several), else the nodes down themselves; None: no stance yet."""
        if not self.stances:
            return None
        return polygon_stood_on(self.polygons, self.stances[-1]) or self.stances[-1]

    @property
    def centre(self) -> np.ndarray:
        return self.world.mean(axis=0)[:2]

    @property
    def travelled_m(self) -> float:
        return 0.0 if self.start is None else float(np.linalg.norm(self.centre - self.start))


def _ordered(x, nodes) -> list[int]:
    """The nodes in order around their centre (a polygon for place_on's normal)."""
    x = np.asarray(x, dtype=float)[list(nodes)]
    centre = x.mean(axis=0)
    normal = np.cross(x[1] - x[0], x[2] - x[0])
    u = x[0] - centre
    v = np.cross(normal, u)
    angles = np.arctan2((x - centre) @ v, (x - centre) @ u)
    return [int(nodes[k]) for k in np.argsort(angles)]


def rigid_frame(x, world) -> tuple[np.ndarray, np.ndarray]:
    """(rotation, origin) with world = (x - origin) @ rotation (x and world the same rigid shape)."""
    x, world = np.asarray(x, dtype=float), np.asarray(world, dtype=float)
    cx, cw = x.mean(axis=0), world.mean(axis=0)
    u, _, vt = np.linalg.svd((x - cx).T @ (world - cw))
    rotation = u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt
    return rotation, cx - cw @ rotation.T


def _keep_shared(placed, previous, shared, ground, before) -> np.ndarray:
    """placed turned about z and shifted so the shared nodes keep their floor positions."""
    shared = sorted(shared)
    if len(shared) >= 2:
        a, b = placed[shared, :2], previous[shared, :2]
        ca, cb = a.mean(axis=0), b.mean(axis=0)
        u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
        r = u @ np.diag([1.0, np.sign(np.linalg.det(u @ vt))]) @ vt
    else:
        r = np.eye(2)
        ca = placed[shared or list(ground), :2].mean(axis=0)
        cb = previous[shared or list(before), :2].mean(axis=0)
    out = placed.copy()
    out[:, :2] = (placed[:, :2] - ca) @ r + cb
    return out
