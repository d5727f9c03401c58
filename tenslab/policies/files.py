"""Policy files: an actuation for one step of one robot, as TOML (format: docs/policy-format.md).

A policy names its robot, the numbering its node labels are in, the step type, the base
polygon, the rotation axis and the expected landing polygon, and gives the actuation in one
of the paper's three styles:

* ``actuated = ["0-9", ...]``: edges fully actuated (to the robot's d_min), the rest at the
  policy's neutral (Table 1);
* ``lengths_m = {"1-5" = 0.291, ...}``: explicit per-edge lengths (Table 2);
* ``mirror_pairs_m = [{edge = "1-3", mirror = "5-7", length_m = 0.16}, ...]``: an edge and its
  mirror image set together (Table 4).

Inside tenslab a policy is a `Policy` holding the full actuation vector in the robot's own
node order; labels are only for files and people.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from ..checks import show
from ..errors import TenslabError
from ..fileio import exists, read_toml, write_atomic
from ..robots import Robot, load_robot

DATA = Path(__file__).parent / "data"
STYLES = ("actuated", "lengths_m", "mirror_pairs_m")


class PolicyFileError(TenslabError):
    """A policy file is missing, malformed or does not fit its robot."""


@dataclasses.dataclass(frozen=True, eq=False)
class Policy:
    """An actuation vector for one step; node tuples are 0-based indices of `robot`."""

    name: str
    robot: Robot
    d: np.ndarray  # [n_edges], m
    neutral: np.ndarray | None = None  # [n_edges] the step starts from (default: robot's neutral)
    start_geometry: str | None = None  # robot geometry to relax from (default: "initial")
    step: str | None = None
    base: tuple[int, ...] | None = None
    axis: tuple[int, int] | None = None
    landing: tuple[int, ...] | None = None
    numbering: str | None = None  # numbering the file was written in
    style: str = "lengths_m"
    description: str = ""
    source: str = ""  # the file it was loaded from, for messages
    citation: str = ""  # the file's `source` key: where the policy comes from

    @property
    def neutral_d(self) -> np.ndarray:
        return self.robot.d_neutral if self.neutral is None else self.neutral

    @property
    def start_positions(self) -> np.ndarray:
        return self.robot.geometries[self.start_geometry or "initial"]

    def actuated_edges(self) -> dict[int, float]:
        """Edge index -> d for the edges off the policy's neutral."""
        off = np.flatnonzero(np.abs(self.d - self.neutral_d) > 1e-12)
        return {int(e): float(self.d[e]) for e in off}


def shipped_policies() -> list[str]:
    return sorted(p.stem for p in DATA.glob("*.toml"))


def load_policy(name_or_path: str | Path, robot: Robot | None = None) -> Policy:
    """A shipped policy by name (e.g. "table2-mgmc-co") or a policy file by path."""
    text = str(name_or_path)
    path = DATA / f"{text}.toml" if text in shipped_policies() else Path(text)
    if not exists(path):
        raise PolicyFileError(f"unknown policy {show(text)}: not a shipped policy "
                              f"({', '.join(shipped_policies())}) and no such file")
    data = read_toml(path, PolicyFileError)
    return policy_from_dict(data, str(path), robot)


