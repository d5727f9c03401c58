"""Turn the parsed TOML of a robot file into a checked `Robot` (format: docs/robot-format.md).

Every check raises RobotFileError with the file, the key and what is allowed, so a lab
writing a definition of its own robot learns exactly what to fix.
"""

from __future__ import annotations

import numpy as np

from ..checks import check_keys, outside
from .errors import RobotFileError
from .model import DEFAULT_ROD_RADIUS, EDGE_KINDS, Robot

# The physical range of every number of a robot file, by its key (inclusive; SI): generous for
# any tensegrity a lab builds (the shipped ones: k 770-1193 N/m, rods 0.45-0.65 m, 1.8-2.7 kg),
# tight enough that a typo or an overflow (k = 1e300: inf in every tension) is refused by name.
# Sweeps vary these keys and check them here too (sweeps/params.py). (low, high, unit).
_LENGTH = (1e-4, 10.0, "m")
RANGES = {
    "robot.springs_per_edge": (1, 100, ""), "robot.total_mass_kg": (1e-3, 1e3, "kg"),
    "robot.rod_mass_kg": (1e-4, 1e3, "kg"), "robot.rod_radius_m": (1e-4, 0.5, "m"),
    "robot.rod_length_m": (0.01, 10.0, "m"), "spring.k_N_per_m": (1.0, 1e6, "N/m"), "spring.l0_m": _LENGTH,
    "actuation.min_m": _LENGTH, "actuation.max_m": _LENGTH, "actuation.neutral_m": _LENGTH,
}
# The keys of a robot file (docs/robot-format.md), so that a misspelt one is refused by name;
# "*" stands for a name the file chooses (a polygon type, numbering, geometry or edge).
KEYS = {
    "": ("robot", "spring", "spring_overrides", "actuation", "topology", "polygons", "steps", "mirror",
         "numberings", "geometries"),
    "robot": ("name", "description", "numbering", "edge_kind", "springs_per_edge", "total_mass_kg",
              "rod_mass_kg", "rod_radius_m", "rod_length_m"),
    "spring": ("k_N_per_m", "l0_m"), "actuation": ("min_m", "max_m", "neutral_m"), "topology": ("rods", "edges"),
    "mirror": ("map",), "numberings.*": ("map",), "geometries.*": ("nodes",),
    "spring_overrides.*": ("k_N_per_m", "l0_m"),
}


def range_of(key: str) -> tuple:
    """The physical range of a robot file's numeric key (a spring override's as [spring]'s)."""
    return RANGES[key if not key.startswith("spring_overrides.") else "spring." + key.rpartition(".")[2]]


class _Reader:
    """Typed access to nested TOML tables; every failure names file and dotted key."""

    def __init__(self, data: dict, source: str):
        self.data, self.source = data, source

    def fail(self, key: str, why: str):
        raise RobotFileError(f"{self.source}: key '{key}': {why}")

    def get(self, key: str, kind, default=...):
        node = self.data
        for part in key.split("."):
            if not isinstance(node, dict) or part not in node:
                if default is not ...:
                    return default
                self.fail(key, "missing")
            node = node[part]
        if kind is float and isinstance(node, int) and not isinstance(node, bool):
            node = float(node)
        if not isinstance(node, kind) or isinstance(node, bool) and kind is not bool:
            self.fail(key, f"expected {getattr(kind, '__name__', kind)}, got {type(node).__name__} {node!r}")
        return node

    def number(self, key: str, default=...) -> float:
        """A number within the key's physical range (RANGES)."""
        value = self.get(key, float, default)
        if value is None and default is None:
            return None
        problem = outside(value, *range_of(key))
        if problem:
            self.fail(key, problem)
        return value

    def known_keys(self) -> None:
        """Every table's keys are those KEYS names (a misspelt key is refused, never ignored)."""
        for where, allowed in KEYS.items():
            head, _, rest = where.partition(".")
            sub = self.data.get(head) if where else self.data
            tables = [(head, sub)]
            if rest == "*":
                tables = [(f"{head}.{name}", t) for name, t in (sub.items() if isinstance(sub, dict) else ())]
            for path, table in tables:
                if isinstance(table, dict):
                    check_keys(table, allowed, f"{path}." if path else "", self.fail)

    def node_lists(self, key: str, labels: dict[int, int], size: int | None = None) -> list[tuple[int, ...]]:
        """A list of lists of node labels (rods, edges, polygons) as tuples of node indices."""
        items = self.get(key, list)
        out = []
        for n, item in enumerate(items):
            where = f"{key}[{n}]"
            if not isinstance(item, list) or not all(isinstance(v, int) for v in item):
                self.fail(where, f"expected a list of node labels, got {item!r}")
            if size is not None and len(item) != size:
                self.fail(where, f"expected {size} node labels, got {item!r}")
            if len(set(item)) != len(item):
                self.fail(where, f"repeats a node: {item!r}")
            unknown = [v for v in item if v not in labels]
            if unknown:
                self.fail(where, f"node {unknown[0]} is not a node of this robot (nodes are the rod ends)")
            out.append(tuple(labels[v] for v in item))
        return out


