"""The heuristic: signed distance from the ground projection of the centre of mass (GCoM) to
the rotation axis of the base polygon (PAPER.md "The heuristic"), batched.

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
base, or every polygon of the step's base type with every side (PAPER.md: "take the
minimum over all outer polygons of the base's type and all their edges"). A side counts
as an axis of a step only if the polygon beyond it is of the step's landing type: for CO
and PD that is every side; for OC, OO and DP it keeps e.g. an OC search from scoring a
roll over an open triangle's missing edge (which is an OO step).
"""

from __future__ import annotations

import dataclasses
import numpy as np

from ..errors import TenslabError
from .polygons import beyond, find_polygon, labels as _labels, polygon_sides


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


def candidates(robot, step: str | None = None, base=None, axis=None, numbering=None) -> Candidates:
    """Candidates of a step: fixed base and axis, a fixed base (any of its axes), or all bases.

    step: a step type of the robot ("CO", "PD", ...); None allows any side of `base`.
    base, axis: node indices (any order; an axis given as (b, a) is reported as given).
    numbering: the numbering error messages name nodes in.
    """
    if step is not None and step not in robot.steps:
        raise TenslabError(f"unknown step type {step!r} for {robot.name} (step types: {', '.join(robot.steps)})")
    base_type, landing_type = robot.steps[step] if step else (None, None)
    if base is None:
        if axis is not None:
            raise TenslabError("an axis needs a base polygon")
        if base_type is None:
            raise TenslabError("give a step type or a base polygon")
        polys = [tuple(p) for p in robot.polygons[base_type]]
    else:
        poly = find_polygon(robot, base, numbering)
        kind = robot.polygon_type(poly)
        if base_type is not None and kind != base_type:
            raise TenslabError(f"base {_labels(robot, base, numbering)} is a {kind}; a {step} step starts on a {base_type}")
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
                        f"{'no polygon' if nxt is None else 'a ' + nxt[0]}; a {step} step lands on a {landing_type}")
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
    x = np.asarray(positions, dtype=float)
    com = x.mean(axis=1)  # equal node masses
    corners = x[:, cand.polygons]  # [B, K, n, 3]
    centroid = corners.mean(axis=2)
    normal = np.cross(corners, np.roll(corners, -1, axis=2)).sum(axis=2)  # Newell: twice the area vector
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    n, c = normal[:, cand.poly_of], centroid[:, cand.poly_of]  # [B, M, 3]

    def on_plane(p):
        return p - np.sum((p - c) * n, axis=-1, keepdims=True) * n

    a, b = on_plane(x[:, cand.axes[:, 0]]), on_plane(x[:, cand.axes[:, 1]])
    g = on_plane(com[:, None, :])
    u = b - a
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    w = np.cross(n, u)
    w *= np.sign(np.sum((c - a) * w, axis=-1, keepdims=True))  # towards the inside
    along = np.sum((g - 0.5 * (a + b)) * u, axis=-1)
    inward = np.sum((g - a) * w, axis=-1)
    return along, inward


def evaluate(positions: np.ndarray, cand: Candidates, converged: np.ndarray | None = None) -> Heuristic:
    """The heuristic of a batch of relaxed shapes [B, N, 3]; non-converged samples get +inf."""
    along, inward = axis_frames(positions, cand)
    best = np.argmin(inward, axis=1)
    rows = np.arange(len(best))
    value = inward[rows, best]
    if converged is not None:
        value = np.where(converged, value, np.inf)
    return Heuristic(cand, value, best, np.stack([along[rows, best], inward[rows, best]], axis=1))
