"""Searches verified by physics: a search's best candidates rolled on the MuJoCo plant.

A search scores the quasi-static heuristic, which leaves momentum out: a six-rod CO policy
that tips onto its open triangle may roll on over it into the next closed one on the plant
(docs/rolling.md). `verify_on_plant` takes a search's candidates (greedy: the first
`count` actuated sets with heuristic <= 0; MGMC: the best samples of its last generations),
replays each from the start geometry as its file will be, keeps those whose quasi-static
landing is a polygon of the step's landing type (at most `count`: the best half of them and
a spread of the rest, `mgmc.spread`, since the hardest-tipping may all roll on past their
landing; for MGMC also its answer taken 90 % to 50 % of the way from the neutral, `gentler`),
and rolls them in order of their heuristic
(best first) on the plant, in rounds of `round_size` simulations stepped together on
MuJoCo's thread pool (`roll_batch`). The answer is the best-ranked candidate that comes to
rest on its own predicted landing on the plant, confirmed by a full roll as `tenslab
policy roll` makes it (the round's rolls stop a simulation once it has stood still for a
second after the ramp). What it gives up is its heuristic against the unverified answer's.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from ..errors import TenslabError
from ..policies.mgmc import spread
from ..policies.stepping import predict_landing

DEFAULT_CANDIDATES = 32  # rolled at most
DEFAULT_ROUND = 16  # simulations stepped together; the rounds stop at the first one with a lander


@dataclasses.dataclass
class Candidate:
    rank: int  # 0: best heuristic
    d: np.ndarray  # [E] actuation, m
    value: float  # heuristic replayed from the start geometry, m
    base: tuple[int, ...]
    axis: tuple[int, int]
    landing: tuple[int, ...]  # quasi-static rest polygon: what its file would say
    roll: object = None  # the screening Roll, when rolled

    @property
    def lands(self) -> bool | None:
        return None if self.roll is None else self.roll.lands_on(self.landing)


@dataclasses.dataclass
class Verification:
    """What the plant made of a search's candidates. SI units."""

    friction: float
    ramp_s: float
    candidates: list[Candidate]  # eligible ones, ranked
    offered: int  # candidates the search handed over (before dropping ineligible ones)
    eligible: int  # of which tip (heuristic <= 0) onto a polygon of the step's landing type
    chosen: Candidate | None
    confirm: object  # the full Roll of the chosen one (None: none landed)
    unverified_value: float  # the search's own answer's heuristic, m
    seconds: float
    roll_seconds: float
    rounds: int

    @property
    def rolled(self) -> list[Candidate]:
        return [c for c in self.candidates if c.roll is not None]

    @property
    def gives_up_m(self) -> float | None:
        """Heuristic of the verified answer minus the unverified one's, m (> 0: tips less surely)."""
        return None if self.chosen is None else self.chosen.value - self.unverified_value

    def summary(self, robot, label) -> dict:
        return {
            "on": "plant", "friction": self.friction, "ramp_s": self.ramp_s, "offered": self.offered,
            "eligible": self.eligible, "pooled": len(self.candidates), "rolled": len(self.rolled), "rounds": self.rounds,
            "landed": sum(bool(c.lands) for c in self.rolled),
            "found": self.chosen is not None, "chosen_rank": None if self.chosen is None else self.chosen.rank,
            "heuristic_m": None if self.chosen is None else self.chosen.value,
            "unverified_heuristic_m": self.unverified_value, "gives_up_m": self.gives_up_m,
            "plant": None if self.confirm is None else self.confirm.summary(robot, label),
            "seconds": self.seconds, "roll_seconds": self.roll_seconds,
            "candidates": [{"rank": c.rank, "heuristic_m": c.value, "base": label(c.base), "landing": label(c.landing),
                            "plant_rest_base": None if c.roll is None or c.roll.rest_base is None
                            else label(c.roll.rest_base), "lands": c.lands} for c in self.candidates]}


GENTLER = (0.9, 0.8, 0.7, 0.6, 0.5)  # shares of the answer's actuation off the neutral (`gentler`)