def build_robot(data: dict, source: str) -> Robot:
    r = _Reader(data, source)
    r.known_keys()
    name = r.get("robot.name", str)
    kind = r.get("robot.edge_kind", str)
    if kind not in EDGE_KINDS:
        r.fail("robot.edge_kind", f"{kind!r} is not one of {sorted(EDGE_KINDS)}")
    springs = r.get("robot.springs_per_edge", int, EDGE_KINDS[kind])
    problem = outside(springs, *RANGES["robot.springs_per_edge"])
    if problem:
        r.fail("robot.springs_per_edge", problem)

    labels, rods = _rods(r)
    label_index = {lab: i for i, lab in enumerate(labels)}
    edges = _edges(r, label_index, rods)
    n_edges = len(edges)

    spring_k = np.full((n_edges, springs), r.number("spring.k_N_per_m"))
    spring_l0 = np.full((n_edges, springs), r.number("spring.l0_m"))
    _spring_overrides(r, edges, labels, spring_k, spring_l0)

    d_min, d_max = r.number("actuation.min_m"), r.number("actuation.max_m")
    neutral = r.number("actuation.neutral_m")
    if not d_min < d_max:
        r.fail("actuation", f"min_m ({d_min}) must be below max_m ({d_max})")
    if not d_min <= neutral <= d_max:
        r.fail("actuation.neutral_m", f"{neutral} is outside [{d_min}, {d_max}]")

    polygons = _polygons(r, label_index)
    robot = Robot(
        name=name,
        description=r.get("robot.description", str, ""),
        source=source,
        numbering=r.get("robot.numbering", str, "default"),
        labels=tuple(labels),
        edge_kind=kind,
        springs_per_edge=springs,
        total_mass=_total_mass(r, len(rods)),
        rod_length=r.number("robot.rod_length_m"),
        rods=np.array(rods, dtype=np.int64),
        edges=np.array(edges, dtype=np.int64),
        spring_k=spring_k,
        spring_l0=spring_l0,
        d_min=np.full(n_edges, d_min),
        d_max=np.full(n_edges, d_max),
        d_neutral=np.full(n_edges, neutral),
        polygons=polygons,
        steps=_steps(r, polygons),
        mirror=_mirror(r, label_index, edges),
        numberings=_numberings(r, label_index),
        geometries=_geometries(r, label_index),
        rod_radius=r.number("robot.rod_radius_m", DEFAULT_ROD_RADIUS),
    )
    _check_rod_lengths(r, robot)
    return robot


def _total_mass(r: _Reader, n_rods: int) -> float:
    """robot.total_mass_kg, or robot.rod_mass_kg x rods; if both are given they must agree."""
    total = r.number("robot.total_mass_kg", None)
    rod = r.number("robot.rod_mass_kg", None)
    if total is None and rod is None:
        r.fail("robot.total_mass_kg", "missing (give robot.total_mass_kg or robot.rod_mass_kg)")
    if total is not None and rod is not None and abs(rod * n_rods - total) > 1e-9 * total:
        r.fail("robot.rod_mass_kg", f"{rod} kg x {n_rods} rods = {rod * n_rods:g} kg disagrees with "
                                    f"robot.total_mass_kg = {total} (give one, or make them agree)")
    return total if total is not None else rod * n_rods


def _rods(r: _Reader):
    rods_raw = r.get("topology.rods", list)
    if not rods_raw:
        r.fail("topology.rods", "needs at least one rod")
    labels: list[int] = []
    for n, rod in enumerate(rods_raw):
        if not (isinstance(rod, list) and len(rod) == 2 and all(isinstance(v, int) for v in rod)):
            r.fail(f"topology.rods[{n}]", f"expected two node labels, got {rod!r}")
        for v in rod:
            if v in labels:
                r.fail(f"topology.rods[{n}]", f"node {v} is already on another rod (every node is on exactly one rod)")
            labels.append(v)
    order = sorted(labels)
    index = {lab: i for i, lab in enumerate(order)}
    return order, [tuple(index[v] for v in rod) for rod in rods_raw]


def _edges(r: _Reader, label_index, rods):
    edges = r.node_lists("topology.edges", label_index, size=2)
    rod_set = {frozenset(rod) for rod in rods}
    seen = {}
    for n, e in enumerate(edges):
        key = frozenset(e)
        if key in rod_set:
            r.fail(f"topology.edges[{n}]", "joins the two ends of a rod")
        if key in seen:
            r.fail(f"topology.edges[{n}]", f"duplicates topology.edges[{seen[key]}]")
        seen[key] = n
    return edges


