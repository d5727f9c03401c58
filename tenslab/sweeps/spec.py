"""Sweep files (TOML, docs/sweep-format.md): a base robot, parameters to vary, tasks per design.

A sweep is a list of designs (the base robot with some robot-file parameters changed) times
a list of tasks (a search run on every design). Loading checks everything a sweep would
otherwise fail on hours later: every error names the file, the key, the value and what is
allowed, and every design is built once (so an actuation range that a sample makes empty
is reported now, with the design's number).
"""

from __future__ import annotations

import dataclasses
import itertools
import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..checks import check_keys, outside
from ..errors import TenslabError
from ..fileio import read_toml
from . import params as P
from . import tasks as T

if TYPE_CHECKING:
    from ..robots.model import Robot

DATA = Path(__file__).parent / "data"
METHODS = ("grid", "random", "latin-hypercube")
SCALES = ("linear", "log")

MAX_DESIGNS = 100_000  # designs of one sweep: days of relaxations on a workstation, not a typo of 1e9


class SweepFileError(TenslabError):
    """A sweep file is missing, malformed, or names something tenslab does not have."""


@dataclasses.dataclass(frozen=True)
class Sweep:
    name: str
    description: str
    source: str  # the file, for messages
    robot_name: str  # as written (shipped name or path relative to the file)
    robot: Robot  # the base robot
    parameters: tuple[str, ...]  # swept keys, in file order
    designs: tuple[dict, ...]  # design number -> {key: value}
    tasks: tuple[T.Task, ...]
    accuracy: str
    method: str
    seed: int | None

    def canonical(self) -> dict:
        """What decides the results: a resumed sweep must have the same (run.py checks it)."""
        return {"robot": self.robot_name, "parameters": list(self.parameters), "accuracy": self.accuracy,
                "designs": [dict(d) for d in self.designs], "tasks": [t.label for t in self.tasks]}

    def design_robot(self, i: int):
        return P.apply(self.robot, self.designs[i])


def shipped_sweeps() -> list[str]:
    return sorted(p.stem for p in DATA.glob("*.toml"))


def load_sweep(name_or_path: str | Path) -> Sweep:
    """A shipped example by name (e.g. "stiffness") or a sweep file by path."""
    text = str(name_or_path)
    path = DATA / f"{text}.toml" if text in shipped_sweeps() else Path(text)
    data = read_toml(path, SweepFileError,
                     missing=f"no such sweep file (shipped examples: {', '.join(shipped_sweeps())})")
    return build_sweep(data, path)


def build_sweep(data: dict, path: Path) -> Sweep:
    src = str(path)

    def fail(key, why):
        raise SweepFileError(f"{src}: key '{key}': {why}")

    check_keys(data, ("sweep", "parameters", "sampling", "tasks"), "", fail)
    head = _table(data, "sweep", fail)
    check_keys(head, ("name", "description", "robot", "accuracy"), "sweep.", fail)
    robot_name = _get(head, "robot", str, "sweep.robot", fail)
    robot = _load_robot(robot_name, path, fail)
    accuracy = head.get("accuracy", "fast")
    from ..relax.options import PRESETS
    if accuracy not in PRESETS:
        fail("sweep.accuracy", f"{accuracy!r} is not one of {', '.join(PRESETS)}")

    sampling = data.get("sampling", {})
    if not isinstance(sampling, dict):
        fail("sampling", "expected a table")
    check_keys(sampling, ("method", "samples", "seed"), "sampling.", fail)
    method = sampling.get("method", "grid")
    if method not in METHODS:
        fail("sampling.method", f"{method!r} is not one of {', '.join(METHODS)}")
    tasks = _tasks(data.get("tasks"), robot, fail)
    dynamic = any(t.kind == "roll" for t in tasks)  # mass and payload are parameters of roll tasks only
    ranges = _parameters(_table(data, "parameters", fail), robot, method, fail, dynamic)
    if method == "grid":
        for key in ("samples", "seed"):
            if key in sampling:
                fail(f"sampling.{key}", "only random and latin-hypercube sampling take it (grid: every combination)")
        sizes = {key: len(r.values) if r.values is not None else r.steps for key, r in ranges.items()}
        total = int(np.prod([float(n) for n in sizes.values()]))
        if total > MAX_DESIGNS:  # counted before any design is made (a billion would be GiBs)
            fail("parameters", f"the grid has {total:g} designs ({' x '.join(map(str, sizes.values()))}); "
                               f"at most {MAX_DESIGNS} in one sweep")
        designs, seed = _grid(ranges), None
    else:
        n = _get(sampling, "samples", int, "sampling.samples", fail)
        seed = _get(sampling, "seed", int, "sampling.seed", fail)
        if outside(seed, 0, 2**32 - 1):  # numpy's seeds are unsigned 32-bit words
            fail("sampling.seed", outside(seed, 0, 2**32 - 1))
        problem = outside(n, 1, MAX_DESIGNS)
        if problem:
            fail("sampling.samples", problem)
        designs = _sample(ranges, method, n, seed)

    for i, design in enumerate(designs):
        try:
            P.apply(robot, design)
        except TenslabError as exc:
            raise SweepFileError(f"{src}: design {i} {_show(design)}: {exc}") from None
    return Sweep(name=head.get("name", path.stem), description=head.get("description", ""), source=src,
                 robot_name=robot_name, robot=robot, parameters=tuple(ranges), designs=tuple(designs),
                 tasks=tasks, accuracy=accuracy, method=method, seed=seed)


