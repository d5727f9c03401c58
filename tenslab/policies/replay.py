"""Replaying a policy: relax it, score it, predict where it lands, and say what is wrong."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np

from ..relax import SolverOptions, relax
from ..relax.energy import actuation_energies, energies
from .files import Policy
from .heuristic import Heuristic, candidates, evaluate
from .stepping import Landing, predict_landing

if TYPE_CHECKING:
    from ..relax.solver import RelaxBatch


@dataclasses.dataclass
class Replay:
    policy: Policy
    batch: RelaxBatch  # of one: the policy's shape
    neutral: RelaxBatch  # of one: the policy's neutral, for the actuation energy
    heuristic: Heuristic  # on the policy's own base and axis (if it names them)
    heuristic_min: Heuristic  # the minimum over every polygon of the base's type and their sides
    landing: Landing

    @property
    def result(self):
        return self.batch[0]

    @property
    def value(self) -> float:
        return float(self.heuristic.value[0])

    def energies(self) -> dict[str, dict[str, float]]:
        """Potential and actuation energy (J) in both conventions (tenslab.relax.energy)."""
        return {"energy_J": {k: float(v[0]) for k, v in energies(self.batch).items()},
                "actuation_energy_J": {k: float(v[0]) for k, v in actuation_energies(self.batch, self.neutral).items()}}

    def problems(self) -> list[str]:
        """What keeps this from being a working policy of its step (empty: none)."""
        out = []
        if not self.result.converged:
            out.append(f"the relaxation did not converge: {self.result.message}")
            return out
        if self.policy.step is not None and self.value > 0:
            out.append(f"heuristic {self.value * 100:+.2f} cm > 0: the GCoM stays inside the base, no step")
        expected = self.policy.landing
        if expected is not None and frozenset(expected) != frozenset(self.landing.rest):
            out.append("predicted to come to rest elsewhere than the expected landing polygon")
        if not self.landing.at_rest:
            out.append(f"step prediction: {self.landing.message}")
        return out


def replay(policy: Policy, options: SolverOptions | None = None) -> Replay:
    """Relax the policy from its start geometry and score it on its base (see Replay).

    options: the relaxations' SolverOptions (default balanced)."""
    robot = policy.robot
    d = np.stack([policy.d, policy.neutral_d])
    batch = relax(robot, d, policy.start_positions, options=options)
    shape, neutral = batch.select(0), batch.select(1)
    converged = shape.converged
    lowest = _lowest(shape.positions, converged, _type_candidates(robot, policy.step))
    if policy.base is not None:
        own = evaluate(shape.positions, candidates(robot, policy.step, policy.base, policy.axis), converged)
    else:
        own = lowest
    landing = predict_landing(robot, shape.positions[0], policy.base or own.base(0))
    return Replay(policy, shape, neutral, own, lowest, landing)


def _type_candidates(robot, step):
    """Candidates of the step's base type; without a step, those of every polygon type."""
    if step is not None:
        return [candidates(robot, step)]
    return [candidates(robot, kind=kind) for kind in robot.polygons]


def _lowest(positions, converged, cands) -> Heuristic:
    scored = [evaluate(positions, c, converged) for c in cands]
    return min(scored, key=lambda h: h.value[0])
