"""The robot model: nodes, rods, edges, polygons and symmetry, loaded from a TOML file.

A robot file uses one node numbering (its ``robot.numbering``, e.g. the paper's "fig8c");
inside the model nodes are 0-based indices in that numbering's order. Other numberings
(e.g. the six-rod's "fig5" of Table 1) are maps of labels onto the file's labels.

The spring model is generic: every edge is ``springs_per_edge`` identical-kind springs in
series with an actuator of length d (docs/paper.md eqs 10, 11). For the solver an edge is one
effective spring: stiffness ``1 / sum(1/k_s)`` and rest length ``d + sum(l0_s)``, so that its
tension is ``k_eff * max(L - rest, 0)`` and each spring's length is ``l0_s + T / k_s``.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import numpy as np

from ..errors import InvalidValue, TenslabError
from .errors import RobotFileError

DEFAULT_ROD_RADIUS = 0.01  # m: tenslab's choice (the paper gives no rod radius), see docs/robot-format.md
EDGE_KINDS = {"linear-actuator": 2, "spool": 1}  # kind -> springs in series, as the paper builds them


@dataclasses.dataclass(frozen=True, eq=False)
class Robot:
    """A tensegrity robot. Arrays are 0-based node indices; lengths in m, forces in N."""

    name: str
    description: str
    source: str  # file it was loaded from, for messages
    numbering: str  # the numbering of `labels`
    labels: tuple[int, ...]  # node index -> label in `numbering`
    edge_kind: str
    springs_per_edge: int
    total_mass: float
    rod_length: float
    rods: np.ndarray  # [n_rods, 2]
    edges: np.ndarray  # [n_edges, 2]
    spring_k: np.ndarray  # [n_edges, springs_per_edge]
    spring_l0: np.ndarray  # [n_edges, springs_per_edge]
    d_min: np.ndarray  # [n_edges]
    d_max: np.ndarray  # [n_edges]
    d_neutral: np.ndarray  # [n_edges]
    polygons: dict[str, tuple[tuple[int, ...], ...]]
    steps: dict[str, tuple[str, str]]
    mirror: np.ndarray | None  # node permutation, or None
    numberings: dict[str, dict[int, int]]  # other numbering -> {its label: node index}
    geometries: dict[str, np.ndarray]  # name -> [n_nodes, 3]
    rod_radius: float = DEFAULT_ROD_RADIUS  # m, the physical plant's capsules (tenslab.physics)

    # -- sizes -------------------------------------------------------------------------
    @property
    def n_nodes(self) -> int:
        return len(self.labels)

    @property
    def n_edges(self) -> int:
        return len(self.edges)

    @property
    def rod_mass(self) -> float:
        """Mass of one rod (the plant's capsules): the total shared equally by the rods."""
        return self.total_mass / len(self.rods)

    @property
    def node_mass(self) -> float:
        """Equal node masses, as docs/paper.md's heuristic assumes."""
        return self.total_mass / self.n_nodes

    # -- the effective edge spring (series springs, see module docstring) ---------------
    @functools.cached_property
    def k_eff(self) -> np.ndarray:
        return 1.0 / np.sum(1.0 / self.spring_k, axis=1)

    @functools.cached_property
    def l0_sum(self) -> np.ndarray:
        return np.sum(self.spring_l0, axis=1)

    def rest_lengths(self, d: np.ndarray) -> np.ndarray:
        """Node-to-node length at which edge e goes slack, for actuation d [..., n_edges]."""
        return np.asarray(d, dtype=float) + self.l0_sum

    @property
    def initial_positions(self) -> np.ndarray:
        return self.geometries["initial"]

    # -- names -------------------------------------------------------------------------
    def edge_name(self, e: int, numbering: str | None = None) -> str:
        i, j = sorted(self.label(n, numbering) for n in self.edges[e])
        return f"{i}-{j}"

    def edge_names(self, numbering: str | None = None) -> list[str]:
        return [self.edge_name(e, numbering) for e in range(self.n_edges)]

    def label(self, node: int, numbering: str | None = None) -> int:
        """The label of node index `node` in `numbering` (default: the file's own)."""
        if numbering is None or numbering == self.numbering:
            return self.labels[node]
        return self._inverse_numbering(numbering)[node]

    @functools.lru_cache(maxsize=None)
    def _inverse_numbering(self, numbering: str) -> dict[int, int]:
        return {idx: lab for lab, idx in self._numbering(numbering).items()}

    def node(self, label: int, numbering: str | None = None) -> int:
        """The node index of `label` in `numbering`; ValueError naming the label if none."""
        table = self._numbering(numbering)
        if label not in table:
            raise InvalidValue(
                f"robot {self.name!r}: no node {label} in numbering {numbering or self.numbering!r} "
                f"(labels are {min(table)}..{max(table)})")
        return table[label]

    def _numbering(self, numbering: str | None) -> dict[int, int]:
        if numbering is None or numbering == self.numbering:
            return {lab: i for i, lab in enumerate(self.labels)}
        if numbering not in self.numberings:
            known = ", ".join([self.numbering, *self.numberings])
            raise InvalidValue(f"robot {self.name!r}: unknown numbering {numbering!r} (known: {known})")
        return self.numberings[numbering]

    def edge_index(self, a: int, b: int) -> int:
        """Index of the edge joining node indices a and b; ValueError if it is not a cable."""
        key = (min(a, b), max(a, b))
        idx = self._edge_lookup.get(key)
        if idx is None:
            raise InvalidValue(f"robot {self.name!r}: nodes {self.labels[a]} and {self.labels[b]} "
                             f"are not joined by a cable")
        return idx

    def parse_edge(self, text: str, numbering: str | None = None) -> int:
        """Edge index of a name like "1-5" in `numbering`; ValueError saying what is wrong."""
        parts = str(text).replace(" ", "").split("-")
        if len(parts) != 2 or not all(p.isdigit() for p in parts):
            raise InvalidValue(f"edge {text!r} is not of the form 'A-B' (two node labels)")
        a, b = (self.node(int(p), numbering) for p in parts)
        try:
            return self.edge_index(a, b)
        except TenslabError:
            raise InvalidValue(f"robot {self.name!r}: edge {text!r} ({numbering or self.numbering}) "
                             f"is not a cable of the robot") from None

    @functools.cached_property
    def _edge_lookup(self) -> dict[tuple[int, int], int]:
        return {(min(a, b), max(a, b)): e for e, (a, b) in enumerate(self.edges.tolist())}

    def polygon_type(self, nodes) -> str | None:
        """The polygon type holding exactly this node set, or None."""
        want = frozenset(nodes)
        for kind, polys in self.polygons.items():
            if any(frozenset(p) == want for p in polys):
                return kind
        return None

    def mirror_edges(self) -> np.ndarray:
        """Edge permutation induced by the mirror map."""
        if self.mirror is None:
            raise TenslabError(f"robot {self.name!r} has no mirror map")
        return self._mirror_edges

    def mirror_symmetric(self, d: np.ndarray) -> np.ndarray:
        """d [..., n_edges] with each mirror pair set to the value of its lower-indexed edge."""
        mirror = self.mirror_edges()
        d = np.asarray(d, dtype=float)
        return np.where(np.arange(self.n_edges) < mirror, d, d[..., mirror])

    @functools.cached_property
    def _mirror_edges(self) -> np.ndarray:
        perm = np.array([self.edge_index(self.mirror[a], self.mirror[b]) for a, b in self.edges])
        perm.flags.writeable = False
        return perm

    def with_springs(self, spring_k=None, spring_l0=None, name_suffix="") -> "Robot":
        """A copy with other spring parameters ([n_edges, springs_per_edge] or broadcastable)."""
        shape = self.spring_k.shape
        k = self.spring_k if spring_k is None else np.broadcast_to(np.asarray(spring_k, float), shape).copy()
        l0 = self.spring_l0 if spring_l0 is None else np.broadcast_to(np.asarray(spring_l0, float), shape).copy()
        return dataclasses.replace(self, spring_k=k, spring_l0=l0, name=self.name + name_suffix)


def load_robot_file(path: str | Path) -> Robot:
    """Load and validate a robot definition; RobotFileError names the file and key."""
    from ..fileio import read_toml
    path = Path(path)
    data = read_toml(path, RobotFileError, missing="no such robot file")
    from .validate import build_robot  # local: validation is long and only needed here
    return build_robot(data, str(path))
