"""The one place a sweep calls tenslab's searches: a task = one search on one design -> one row.

Every task is a search for a step's policy (greedy or MGMC) followed by the same replay
`tenslab search` reports: the policy relaxed from its start geometry, scored by the heuristic
(docs/paper.md "The heuristic"), its actuation energy (eq 15: PE(deformed) - PE(neutral)) and its
predicted landing. A row holds those results, the searches' counts and the solver's
convergence; nothing here knows of Dask or files (run.py does).

Adding a kind is one function `_KIND(robot, task, options) -> (policy, search columns)` and
one entry in SEARCHES. A `roll` task is a greedy search whose policy is then also stepped on
the MuJoCo plant under gravity (tenslab.physics.rolling, as `tenslab policy roll`):
`_roll_columns` adds where it really comes to rest, how far it went and the largest tension;
its rod mass and payload are the design's (params.py lets a sweep with a roll task vary them).
"""

from __future__ import annotations

import dataclasses
import json
import time

import numpy as np

from ..checks import check_keys, outside
from ..errors import TenslabError

GREEDY_KEYS = ("kind", "step", "max_evaluations", "mirror_pairs", "accuracy")
# The physical range of a task's numbers (inclusive): searches of days, not a typo of 1e9; seeds
# are numpy's unsigned 32-bit words. (low, high, unit).
RANGES = {"max_evaluations": (1, 10_000_000, ""), "generations": (1, 10_000, ""), "samples": (1, 1_000_000, ""),
          "delta_m": (1e-5, 1.0, "m"), "seeds": (0, 2**32 - 1, "")}
MGMC_KEYS = ("kind", "step", "generations", "samples", "delta_m", "seeds", "mirror_pairs", "accuracy")
ROLL_SETTINGS = ("friction", "ramp_s", "settle_s")  # tenslab policy roll's --friction, --ramp-s, --settle-s
ROLL_KEYS = GREEDY_KEYS + ROLL_SETTINGS


@dataclasses.dataclass(frozen=True)
class Task:
    kind: str
    step: str
    settings: tuple[tuple[str, object], ...]  # kind-specific, sorted: hashable and printable
    seed: int | None = None
    accuracy: str | None = None  # this task's solver preset (None: the sweep's)

    @property
    def label(self) -> str:
        """Unique within a sweep, readable, and part of every result's file name."""
        o = dict(self.settings)
        if self.kind == "mgmc":
            text = f"mgmc-{self.step}-{o['generations']}x{o['samples']}-delta{o['delta_m'] * 100:g}cm-seed{self.seed}"
        else:
            text = f"{self.kind}-{self.step}" + (f"-max{o['max_evaluations']}" if "max_evaluations" in o else "")
            text += "".join(f"-{key.replace('_', '')}{o[key]:g}" for key in ROLL_SETTINGS if key in o)
        pairs = o.get("mirror_pairs")
        text += "" if pairs is None else "-pairs" if pairs else "-edges"
        return text + ("" if self.accuracy is None else f"-{self.accuracy}")

    def option(self, name, default=None):
        return dict(self.settings).get(name, default)


def parse_task(item: dict, robot) -> list[Task]:
    """One [[tasks]] table -> its tasks (an MGMC table gives one task per seed)."""
    kind = item.get("kind")
    if kind not in SEARCHES:
        raise TenslabError(f"kind: {kind!r} is not one of {', '.join(SEARCHES)}")
    allowed = {"greedy": GREEDY_KEYS, "mgmc": MGMC_KEYS, "roll": ROLL_KEYS}[kind]
    check_keys(item, allowed, "", _fail)
    step = item.get("step")
    if step not in robot.steps:
        raise TenslabError(f"step: {step!r} is not a step type of {robot.name} ({', '.join(robot.steps)})")
    settings = {}
    accuracy = item.get("accuracy")
    from ..relax.options import PRESETS
    if accuracy is not None and accuracy not in PRESETS:
        raise TenslabError(f"accuracy: {accuracy!r} is not one of {', '.join(PRESETS)}")
    if "mirror_pairs" in item:
        settings["mirror_pairs"] = _typed(item, "mirror_pairs", bool)
    if kind in ("greedy", "roll"):
        if "max_evaluations" in item:
            settings["max_evaluations"] = _ranged(item, "max_evaluations", int)
        from ..physics.rolling import ROLL_RANGES
        for key in ROLL_SETTINGS:
            if key in item:  # tenslab policy roll's ranges, named as the file names the key
                settings[key] = _typed(item, key, float)
                problem = outside(settings[key], *ROLL_RANGES["--" + key.replace("_", "-")])
                if problem:
                    _fail(key, problem)
        return [Task(kind, step, tuple(sorted(settings.items())), accuracy=accuracy)]
    settings["generations"] = _ranged(item, "generations", int)
    settings["samples"] = _ranged(item, "samples", int)
    settings["delta_m"] = _ranged(item, "delta_m", float)
    seeds = item.get("seeds", [1])
    if not isinstance(seeds, list) or not seeds or not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds):
        raise TenslabError(f"seeds: expected a non-empty list of integers, got {seeds!r}")
    for seed in seeds:
        _in_range("seeds", seed)
    if len(set(seeds)) != len(seeds):
        raise TenslabError(f"seeds: {seeds!r} repeats a seed")
    return [Task("mgmc", step, tuple(sorted(settings.items())), seed, accuracy) for seed in seeds]