def _show(design: dict) -> str:
    return json.dumps(design)


def _table(data, key, fail) -> dict:
    if key not in data:
        fail(key, "missing")
    if not isinstance(data[key], dict):
        fail(key, f"expected a table, got {data[key]!r}")
    return data[key]


def _get(table, key, kind, where, fail):
    if key not in table:
        fail(where, "missing")
    value = table[key]
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, kind) or isinstance(value, bool):
        fail(where, f"expected {kind.__name__}, got {value!r}")
    return value


def _load_robot(name, path, fail):
    from ..robots import load_robot, shipped_robots
    target = name if name in shipped_robots() else str(path.parent / name)
    try:
        return load_robot(target)
    except TenslabError as exc:
        fail("sweep.robot", str(exc))


# -- parameters and designs --------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class _Range:
    values: tuple[float, ...] | None  # a list given as is
    lo: float | None = None
    hi: float | None = None
    steps: int | None = None
    scale: str = "linear"

    def grid(self) -> list[float]:
        if self.values is not None:
            return list(self.values)
        if self.scale == "log":
            return [float(v) for v in np.geomspace(self.lo, self.hi, self.steps)]
        return [float(v) for v in np.linspace(self.lo, self.hi, self.steps)]

    def from_unit(self, u: np.ndarray) -> np.ndarray:
        """Map samples in [0, 1) onto the range (log scale: uniform in log)."""
        if self.scale == "log":
            return np.exp(np.log(self.lo) + u * (np.log(self.hi) - np.log(self.lo)))
        return self.lo + u * (self.hi - self.lo)


def _parameters(table: dict, robot, method: str, fail, dynamic: bool) -> dict[str, _Range]:
    if not table:
        fail("parameters", f"needs at least one parameter to vary ({P.allowed_text(dynamic)})")
    out = {}
    for key, value in table.items():
        where = f'parameters."{key}"'
        try:
            P.check_key(robot, key, dynamic)
        except TenslabError as exc:
            fail(where, str(exc))
        if not isinstance(value, dict):
            fail(where, "expected a table: {from = .., to = .., steps = ..} or {values = [..]}")
        out[key] = _range(value, method, where, fail)
    return out


def _range(value: dict, method: str, where: str, fail) -> _Range:
    check_keys(value, ("values", "from", "to", "steps", "scale"), f"{where}.", fail)
    if "values" in value:
        if method != "grid":
            fail(f"{where}.values", f"a list of values needs sampling.method = \"grid\" ({method} samples from = .., to = ..)")
        if len(value) > 1:
            fail(where, "give either values = [..] or from/to/steps, not both")
        items = value["values"]
        if not isinstance(items, list) or not items or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in items):
            fail(f"{where}.values", f"expected a non-empty list of numbers, got {items!r}")
        return _Range(values=tuple(float(v) for v in items))
    lo = _get(value, "from", float, f"{where}.from", fail)
    hi = _get(value, "to", float, f"{where}.to", fail)
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
        fail(where, f"needs from < to (finite numbers), got from = {lo}, to = {hi}")
    scale = value.get("scale", "linear")
    if scale not in SCALES:
        fail(f"{where}.scale", f"{scale!r} is not one of {', '.join(SCALES)}")
    if scale == "log" and lo <= 0:
        fail(f"{where}.from", f"a log scale needs from > 0, got {lo}")
    steps = None
    if method == "grid":
        steps = _get(value, "steps", int, f"{where}.steps", fail)
        problem = outside(steps, 2, MAX_DESIGNS)  # a grid from..to has both ends
        if problem:
            fail(f"{where}.steps", problem)
    elif "steps" in value:
        fail(f"{where}.steps", f"{method} sampling draws sampling.samples values; steps is for grids")
    return _Range(values=None, lo=lo, hi=hi, steps=steps, scale=scale)


def _grid(ranges: dict[str, _Range]) -> list[dict]:
    """Every combination, the last parameter varying fastest."""
    keys = list(ranges)
    return [dict(zip(keys, combo)) for combo in itertools.product(*(ranges[k].grid() for k in keys))]


def _sample(ranges: dict[str, _Range], method: str, n: int, seed: int) -> list[dict]:
    """Seeded uniform or Latin-hypercube samples (scipy.stats.qmc), one row per design."""
    keys = list(ranges)
    if method == "latin-hypercube":
        from scipy.stats import qmc
        unit = qmc.LatinHypercube(d=len(keys), seed=np.random.default_rng(seed)).random(n)
    else:
        unit = np.random.default_rng(seed).random((n, len(keys)))
    columns = [ranges[k].from_unit(unit[:, j]) for j, k in enumerate(keys)]
    return [{k: float(columns[j][i]) for j, k in enumerate(keys)} for i in range(n)]


# -- tasks ----------------------------------------------------------------------------------------
def _tasks(items, robot, fail) -> tuple[T.Task, ...]:
    if not isinstance(items, list) or not items:
        fail("tasks", f"needs at least one [[tasks]] table (kinds: {', '.join(T.KINDS)})")
    out = []
    for n, item in enumerate(items):
        where = f"tasks[{n}]"
        if not isinstance(item, dict):
            fail(where, "expected a table")
        try:
            out.extend(T.parse_task(item, robot))
        except TenslabError as exc:
            fail(where, str(exc))
    labels = [t.label for t in out]
    dup = next((x for x in labels if labels.count(x) > 1), None)
    if dup:
        fail("tasks", f"task {dup!r} is listed twice")
    return tuple(out)