def policy_from_dict(data: dict, source: str, robot: Robot | None = None) -> Policy:
    def fail(key, why):
        raise PolicyFileError(f"{source}: key '{key}': {why}")

    head = data.get("policy")
    if not isinstance(head, dict):
        fail("policy", "missing table [policy]")
    if robot is None:
        if "robot" not in head:
            fail("policy.robot", "missing (a shipped robot name or a robot file)")
        try:
            robot = load_robot(head["robot"])
        except TenslabError as exc:
            fail("policy.robot", str(exc))
    elif head.get("robot", robot.name) != robot.name:
        fail("policy.robot", f"policy is for {head['robot']!r}, not {robot.name!r}")
    numbering = head.get("numbering", robot.numbering)

    def node_list(key, size=None):
        value = head.get(key)
        if value is None:
            return None
        if not (isinstance(value, list) and all(isinstance(v, int) for v in value)):
            fail(f"policy.{key}", f"expected a list of node labels, got {value!r}")
        if size and len(value) != size:
            fail(f"policy.{key}", f"expected {size} node labels, got {value!r}")
        try:
            return tuple(robot.node(v, numbering) for v in value)
        except TenslabError as exc:
            fail(f"policy.{key}", str(exc))

    base, landing, axis = node_list("base"), node_list("landing"), node_list("axis", 2)
    step = head.get("step")
    if step is not None and step not in robot.steps:
        fail("policy.step", f"{step!r} is not a step type of {robot.name} ({', '.join(robot.steps)})")
    for key, poly, _kind in (("base", base, 0), ("landing", landing, 1)):
        if poly is None:
            continue
        found = robot.polygon_type(poly)
        if found is None:
            fail(f"policy.{key}", f"{head[key]} is not an outer polygon of {robot.name}")
        if step is not None and key == "base" and found != robot.steps[step][0]:
            fail("policy.base", f"{head[key]} is a {found}, step {step} starts on a {robot.steps[step][0]}")
    if axis is not None and base is not None and not set(axis) <= set(base):
        fail("policy.axis", f"{head['axis']} is not an edge of the base polygon {head['base']}")

    neutral = robot.d_neutral.copy()
    if "neutral_m" in head:
        value = head["neutral_m"]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                robot.d_min[0] <= value <= robot.d_max[0]):
            fail("policy.neutral_m", f"expected a length in [{robot.d_min[0]}, {robot.d_max[0]}] m, got {value!r}")
        neutral = np.full(robot.n_edges, float(value))
    start = head.get("start_geometry")
    if start is not None and start not in robot.geometries:
        fail("policy.start_geometry", f"{start!r} is not a geometry of {robot.name} ({', '.join(robot.geometries)})")
    d = neutral.copy()
    style, d = _actuation(data.get("actuation"), robot, numbering, d, fail)
    low, high = robot.d_min - 1e-12, robot.d_max + 1e-12
    out = np.flatnonzero((d < low) | (d > high))
    if len(out):
        e = int(out[0])
        fail("actuation", f"edge {robot.edge_name(e, numbering)} at {d[e]:.4f} m is outside the robot's "
                          f"range [{robot.d_min[e]:.3f}, {robot.d_max[e]:.3f}] m")
    return Policy(name=head.get("name", Path(source).stem), robot=robot, d=d, neutral=neutral,
                  start_geometry=start, step=step, base=base,
                  axis=tuple(axis) if axis else None, landing=landing, numbering=numbering, style=style,
                  description=head.get("description", ""), source=source, citation=head.get("source", ""))


def _actuation(table, robot: Robot, numbering, d, fail):
    if not isinstance(table, dict):
        fail("actuation", f"missing table [actuation] with one of {', '.join(STYLES)}")
    given = [s for s in STYLES if s in table]
    if len(given) != 1:
        fail("actuation", f"give exactly one of {', '.join(STYLES)} (found {given or 'none'})")
    style = given[0]
    value = table[style]

    seen = {}  # edge -> the key that named it: one edge named twice ("1-5" and "5-1") is refused

    def edge(text, key, claim=True):
        try:
            e = robot.parse_edge(text, numbering)
        except TenslabError as exc:
            fail(key, str(exc))
        if claim:
            claimed(e, key)
        return e

    def claimed(e, key):
        if e in seen:
            fail(key, f"edge {robot.edge_name(e, numbering)} is already given by {seen[e]} (one edge, two names)")
        seen[e] = key

    def length(v, key):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
            fail(key, f"expected a length in metres, got {v!r}")
        return float(v)

    if style == "actuated":
        if not isinstance(value, list):
            fail("actuation.actuated", "expected a list of edge names like \"0-9\"")
        for n, name in enumerate(value):
            e = edge(name, f"actuation.actuated[{n}]")
            d[e] = robot.d_min[e]
    elif style == "lengths_m":
        if not isinstance(value, dict):
            fail("actuation.lengths_m", "expected a table of \"A-B\" = length in m")
        for name, v in value.items():
            d[edge(name, f"actuation.lengths_m.{name}")] = length(v, f"actuation.lengths_m.{name}")
    else:
        if robot.mirror is None:
            fail("actuation.mirror_pairs_m", f"robot {robot.name} has no mirror map")
        mirror = robot.mirror_edges()
        if not isinstance(value, list):
            fail("actuation.mirror_pairs_m", "expected a list of {edge, mirror, length_m} tables")
        for n, item in enumerate(value):
            key = f"actuation.mirror_pairs_m[{n}]"
            if not isinstance(item, dict) or not {"edge", "length_m"} <= set(item):
                fail(key, "expected {edge = \"A-B\", mirror = \"C-D\", length_m = ...}")
            e = edge(item["edge"], f"{key}.edge")
            m = int(mirror[e])
            if "mirror" in item and edge(item["mirror"], f"{key}.mirror", claim=False) != m:
                fail(f"{key}.mirror", f"the mirror image of {item['edge']} is {robot.edge_name(m, numbering)}")
            if m != e:
                claimed(m, f"{key}.mirror")
            d[e] = d[m] = length(item["length_m"], f"{key}.length_m")
    return style, d


