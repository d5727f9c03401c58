"""The heuristic: signed distance from the ground projection of the centre of mass (GCoM) to
the rotation axis of the base polygon (docs/paper.md "The heuristic"), batched.

The relaxed shape floats free, so each candidate base polygon is put on the ground in turn:

* ground plane: through the polygon's centroid, normal = Newell's normal of its vertex
  cycle (exact for a triangle; for a rectangle that the actuation warped out of plane, the
  plane closest to all four corners in the sense of the area vector);
* GCoM: the centre of mass (equal node masses) projected along that normal;
* axis: a side of the polygon, its end nodes projected onto the plane;
* value: in-plane signed distance from the GCoM to the axis line, positive on the side of
  the polygon's centroid (inside), zero on the axis, negative beyond it.

The GCoM is reported in the axis frame of the ground plane: x along the axis from its first
node to its second (origin at the axis midpoint), y towards the inside of the polygon, so
y is the heuristic itself.

Which (polygon, axis) pairs are scored is a `Candidates`: one fixed pair, every side of one
base, or every polygon of the step's base type with every side (docs/paper.md "The heuristic": "take the
minimum over all outer polygons of the base's type and all their edges"). A side counts
as an axis of a step only if the polygon beyond it is of the step's landing type: for CO
and PD that is every side; for OC, OO and DP it keeps e.g. an OC search from scoring a
roll over an open triangle's missing edge (which is an OO step).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numba import njit

from ..errors import TenslabError
from .polygons import a_kind as _a
from .polygons import beyond, find_polygon, polygon_sides
from .polygons import labels as _labels


@dataclasses.dataclass(frozen=True)
class Candidates:
    """The (base polygon, axis) pairs a heuristic takes the minimum over; all polygons one size."""

    polygons: np.ndarray  # [K, n] node indices, cyclic order
    poly_of: np.ndarray  # [M] candidate -> polygon row
    axes: np.ndarray  # [M, 2] axis end nodes, in the polygon's cyclic order

    def base(self, m: int) -> tuple[int, ...]:
        return tuple(int(v) for v in self.polygons[self.poly_of[m]])

    def axis(self, m: int) -> tuple[int, int]:
        return int(self.axes[m, 0]), int(self.axes[m, 1])


def candidates(robot, step: str | None = None, base=None, axis=None, numbering=None,
               kind: str | None = None) -> Candidates:
    """Candidates of a step: fixed base and axis, a fixed base (any of its axes), or all bases.

    step: a step type of the robot ("CO", "PD", ...); None allows any side of `base`.
    kind: with neither step nor base, every polygon of this type with every side.
    base, axis: node indices (any order; an axis given as (b, a) is reported as given).
    numbering: the numbering error messages name nodes in.
    """
    if step is not None and step not in robot.steps:
        raise TenslabError(f"unknown step type {step!r} for {robot.name} (step types: {', '.join(robot.steps)})")
    base_type, landing_type = robot.steps[step] if step else (None, None)
    if base is None:
        if axis is not None:
            raise TenslabError("an axis needs a base polygon")
        base_type = base_type or kind
        if base_type not in robot.polygons:
            raise TenslabError(f"give a step type or a base polygon (polygon types: {', '.join(robot.polygons)})")
        polys = [tuple(p) for p in robot.polygons[base_type]]
    else:
        poly = find_polygon(robot, base, numbering)
        kind = robot.polygon_type(poly)
        if base_type is not None and kind != base_type:
            raise TenslabError(f"base {_labels(robot, base, numbering)} is {_a(kind)}; {step} steps start on {_a(base_type)}")
        polys = [poly]
    rows, poly_of, axes = [], [], []
    for k, poly in enumerate(polys):
        for side in polygon_sides(poly):
            if axis is not None:
                if frozenset(side) != frozenset(axis):
                    continue
                side = tuple(axis)
            nxt = beyond(robot, poly, side)
            if landing_type is not None and (nxt is None or nxt[0] != landing_type):
                if axis is not None:
                    raise TenslabError(
                        f"axis {_labels(robot, axis, numbering)} of base {_labels(robot, poly, numbering)} leads to "
                        f"{'no polygon' if nxt is None else _a(nxt[0])}; {step} steps land on {_a(landing_type)}")
                continue
            poly_of.append(k)
            axes.append(side)
        rows.append(poly)
    if axis is not None and not axes:
        raise TenslabError(f"axis {_labels(robot, axis, numbering)} is not a side of the base polygon {_labels(robot, base, numbering)}")
    return Candidates(np.array(rows, dtype=np.int64), np.array(poly_of, dtype=np.int64),
                      np.array(axes, dtype=np.int64).reshape(-1, 2))


@dataclasses.dataclass(frozen=True)
class Heuristic:
    """The heuristic over a batch: the minimum over the candidates, and where it was taken."""

    candidates: Candidates
    value: np.ndarray  # [B] m, +inf where the relaxation did not converge
    best: np.ndarray  # [B] candidate index of the minimum
    gcom: np.ndarray  # [B, 2] GCoM in the axis frame of the best candidate, m

    def __len__(self) -> int:
        return len(self.value)

    def base(self, i: int) -> tuple[int, ...]:
        return self.candidates.base(int(self.best[i]))

    def axis(self, i: int) -> tuple[int, int]:
        return self.candidates.axis(int(self.best[i]))


def axis_frames(positions: np.ndarray, cand: Candidates) -> tuple[np.ndarray, np.ndarray]:
    """GCoM of every sample on every candidate, in the candidate's axis frame.

    positions [B, N, 3] -> (along [B, M], inward [B, M]); inward is the signed distance.
    """
    x = np.ascontiguousarray(positions, dtype=np.float64)
    along = np.empty((x.shape[0], len(cand.axes)))
    inward = np.empty_like(along)
    _axis_frames(x, cand.polygons, cand.poly_of, cand.axes, along, inward)
    return along, inward


@njit(cache=True, inline="always")
def _dot(p, q):
    return p[0] * q[0] + p[1] * q[1] + p[2] * q[2]


@njit(cache=True, inline="always")
def _onto_plane(p, c, n, out):
    """out = p projected along n onto the plane through c with unit normal n."""
    t = (p[0] - c[0]) * n[0] + (p[1] - c[1]) * n[1] + (p[2] - c[2]) * n[2]
    for i in range(3):
        out[i] = p[i] - t * n[i]


@njit(cache=True)
def _axis_frames(x, polygons, poly_of, axes, along, inward):
    """Compiled, allocation-free in the loops: numpy temporaries cost more than the math."""
    n_nodes, n_sides = x.shape[1], polygons.shape[1]
    normal = np.empty((polygons.shape[0], 3))
    centroid = np.empty((polygons.shape[0], 3))
    work = np.empty((7, 3))
    com, a, b, g, u, w, r = work[0], work[1], work[2], work[3], work[4], work[5], work[6]
    for s in range(x.shape[0]):
        for c in range(3):
            com[c] = 0.0
            for i in range(n_nodes):
                com[c] += x[s, i, c]
            com[c] /= n_nodes  # equal node masses
        for k in range(polygons.shape[0]):
            normal[k] = 0.0
            centroid[k] = 0.0
            for i in range(n_sides):  # Newell's normal: twice the polygon's area vector
                p, q = x[s, polygons[k, i]], x[s, polygons[k, (i + 1) % n_sides]]
                normal[k, 0] += p[1] * q[2] - p[2] * q[1]
                normal[k, 1] += p[2] * q[0] - p[0] * q[2]
                normal[k, 2] += p[0] * q[1] - p[1] * q[0]
                for c in range(3):
                    centroid[k, c] += p[c] / n_sides
            norm = np.sqrt(_dot(normal[k], normal[k]))
            for c in range(3):
                normal[k, c] /= norm
        for m in range(axes.shape[0]):
            nk, ck = normal[poly_of[m]], centroid[poly_of[m]]
            _onto_plane(x[s, axes[m, 0]], ck, nk, a)
            _onto_plane(x[s, axes[m, 1]], ck, nk, b)
            _onto_plane(com, ck, nk, g)
            for c in range(3):
                u[c] = b[c] - a[c]
            norm = np.sqrt(_dot(u, u))
            for c in range(3):
                u[c] /= norm
            w[0] = nk[1] * u[2] - nk[2] * u[1]  # in the plane, perpendicular to the axis
            w[1] = nk[2] * u[0] - nk[0] * u[2]
            w[2] = nk[0] * u[1] - nk[1] * u[0]
            for c in range(3):
                r[c] = ck[c] - a[c]
            sign = 1.0 if _dot(r, w) >= 0.0 else -1.0  # w points to the inside
            for c in range(3):
                r[c] = g[c] - 0.5 * (a[c] + b[c])
            along[s, m] = _dot(r, u)
            for c in range(3):
                r[c] = g[c] - a[c]
            inward[s, m] = sign * _dot(r, w)


def evaluate(positions: np.ndarray, cand: Candidates, converged: np.ndarray | None = None) -> Heuristic:
    """The heuristic of a batch of relaxed shapes [B, N, 3]; non-converged samples get +inf."""
    along, inward = axis_frames(positions, cand)
    best = np.argmin(inward, axis=1)
    rows = np.arange(len(best))
    value = inward[rows, best]
    if converged is not None:
        value = np.where(converged, value, np.inf)
    return Heuristic(cand, value, best, np.stack([along[rows, best], inward[rows, best]], axis=1))
