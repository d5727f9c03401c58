"""Greedy search with binary actuation (docs/paper.md "Greedy search").

Start with every unit at the neutral (the robot's d_max: six-rod actuators at 30 cm,
twelve-rod strings at 16 cm). Expanding a node fully actuates (to d_min) one more unit, one
child per unit not yet actuated; the children are relaxed as one batch, warm-started from
the parent's equilibrium, and scored by the heuristic. The node expanded next is the best
among all nodes generated so far and not yet expanded (best-first). The search stops at the
first child with heuristic <= 0, the first in table order, which is the one a one-by-one
search would stop at; its actuated set is the policy.

Counts: ``evaluations`` is every relaxation run (root + whole batches of children);
``evaluations_one_by_one`` what the paper's one-by-one search makes (root + children in
table order, stopping at the first child <= 0). An actuated set reached a second time
through another parent is neither relaxed nor counted again.

Ties: on a symmetric robot many children are images of each other and score the same
up to solver noise (~1e-9 m at 1e-6 N). Heuristics are compared in steps of `tie_m`, and
equal ones go in generation (table) order, so the path does not hang on rounding.
"""

from __future__ import annotations

import dataclasses
import heapq
import time

import numpy as np

from ..relax import SolverOptions
from .files import Policy
from .space import Scored, SearchSpace, search_space
from .stepping import Landing

DEFAULT_MAX_EVALUATIONS = 20_000
TIE_M = 1e-8  # heuristics closer than this are equal: symmetric children differ only by solver noise


@dataclasses.dataclass
class GreedyResult:
    policy: Policy  # the answer (or, if not found, the best node reached)
    scored: Scored  # the policy replayed from the start geometry
    landing: Landing
    found: bool  # False: nothing reached heuristic <= 0 within the evaluation budget
    search_value: float  # heuristic the search saw (warm-started), m
    order: tuple[int, ...]  # units in the order the search actuated them
    evaluations: int
    evaluations_one_by_one: int
    non_converged: int
    expansions: int
    seconds: float
    space: SearchSpace
    hits: np.ndarray | None = None  # [K, E] actuations of the first `collect` children with heuristic <= 0

    @property
    def value(self) -> float:
        """Heuristic of the policy replayed from the start geometry, m."""
        return float(self.scored.value[0])


def greedy(robot, step: str, *, base=None, axis=None, neutral=None, start_geometry: str | None = None,
           mirror_pairs: bool | None = None, warm_start: bool = True,
           options: SolverOptions | None = None, max_evaluations: int = DEFAULT_MAX_EVALUATIONS,
           tie_m: float = TIE_M, numbering=None, name: str | None = None, collect: int = 1,
           rod_contact: bool = False) -> GreedyResult:
    """Best-first greedy search for a `step` policy (see module docstring).

    collect: go on after the first child with heuristic <= 0 (the answer, unchanged) until
    `collect` such children are found (in the order the search meets them; they are not
    expanded further) or the budget runs out, for a verification on the plant (`hits`).

    base, axis: node indices; None scores the minimum over the step's candidates (fixed base,
    any side: give base only). neutral: default the robot's d_max. start_geometry: default
    "regular" where the robot has it (the paper's twelve-rod greedy start), else "initial".
    """
    t0 = time.perf_counter()
    if start_geometry is None:
        start_geometry = "regular" if "regular" in robot.geometries else "initial"
    space = search_space(robot, step, base=base, axis=axis, neutral=robot.d_max if neutral is None else neutral,
                         start_geometry=start_geometry, mirror_pairs=mirror_pairs, options=options,
                         numbering=numbering, rod_contact=rod_contact)
    n_units = len(space.units)
    full = space.unit_min

    def actuation(masks):
        return space.actuation(np.where(masks, full, space.unit_neutral))

    root_mask = np.zeros(n_units, bool)
    root = space.score(actuation(root_mask[None]))
    parents: dict[bytes, tuple[bytes | None, int]] = {root_mask.tobytes(): (None, -1)}
    one_by_one = 1
    found = None  # (mask, scored batch, index)
    best = (float(root.value[0]), root_mask, root, 0)
    frontier = [(0.0, 0, root_mask, root.batch.positions[0])]
    counter, expansions = 1, 0
    hits_found = []  # masks with heuristic <= 0, in the order met
    if root.value[0] <= 0.0:
        found = (root_mask, root, 0)
        hits_found.append(root_mask)
    while (found is None or len(hits_found) < collect) and frontier and space.relaxations < max_evaluations:
        _, _, mask, positions = heapq.heappop(frontier)
        expansions += 1
        children = [u for u in range(n_units) if not mask[u]]
        masks = np.repeat(mask[None], len(children), axis=0)
        masks[np.arange(len(children)), children] = True
        fresh = [i for i, m in enumerate(masks) if m.tobytes() not in parents]
        masks, children = masks[fresh], [children[i] for i in fresh]
        if not len(masks):
            continue
        scored = space.score(actuation(masks), positions if warm_start else None)
        values = scored.value
        for m, u in zip(masks, children):
            parents[m.tobytes()] = (mask.tobytes(), u)
        hits = np.flatnonzero(values <= 0.0)
        if found is None:
            one_by_one += int(hits[0]) + 1 if len(hits) else len(values)
        if len(hits):
            if found is None:
                found = (masks[hits[0]], scored, int(hits[0]))
            hits_found += [masks[h] for h in hits]
            if len(hits_found) >= collect:
                break
        i = int(np.argmin(values))
        if values[i] < best[0]:
            best = (float(values[i]), masks[i], scored, i)
        for i in np.flatnonzero(np.isfinite(values) & (values > 0.0)):
            heapq.heappush(frontier, (round(float(values[i]) / tie_m), counter, masks[i], scored.batch.positions[i]))
            counter += 1

    mask, scored, i = found if found is not None else best[1:]
    d = actuation(mask[None])[0]
    policy, replay, landing = space.policy(d, name or f"greedy-{step.lower()}", "actuated",
                                           f"Greedy {step} step of the {robot.name} (tenslab search greedy)")
    return GreedyResult(policy=policy, scored=replay, landing=landing, found=found is not None,
                        search_value=float(scored.value[i]), order=_order(parents, mask), evaluations=space.relaxations,
                        evaluations_one_by_one=one_by_one, non_converged=space.non_converged, expansions=expansions,
                        seconds=time.perf_counter() - t0, space=space,
                        hits=actuation(np.array(hits_found[:collect])) if collect > 1 and hits_found else None)


def _order(parents, mask) -> tuple[int, ...]:
    """Units in the order the search actuated them, by walking back to the root."""
    out, key = [], mask.tobytes()
    while True:
        parent, unit = parents[key]
        if parent is None:
            return tuple(reversed(out))
        out.append(unit)
        key = parent