def _spring_overrides(r: _Reader, edges, labels, spring_k, spring_l0):
    """Optional [spring_overrides] "A-B" = {k_N_per_m = .., l0_m = ..} (scalars or one per spring)."""
    table = r.get("spring_overrides", dict, {})
    lookup = {frozenset((labels[a], labels[b])): e for e, (a, b) in enumerate(edges)}
    for name, values in table.items():
        key = f"spring_overrides.{name}"
        try:
            a, b = (int(v) for v in name.split("-"))
        except ValueError:
            r.fail(key, "edge names are 'A-B' with two node labels")
        e = lookup.get(frozenset((a, b)))
        if e is None:
            r.fail(key, "is not an edge of topology.edges")
        if not isinstance(values, dict):
            r.fail(key, "expected a table with k_N_per_m and/or l0_m")
        for field, target in (("k_N_per_m", spring_k), ("l0_m", spring_l0)):
            if field in values:
                given = values[field] if isinstance(values[field], list) else [values[field]]
                problem = next(filter(None, (outside(v, *range_of(f"{key}.{field}")) for v in given)), None)
                if problem:
                    r.fail(f"{key}.{field}", problem)
                target[e] = np.broadcast_to(np.asarray(given, dtype=float), target.shape[1:])


def _polygons(r: _Reader, label_index):
    table = r.get("polygons", dict)
    if not table:
        r.fail("polygons", "needs at least one polygon type")
    out = {}
    for kind in table:
        polys = r.node_lists(f"polygons.{kind}", label_index)
        for n, p in enumerate(polys):
            if len(p) < 3:
                r.fail(f"polygons.{kind}[{n}]", "a polygon needs at least 3 nodes")
        out[kind] = tuple(polys)
    return out


def _steps(r: _Reader, polygons):
    table = r.get("steps", dict, {})
    out = {}
    for step, pair in table.items():
        if not (isinstance(pair, list) and len(pair) == 2 and all(p in polygons for p in pair)):
            r.fail(f"steps.{step}", f"expected [base type, landing type] from {sorted(polygons)}, got {pair!r}")
        out[step] = (pair[0], pair[1])
    return out


def _label_map(r: _Reader, key: str, label_index) -> dict[int, int]:
    table = r.get(key, dict)
    out = {}
    for k, v in table.items():
        if not (k.lstrip("-").isdigit() and isinstance(v, int)):
            r.fail(f"{key}.{k}", f"expected \"label\" = label, got {k!r} = {v!r}")
        out[int(k)] = v
    return out


def _mirror(r: _Reader, label_index, edges):
    if "mirror" not in r.data:
        return None
    mapping = _label_map(r, "mirror.map", label_index)
    if sorted(mapping) != sorted(label_index) or sorted(mapping.values()) != sorted(label_index):
        r.fail("mirror.map", "must map every node label to a node label, one to one")
    perm = np.array([label_index[mapping[lab]] for lab in sorted(label_index)], dtype=np.int64)
    edge_set = {frozenset(e) for e in edges}
    for a, b in edges:
        if frozenset((perm[a], perm[b])) not in edge_set:
            r.fail("mirror.map", "does not map every edge onto an edge")
    return perm


def _numberings(r: _Reader, label_index):
    out = {}
    for name in r.get("numberings", dict, {}):
        key = f"numberings.{name}.map"
        mapping = _label_map(r, key, label_index)
        if sorted(mapping.values()) != sorted(label_index):
            r.fail(key, "must map onto every node label of the file exactly once")
        out[name] = {lab: label_index[v] for lab, v in mapping.items()}
    return out


def _geometries(r: _Reader, label_index):
    table = r.get("geometries", dict)
    if "initial" not in table:
        r.fail("geometries.initial", "missing (the start of every relaxation)")
    out = {}
    for name in table:
        key = f"geometries.{name}.nodes"
        rows = r.get(key, list)
        pos = np.full((len(label_index), 3), np.nan)
        for n, row in enumerate(rows):
            if not (isinstance(row, list) and len(row) == 4 and isinstance(row[0], int)
                    and all(isinstance(v, (int, float)) for v in row[1:])):
                r.fail(f"{key}[{n}]", f"expected [label, x, y, z], got {row!r}")
            if row[0] not in label_index:
                r.fail(f"{key}[{n}]", f"node {row[0]} is not a node of this robot")
            pos[label_index[row[0]]] = row[1:]
        missing = [lab for lab, i in label_index.items() if np.isnan(pos[i, 0])]
        if missing:
            r.fail(key, f"no position for node {missing[0]}")
        out[name] = pos
    return out


def _check_rod_lengths(r: _Reader, robot: Robot):
    """Geometries must carry rods of the declared length (1 mm slack for rounded files)."""
    for name, pos in robot.geometries.items():
        lengths = np.linalg.norm(pos[robot.rods[:, 1]] - pos[robot.rods[:, 0]], axis=1)
        worst = int(np.argmax(np.abs(lengths - robot.rod_length)))
        if abs(lengths[worst] - robot.rod_length) > 1e-3:
            a, b = robot.rods[worst]
            r.fail(f"geometries.{name}.nodes",
                   f"rod {robot.labels[a]}-{robot.labels[b]} is {lengths[worst]:.4f} m long, "
                   f"robot.rod_length_m is {robot.rod_length}")