def _typed(item, key, kind):
    if key not in item:
        raise TenslabError(f"{key}: missing")
    value = item[key]
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, kind) or (kind is not bool and isinstance(value, bool)):
        raise TenslabError(f"{key}: expected {kind.__name__}, got {value!r}")
    return value


def _ranged(item, key, kind):
    return _in_range(key, _typed(item, key, kind))


def _in_range(key, value):
    problem = outside(value, *RANGES[key])
    if problem:
        _fail(key, problem)
    return value


def _fail(key, why):
    raise TenslabError(f"{key}: {why}")


# -- running --------------------------------------------------------------------------------------
def run(robot, task: Task, accuracy: str, payload_kg: float = 0.0) -> dict:
    """Run one task on one design's robot (at the task's accuracy, else `accuracy`): the row's columns, SI.
    payload_kg: the design's payload at the centre (a roll task's plant carries it)."""
    from ..relax.options import SolverOptions
    accuracy = task.accuracy or accuracy
    t0 = time.perf_counter()
    options = SolverOptions.preset(accuracy)
    policy, columns = SEARCHES[task.kind](robot, task, options)
    columns.update(_replay_columns(policy, options.for_report()))  # as `tenslab search` reports it
    if task.kind == "roll":
        columns.update(_roll_columns(policy, task, payload_kg))
    columns["task_seconds"] = time.perf_counter() - t0
    return columns


def _greedy(robot, task, options):
    from ..policies.greedy import greedy
    r = greedy(robot, task.step, mirror_pairs=task.option("mirror_pairs"),
               max_evaluations=task.option("max_evaluations", 20_000), options=options)
    return r.policy, {"search_found": r.found, "evaluations": r.evaluations,
                      "evaluations_one_by_one": r.evaluations_one_by_one, "search_non_converged": r.non_converged,
                      "search_value_m": r.search_value}


def _mgmc(robot, task, options):
    from ..policies.mgmc import mgmc
    r = mgmc(robot, task.step, generations=task.option("generations"), samples=task.option("samples"),
             delta=task.option("delta_m"), seed=task.seed, mirror_pairs=task.option("mirror_pairs"), options=options)
    return r.policy, {"search_found": bool(r.stats["best_so_far_m"][-1] <= 0.0), "evaluations": r.evaluations,
                      "evaluations_one_by_one": None, "search_non_converged": r.non_converged,
                      "search_value_m": float(r.stats["best_so_far_m"][-1])}


SEARCHES = {"greedy": _greedy, "mgmc": _mgmc, "roll": _greedy}  # a roll task steps greedy's policy
KINDS = tuple(SEARCHES)


def _replay_columns(policy, options) -> dict:
    from ..policies.replay import replay
    rep = replay(policy, options)
    energy = rep.energies()["actuation_energy_J"]
    result = rep.result
    off = policy.actuated_edges()
    return {"heuristic_m": rep.value, "actuation_energy_J": energy["springs"],
            "actuation_energy_paper_edge_J": energy["paper_edge"], "actuated_edges": len(off),
            "step_sequence": rep.landing.step_name(policy.robot), "at_rest": rep.landing.at_rest,
            "replay_converged": bool(result.converged), "replay_residual_N": float(result.residual),
            "replay_iterations": int(result.iterations), "problems": "; ".join(rep.problems()),
            "d_m": json.dumps([round(float(v), 12) for v in np.asarray(policy.d)])}


def _roll_columns(policy, task, payload_kg: float) -> dict:
    """The found policy's step on the MuJoCo plant (as `tenslab policy roll`), with the design's
    rod mass (the robot's) and payload; bases as step names like `step_sequence`'s."""
    from ..physics import PlantOptions
    from ..physics.rolling import DEFAULT_FRICTION, DEFAULT_RAMP_S, DEFAULT_SETTLE_S, roll
    r = roll(policy, friction=task.option("friction", DEFAULT_FRICTION), ramp_s=task.option("ramp_s", DEFAULT_RAMP_S),
             settle_s=task.option("settle_s", DEFAULT_SETTLE_S), options=PlantOptions(payload_kg=payload_kg))
    from ..policies.stepping import step_letters
    robot = policy.robot
    return {"roll_rolls": r.rolls, "roll_bases": json.dumps([[robot.label(n) for n in b] for b in r.bases]),
            "roll_sequence": step_letters(robot, [robot.polygon_type(b) or "?" for b in r.bases]),
            "roll_at_rest": r.at_rest,
            "roll_rest_base": "" if r.rest_base is None else json.dumps([robot.label(n) for n in r.rest_base]),
            "roll_distance_m": r.distance_m, "roll_max_tension_N": r.max_tension_N, "roll_sim_seconds": r.sim_seconds}