# -- writing -----------------------------------------------------------------------------
def policy_styles(policy: Policy) -> list[str]:
    """The actuation styles that can write this policy exactly (lengths_m always can)."""
    robot, d, neutral = policy.robot, policy.d, policy.neutral_d
    off = np.abs(d - neutral) > 1e-12
    styles = []
    if np.all(np.abs(d[off] - robot.d_min[off]) <= 1e-12):
        styles.append("actuated")
    if robot.mirror is not None:
        mirror = robot.mirror_edges()
        self_mirror = mirror == np.arange(robot.n_edges)
        if np.all(np.abs(d - d[mirror]) <= 1e-12) and not np.any(off & self_mirror):
            styles.append("mirror_pairs_m")
    return [*styles, "lengths_m"]


def policy_to_toml(policy: Policy, numbering: str | None = None, style: str | None = None,
                   comments: tuple[str, ...] = ()) -> str:
    """The policy as a policy file (docs/policy-format.md), node labels in `numbering`."""
    robot = policy.robot
    numbering = numbering or policy.numbering or robot.numbering
    possible = policy_styles(policy)
    style = style or (policy.style if policy.style in possible else "lengths_m")
    if style not in possible:
        raise PolicyFileError(f"policy {policy.name}: cannot be written as {style!r} (possible: {', '.join(possible)})")
    neutral = policy.neutral_d
    if np.ptp(neutral) > 1e-12:
        raise PolicyFileError(f"policy {policy.name}: a policy file holds one neutral length for every edge")

    def text(value):
        return _toml_value(value)

    def nodes(poly):
        return [robot.label(v, numbering) for v in poly]

    lines = [f"# {line}" if line else "#" for c in comments for line in c.splitlines()]
    lines.append("[policy]")
    head = {"name": policy.name, "description": policy.description, "source": policy.citation,
            "robot": robot.name, "numbering": numbering, "step": policy.step,
            "base": policy.base and nodes(policy.base), "axis": policy.axis and nodes(policy.axis),
            "landing": policy.landing and nodes(policy.landing), "neutral_m": float(neutral[0]),
            "start_geometry": policy.start_geometry}
    lines += [f"{key} = {text(value)}" for key, value in head.items() if value not in (None, "")]
    name = lambda e: robot.edge_name(e, numbering)  # noqa: E731
    if style == "actuated":
        lines += ["", "[actuation]", f"actuated = {text([name(e) for e in policy.actuated_edges()])}"]
    elif style == "lengths_m":  # a sub-table: TOML 1.0 inline tables must fit on one line
        lines += ["", "[actuation.lengths_m]"]
        lines += [f"{text(name(e))} = {text(float(policy.d[e]))}" for e in range(robot.n_edges)]
    else:
        mirror = robot.mirror_edges()
        lines += ["", "[actuation]", "mirror_pairs_m = ["]
        lines += [f"    {{ edge = {text(name(e))}, mirror = {text(name(int(mirror[e])))}, "
                  f"length_m = {text(float(policy.d[e]))} }}," for e in range(robot.n_edges) if e < mirror[e]]
        lines.append("]")
    return "\n".join(lines) + "\n"


def _toml_value(value) -> str:
    if isinstance(value, str):
        return json.dumps(value)  # a JSON string with ASCII escapes is a TOML basic string
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return str(value)


def write_policy(policy: Policy, path: str | Path, numbering: str | None = None, style: str | None = None,
                 comments: tuple[str, ...] = ()) -> Path:
    """Write a policy file; reading it back gives the same actuation (tests check it)."""
    return write_atomic(path, policy_to_toml(policy, numbering, style, comments))