def gentler(space, d, shares=GENTLER) -> np.ndarray:
    """The actuation `d` taken part of the way from the neutral, [len(shares), E]: the same
    step tipping less hard. A search's samples all lie near its best, and the best ones may
    all roll on past their landing on the plant; the twelve-rod's Table 4 PD policy at half
    its actuation off the neutral stops on (2,8,21,23), as its file says (docs/rolling.md)."""
    d = np.asarray(d, dtype=float)
    return np.array([space.neutral + s * (d - space.neutral) for s in shares])


def verify_on_plant(space, ds, unverified_value: float, *, friction: float, ramp_s: float,
                    count: int = DEFAULT_CANDIDATES, round_size: int = DEFAULT_ROUND, nthread: int = 0,
                    extra=None) -> Verification:
    """Roll the candidate actuations `ds` [K, E] of a search in `space` (module docstring);
    `extra` [M, E] (e.g. `gentler`) are pooled whenever eligible, beyond the `count`."""
    from .rolling import check_roll_inputs, plant_neutral, roll_batch

    check_roll_inputs(friction, ramp_s, 0.0)
    if count < 1 or round_size < 1:
        raise TenslabError(f"--verify-candidates and the round size must be >= 1, got {count} and {round_size}")
    t0 = time.perf_counter()
    robot = space.robot
    ds = np.unique(np.atleast_2d(np.asarray(ds, dtype=float)), axis=0)
    n_search = len(ds)
    if extra is not None and len(extra):
        ds = np.concatenate([ds, np.atleast_2d(np.asarray(extra, dtype=float))])
    scored = space.score(ds, count=False)  # from the start geometry, as the files will be replayed
    values = scored.value
    landing_type = robot.steps[space.step][1]
    eligible = []
    for i in np.argsort(values, kind="stable"):
        if not (np.isfinite(values[i]) and values[i] <= 0.0):
            continue
        base, axis = scored.heuristic.base(int(i)), scored.heuristic.axis(int(i))
        landing = predict_landing(robot, scored.batch.positions[i], base)
        if landing.at_rest and robot.polygon_type(landing.rest) == landing_type:
            eligible.append((int(i), tuple(base), tuple(axis), landing.rest))
    searched = [e for e in eligible if e[0] < n_search]
    picked = [searched[k] for k in spread(len(searched), count)] + [e for e in eligible if e[0] >= n_search]
    picked.sort(key=lambda e: (values[e[0]], e[0]))
    pool = [Candidate(rank, ds[i].copy(), float(values[i]), base, axis, rest)
            for rank, (i, base, axis, rest) in enumerate(picked)]
    neutral = plant_neutral(robot, space.neutral, space.start_positions)
    chosen, confirm, rounds, t_roll = None, None, 0, time.perf_counter()

    def policy_of(c):
        from ..policies.files import Policy
        return Policy(name=f"candidate-{c.rank}", robot=robot, d=c.d, neutral=space.neutral.copy(),
                      start_geometry=space.start_geometry, step=space.step, base=c.base, axis=c.axis, landing=c.landing)

    for start in range(0, len(pool), round_size):
        group = pool[start:start + round_size]
        rounds += 1
        by_base: dict[frozenset, list[Candidate]] = {}
        for c in group:
            by_base.setdefault(frozenset(c.base), []).append(c)
        for members in by_base.values():
            rolls = roll_batch([policy_of(c) for c in members], friction=friction, ramp_s=ramp_s,
                               neutral_positions=neutral, nthread=nthread, stop_at_rest=True)
            for c, r in zip(members, rolls):
                c.roll = r
        for c in group:  # best first: the first one whose full roll lands too
            if c.lands:
                full = roll_batch([policy_of(c)], friction=friction, ramp_s=ramp_s, neutral_positions=neutral,
                                  nthread=1)[0]
                if full.lands_on(c.landing):
                    chosen, confirm = c, full
                    break
        if chosen is not None:
            break
    return Verification(friction=float(friction), ramp_s=float(ramp_s), candidates=pool, offered=n_search, eligible=len(eligible),
                        chosen=chosen, confirm=confirm, unverified_value=float(unverified_value),
                        seconds=time.perf_counter() - t0, roll_seconds=time.perf_counter() - t_roll, rounds=rounds)
