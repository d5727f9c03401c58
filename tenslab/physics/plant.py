"""A robot in MuJoCo: place it, set its actuation, step it, read its nodes and tendons.

    >>> plant = Plant(robot, d, PlantOptions(gravity=False, floor=False), positions)
    >>> plant.settle()            # damped until at rest
    >>> plant.lengths             # [n_edges] node-to-node edge lengths, m

Node positions are the rods' end points (the capsules' axis ends); on the floor a node
stands `robot.rod_radius` above z = 0.
"""

from __future__ import annotations

import functools

import numpy as np

from ..errors import TenslabError
from .model import PlantOptions, mjcf

CHECK_EVERY_S = 0.05  # s of simulated time between checks for rest
OVERLAP_M = 0.5e-3  # rods deeper into each other than this intersect (a settled contact is ~1e-6 m)
TOUCH_M = 2e-3  # a node within this of the floor (beyond its rod radius) touches it


class Plant:
    """One MuJoCo model and state of a robot at actuation `d`, starting at `positions`."""

    def __init__(self, robot, d, options: PlantOptions = PlantOptions(), positions=None):
        import mujoco
        self._mj = mujoco
        self.robot, self.options = robot, options
        self.model = mujoco.MjModel.from_xml_string(mjcf(robot, options, robot.rest_lengths(d)))
        self.data = mujoco.MjData(self.model)
        self.d = np.array(d, dtype=float)
        sites = np.empty(robot.n_nodes, dtype=int)
        sites[robot.rods[:, 0]] = 2 * np.arange(len(robot.rods))
        sites[robot.rods[:, 1]] = 2 * np.arange(len(robot.rods)) + 1
        self._sites = sites
        self._rod_geoms = np.array([self.model.body(f"rod{n}").geomadr[0] for n in range(len(robot.rods))])
        self.place(robot.initial_positions if positions is None else positions)

    # -- state ---------------------------------------------------------------------------
    def place(self, positions) -> None:
        """Put the rods (at rest) where the nodes `positions` [N, 3] say; rod lengths are the robot's."""
        x = np.asarray(positions, dtype=float)
        data, mj = self.data, self._mj
        mj.mj_resetData(self.model, data)
        for n, (a, b) in enumerate(self.robot.rods):
            axis = x[b] - x[a]
            quat = np.empty(4)
            mj.mju_quatZ2Vec(quat, axis / np.linalg.norm(axis))
            data.qpos[7 * n:7 * n + 3] = (x[a] + x[b]) / 2.0
            data.qpos[7 * n + 3:7 * n + 7] = quat
        if self.options.payload_kg > 0:
            centre = x.mean(axis=0)
            data.qpos[7 * len(self.robot.rods):7 * len(self.robot.rods) + 3] = centre
            hangers = np.linalg.norm(x - centre, axis=1)
            self.model.tendon_lengthspring[self.robot.n_edges:, 1] = hangers
        mj.mj_forward(self.model, data)
        if self.options.rod_contact:
            self._check_rods_apart()

    def _check_rods_apart(self) -> None:
        """Never start from a geometry whose rods intersect: contact could not resolve it."""
        worst, pair = np.inf, None
        geoms = self._rod_geoms
        for i in range(len(geoms)):
            for j in range(i + 1, len(geoms)):
                gap = self._mj.mj_geomDistance(self.model, self.data, geoms[i], geoms[j], 0.05, None)
                if gap < worst:
                    worst, pair = gap, (i, j)
        if worst < -OVERLAP_M:
            a, b = (self.robot.rods[k] for k in pair)
            names = [f"{self.robot.label(a[0])}-{self.robot.label(a[1])}", f"{self.robot.label(b[0])}-{self.robot.label(b[1])}"]
            raise TenslabError(f"plant of {self.robot.name!r}: rods {names[0]} and {names[1]} overlap by "
                               f"{-worst * 1000:.1f} mm at the start (rod radius {self.robot.rod_radius * 1000:g} mm); "
                               "start from a geometry whose rods are apart, or switch rod contact off")

    def set_actuation(self, d) -> None:
        """New actuation d [n_edges] (m): the tendons' slack lengths, effective from the next step."""
        self.d = np.array(d, dtype=float)
        self.model.tendon_lengthspring[:self.robot.n_edges, 1] = self.robot.rest_lengths(self.d)

    def step(self, seconds: float) -> None:
        n = max(1, int(round(seconds / self.model.opt.timestep)))
        end = self.data.time + n * self.model.opt.timestep
        self._mj.mj_step(self.model, self.data, nstep=n)
        # MuJoCo resets a state that blew up (its clock too) and carries on: never hand that out
        if self.data.warning[self._mj.mjtWarning.mjWARN_BADQACC].number > 0 or self.data.time < end - 1e-9:
            o = self.options
            raise TenslabError(f"plant of {self.robot.name!r} became unstable by t = {end:.3f} s "
                               f"({o.integrator} at {o.timestep:g} s; RK4 is explicit in the drag, "
                               "use implicitfast or a smaller step)")

    @property
    def time(self) -> float:
        return float(self.data.time)

    # -- readings ------------------------------------------------------------------------
    @property
    def positions(self) -> np.ndarray:
        """[N, 3] node positions, m."""
        return self.data.site_xpos[self._sites].copy()

    @property
    def lengths(self) -> np.ndarray:
        return self.data.ten_length[:self.robot.n_edges].copy()

    @property
    def tensions(self) -> np.ndarray:
        """[E] k_eff max(L - rest, 0), N (docs/paper.md eq 9)."""
        stretch = self.lengths - self.model.tendon_lengthspring[:self.robot.n_edges, 1]
        return self.robot.k_eff * np.maximum(stretch, 0.0)

    @property
    def centre_of_mass(self) -> np.ndarray:
        return self.data.subtree_com[0].copy()

    @property
    def acceleration(self) -> np.ndarray:
        """[3] the centre of mass's acceleration at the last step, m/s^2 (world): the bodies' own,
        mass-weighted (a free joint's first three accelerations are its body origin's, in the
        world frame, and a rod's origin is its centre of mass)."""
        mass = self.model.body_mass[self._free_bodies]
        linear = self.data.qacc[self.model.jnt_dofadr[self.model.body_jntadr[self._free_bodies]][:, None] + np.arange(3)]
        return mass @ linear / mass.sum()

    @functools.cached_property
    def _free_bodies(self) -> np.ndarray:
        return np.flatnonzero(self.model.body_jntnum > 0)

    @property
    def heights(self) -> np.ndarray:
        """[N] each node's clearance over the floor (its rod's surface, so 0 when touching), m."""
        return self.positions[:, 2] - self.robot.rod_radius

    @property
    def speed(self) -> float:
        """Bound on the largest speed of any node, m/s: |v centre| + half a rod x the angular
        speed across the rod (spin about its own axis, in the body frame's z, moves no node)."""
        qvel = self.data.qvel[:6 * len(self.robot.rods)].reshape(-1, 6)
        return float(np.max(np.linalg.norm(qvel[:, :3], axis=1)
                            + np.linalg.norm(qvel[:, 3:5], axis=1) * self.robot.rod_length / 2))

    @property
    def residual(self) -> float:
        """Largest unbalanced force on a rod (its mass times its acceleration), N."""
        acc = self.data.qacc[:6 * len(self.robot.rods)].reshape(-1, 6)[:, :3]
        return float(self.robot.rod_mass * np.max(np.linalg.norm(acc, axis=1)))

    def base(self) -> tuple[int, ...] | None:
        """What the robot stands on (`stance`): an outer polygon, the touching nodes, or None."""
        return stance(self.heights, *self._polygon_table)

    @functools.cached_property
    def _polygon_table(self):
        return polygon_table(self.robot)

    def settle(self, max_seconds: float = 30.0, force_tol: float = 1e-6, speed_tol: float = 1e-7) -> bool:
        """Step until no rod is left with more than `force_tol` N unbalanced and every node is
        slower than `speed_tol` m/s; False if `max_seconds` of simulated time ran out first."""
        end = self.time + max_seconds
        while self.time < end:
            self.step(CHECK_EVERY_S)
            if not np.isfinite(self.data.qpos).all():
                raise TenslabError(f"plant of {self.robot.name!r} blew up at t = {self.time:.3f} s "
                                   f"(time step {self.model.opt.timestep:g} s too large?)")
            if self.speed < speed_tol and self.residual < force_tol:
                return True
        return False


