"""What a policy search varies and how it scores: actuation units, neutral, start, candidates.

A search varies "units": single edges (six-rod, 24 units) or mirror pairs (twelve-rod: an
edge and its mirror image set together, 20 units; the 8 edges that are their own mirror
image stay at the neutral, as in the paper). Scoring a batch of actuations = one batched
relaxation + the vectorised heuristic; a relaxation that does not converge scores +inf, so
it can never win a search (and is counted).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np

from ..errors import TenslabError
from ..relax import SolverOptions, relax
from ..relax.scene import FORM_FINDING, Scene, mirror_symmetric_start, with_rod_contact
from .files import Policy
from .heuristic import Candidates, Heuristic, candidates, evaluate
from .stepping import Landing, predict_landing

if TYPE_CHECKING:
    from ..relax.solver import RelaxBatch
    from ..robots.model import Robot


def actuation_units(robot, mirror_pairs: bool) -> list[tuple[int, ...]]:
    """Edge groups a search sets together, in table order (the robot's edge order)."""
    if not mirror_pairs:
        return [(e,) for e in range(robot.n_edges)]
    mirror = robot.mirror_edges()
    return [(e, int(mirror[e])) for e in range(robot.n_edges) if e < mirror[e]]


def default_mirror_pairs(robot) -> bool:
    """The paper keeps spool-robot (twelve-rod) policies symmetric, six-rod policies not."""
    return robot.edge_kind == "spool" and robot.mirror is not None


@dataclasses.dataclass
class Scored:
    """A scored batch: the relaxation and its heuristic."""

    batch: RelaxBatch
    heuristic: Heuristic

    @property
    def value(self) -> np.ndarray:
        return self.heuristic.value


@dataclasses.dataclass
class SearchSpace:
    robot: Robot
    step: str
    cand: Candidates
    neutral: np.ndarray  # [E] every unit's start (and, for greedy, "not actuated") length
    start_geometry: str
    units: list[tuple[int, ...]]
    mirror_pairs: bool
    options: SolverOptions = SolverOptions()
    rod_contact: bool = False  # score shapes whose rods cannot pass through each other (scene.py)
    relaxations: int = 0  # every relaxation this space ran
    non_converged: int = 0  # of which did not converge

    def __post_init__(self):
        self._cols = np.array([e for unit in self.units for e in unit], dtype=np.int64)
        self._unit_of_col = np.array([u for u, unit in enumerate(self.units) for _ in unit], dtype=np.int64)
        first = np.array([unit[0] for unit in self.units], dtype=np.int64)
        self.unit_min = self.robot.d_min[first]
        self.unit_max = self.robot.d_max[first]
        self.unit_neutral = self.neutral[first]
        # Model only what the search needs: mirror-pair actuations from a symmetric start stay
        # symmetric, so the half-model gives the same shapes for half the work (scene.py). The
        # half-model has no rod contact: with it the full model is solved (twice the nodes).
        if self.rod_contact:
            self.scene = with_rod_contact(FORM_FINDING, self.robot, True)
            return
        symmetric = self.mirror_pairs and mirror_symmetric_start(self.robot, self.neutral, self.start_positions)
        self.scene = Scene(mirror_half=True) if symmetric else FORM_FINDING

    @property
    def start_positions(self) -> np.ndarray:
        return self.robot.geometries[self.start_geometry]

    def actuation(self, values: np.ndarray) -> np.ndarray:
        """Unit values [B, U] -> actuation vectors [B, E] (other edges at the neutral)."""
        values = np.atleast_2d(values)
        d = np.repeat(self.neutral[None, :], len(values), axis=0)
        d[:, self._cols] = values[:, self._unit_of_col]
        return d

    def score(self, d: np.ndarray, x0=None, count: bool = True) -> Scored:
        """Relax a batch of actuations [B, E] (from x0, default the start geometry) and score it."""
        batch = relax(self.robot, d, self.start_positions if x0 is None else x0, options=self.options,
                      scene=self.scene)
        if count:
            self.relaxations += len(batch)
            self.non_converged += int(np.count_nonzero(~batch.converged))
        return Scored(batch, evaluate(batch.positions, self.cand, batch.converged))

    def policy(self, d: np.ndarray, name: str, style: str, description: str) -> tuple[Policy, Scored, Landing]:
        """A search's answer as a Policy with base, axis and predicted landing.

        It is replayed as its file will be: relaxed from the start geometry, not from the
        warm start the search used (with slack springs the two shapes can differ).
        """
        scored = self.score(np.asarray(d, dtype=float)[None], count=False)
        base, axis = scored.heuristic.base(0), scored.heuristic.axis(0)
        landing = predict_landing(self.robot, scored.batch.positions[0], base)
        policy = Policy(name=name, robot=self.robot, d=np.array(d, dtype=float), neutral=self.neutral.copy(),
                        start_geometry=self.start_geometry, step=self.step, base=base, axis=axis,
                        landing=landing.rest, style=style, description=description)
        return policy, scored, landing


def search_space(robot, step: str, *, base=None, axis=None, neutral: float | np.ndarray | None = None,
                 start_geometry: str | None = None, mirror_pairs: bool | None = None,
                 options: SolverOptions | None = None, numbering=None, rod_contact: bool = False) -> SearchSpace:
    """A search space; base/axis are node indices (None: the minimum over the step's candidates).
    rod_contact: score shapes with rod-rod contact (off: the paper's model, which found Tables 1-4)."""
    cand = candidates(robot, step, base, axis, numbering)
    if neutral is None:
        neutral_d = robot.d_neutral.copy()
    else:
        neutral_d = np.broadcast_to(np.asarray(neutral, dtype=float), (robot.n_edges,)).copy()
        bad = np.flatnonzero((neutral_d < robot.d_min - 1e-12) | (neutral_d > robot.d_max + 1e-12))
        if len(bad):
            e = int(bad[0])
            raise TenslabError(f"neutral {neutral_d[e]:.4f} m of edge {robot.edge_name(e, numbering)} is outside "
                               f"the range [{robot.d_min[e]:.3f}, {robot.d_max[e]:.3f}] m")
    start = start_geometry or "initial"
    if start not in robot.geometries:
        raise TenslabError(f"{start!r} is not a geometry of {robot.name} ({', '.join(robot.geometries)})")
    pairs = default_mirror_pairs(robot) if mirror_pairs is None else mirror_pairs
    return SearchSpace(robot, step, cand, neutral_d, start, actuation_units(robot, pairs), pairs,
                       options=options or SolverOptions(), rod_contact=bool(rod_contact))