def polygon_table(robot):
    """(every outer polygon, [P, max vertices] node indices padded with -1), for `stance`."""
    polys = [p for group in robot.polygons.values() for p in group]
    nodes = np.full((len(polys), max(len(p) for p in polys)), -1)
    for n, p in enumerate(polys):
        nodes[n, :len(p)] = p
    return polys, nodes


def stance(heights, polys, nodes) -> tuple[int, ...] | None:
    """What a robot with node clearances `heights` [N] (m) stands on, when three or more nodes
    touch the floor: the outer polygon with the most touching nodes (at least three: a warped
    rectangle may stand on three of its four; the lowest if several), else the touching nodes
    themselves (a face the deformed shape made, not one of the robot's polygons); None on a
    side or in the air. A function of the heights alone, so one plant and a batch of them
    (tenslab.physics.rolling.roll_batch) read stances the same way."""
    touching = heights < TOUCH_M
    n_touching = int(touching.sum())
    if n_touching < 3:
        return None
    inside = np.where(nodes >= 0, touching[nodes], False).sum(axis=1)  # touching nodes of each polygon
    hits = np.flatnonzero((inside == inside.max()) & (inside >= 3))
    if len(hits) == 0:
        return tuple(int(n) for n in np.flatnonzero(touching))
    top = np.max(np.where(nodes[hits] >= 0, heights[nodes[hits]], -np.inf), axis=1)
    return polys[int(hits[np.argmin(top)])]
