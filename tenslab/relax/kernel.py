"""The compiled dynamic-relaxation kernel (numba, cached on disk): pure numerics, no I/O.

One sample is relaxed by `relax_one`; `relax_many` runs samples in parallel over the
machine's cores. Every array is float64 (float32 cannot reach a 1e-6 N tolerance).

The scheme is PAPER.md's kinetic-damping DR (eqs 3-9, 12-14) with the rods treated as
exact constraints instead of eq 13's explicit rod force:

* spring forces (eq 9 with eqs 10/11 folded into an effective spring per edge: tension
  k_eff * max(L - rest, 0), rest = d + sum of the springs' l0);
* the rod removes the part of its end forces that would stretch or compress it; what
  remains is the residual force that drives the motion and measures equilibrium;
* velocity update (eqs 3, 5), with the along-rod relative velocity removed;
* position update (eq 4), then each rod is projected back to its exact length about its
  midpoint (exact in one pass: every node is on exactly one rod and both ends of a rod have
  the same mass). Taken literally, eq 13 lets rods drift by millimetres (see
  `tenslab.relax.literal`), which moves the equilibrium;
* kinetic damping (eq 6): when the kinetic energy drops, the peak was passed: the
  configuration is moved back to the estimated peak (Barnes' correction, a quadratic fit
  through the last three energies) and every velocity is zeroed, restarting with eq 5.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

CONVERGED, MAX_ITER, DIVERGED, NOT_FINITE = 0, 1, 2, 3
# fastmath without "nnan"/"ninf": divergence checks must still see NaN and inf
FAST = {"nsz", "arcp", "contract", "afn", "reassoc"}


@njit(cache=True, inline="always", fastmath=FAST)
def _between(x, a, b):
    """Vector from node a to node b and its length."""
    dx = x[b, 0] - x[a, 0]
    dy = x[b, 1] - x[a, 1]
    dz = x[b, 2] - x[a, 2]
    return dx, dy, dz, math.sqrt(dx * dx + dy * dy + dz * dz)


@njit(cache=True, inline="always", fastmath=FAST)
def _push(arr, a, b, c, dx, dy, dz):
    """arr[a] += c * (dx, dy, dz); arr[b] -= the same: an equal and opposite pair."""
    arr[a, 0] += c * dx
    arr[a, 1] += c * dy
    arr[a, 2] += c * dz
    arr[b, 0] -= c * dx
    arr[b, 1] -= c * dy
    arr[b, 2] -= c * dz


@njit(cache=True, inline="always", fastmath=FAST)
def _residual_forces(x, rods, edges, k, rest, forces):
    """Residual force per node after the rods have taken their axial share; returns max |R_i|."""
    forces[:] = 0.0
    for e in range(edges.shape[0]):
        i, j = edges[e, 0], edges[e, 1]
        dx, dy, dz, length = _between(x, i, j)
        stretch = length - rest[e]
        if stretch > 0.0 and length > 0.0:
            _push(forces, i, j, k[e] * stretch / length, dx, dy, dz)  # eq 9: pulls i towards j
    worst = 0.0
    for r in range(rods.shape[0]):
        a, b = rods[r, 0], rods[r, 1]
        ex, ey, ez, norm = _between(x, a, b)
        if norm > 0.0:
            ex, ey, ez = ex / norm, ey / norm, ez / norm
        # the rod carries the antisymmetric axial part of its end forces (eqs 12-14)
        fa = forces[a, 0] * ex + forces[a, 1] * ey + forces[a, 2] * ez
        fb = forces[b, 0] * ex + forces[b, 1] * ey + forces[b, 2] * ez
        _push(forces, a, b, -0.5 * (fa - fb), ex, ey, ez)
        for n in (a, b):
            f2 = forces[n, 0] ** 2 + forces[n, 1] ** 2 + forces[n, 2] ** 2
            if f2 > worst:
                worst = f2
    return math.sqrt(worst)


@njit(cache=True, inline="always", fastmath=FAST)
def _project_rods(x, rods, rod_length):
    """Put every rod back to its exact length about its midpoint."""
    for r in range(rods.shape[0]):
        a, b = rods[r, 0], rods[r, 1]
        ex, ey, ez, norm = _between(x, a, b)
        if norm > 0.0:  # coincident ends have no direction to restore; forces separate them
            _push(x, a, b, 0.5 * (norm - rod_length[r]) / norm, ex, ey, ez)


@njit(cache=True, inline="always", fastmath=FAST)
def _remove_axial_velocity(x, v, rods):
    """Rigid rods: the ends of a rod have the same velocity along it."""
    for r in range(rods.shape[0]):
        a, b = rods[r, 0], rods[r, 1]
        ex, ey, ez, norm = _between(x, a, b)
        if norm > 0.0:
            ex, ey, ez = ex / norm, ey / norm, ez / norm
            c = 0.5 * ((v[b, 0] - v[a, 0]) * ex + (v[b, 1] - v[a, 1]) * ey + (v[b, 2] - v[a, 2]) * ez)
            _push(v, a, b, c, ex, ey, ez)


@njit(cache=True, fastmath=FAST)
def relax_one(x, rods, edges, k, rest, rod_length, mass, dt, tol, max_iter, blowup):
    """Relax positions `x` [n_nodes, 3] in place.

    Returns (status, iterations, kinetic-energy resets, final max residual force in N).
    `blowup` is the distance from the start's centroid beyond which the run counts as
    diverged.
    """
    n = x.shape[0]
    v = np.zeros_like(x)
    forces = np.empty_like(x)
    cx, cy, cz = 0.0, 0.0, 0.0
    for i in range(n):
        cx += x[i, 0] / n
        cy += x[i, 1] / n
        cz += x[i, 2] / n
    _project_rods(x, rods, rod_length)
    ke_prev, ke_prev2 = 0.0, 0.0
    fresh = True  # velocities were just zeroed: next update is eq 5's half step
    resets = 0
    residual = _residual_forces(x, rods, edges, k, rest, forces)
    for it in range(max_iter):
        if not math.isfinite(residual):
            return NOT_FINITE, it, resets, residual
        if residual < tol:
            return CONVERGED, it, resets, residual
        h = 0.5 * dt / mass if fresh else dt / mass
        ke = 0.0
        for i in range(n):
            for c in range(3):
                v[i, c] += h * forces[i, c]
        _remove_axial_velocity(x, v, rods)
        for i in range(n):
            ke += v[i, 0] ** 2 + v[i, 1] ** 2 + v[i, 2] ** 2
        ke *= 0.5 * mass
        if not fresh and ke < ke_prev:
            # Kinetic-energy peak passed (eq 6). Barnes' correction: a parabola through the
            # last three energies (half steps -1, 0, +1 around the previous one) puts the
            # peak at s; move back to it along the previous velocity v - h*F, then restart.
            denom = ke_prev2 - 2.0 * ke_prev + ke
            s = 0.5 * (ke_prev2 - ke) / denom if denom < 0.0 else 0.0
            back = dt * min(max(0.5 - s, 0.0), 1.0)
            for i in range(n):
                for c in range(3):
                    x[i, c] -= back * (v[i, c] - h * forces[i, c])
            _project_rods(x, rods, rod_length)
            v[:] = 0.0
            fresh = True
            resets += 1
            ke_prev, ke_prev2 = 0.0, 0.0
        else:
            for i in range(n):
                for c in range(3):
                    x[i, c] += dt * v[i, c]
            _project_rods(x, rods, rod_length)
            fresh = False
            ke_prev2, ke_prev = ke_prev, ke
        for i in range(n):
            d2 = (x[i, 0] - cx) ** 2 + (x[i, 1] - cy) ** 2 + (x[i, 2] - cz) ** 2
            if not d2 < blowup * blowup:  # also catches NaN
                return DIVERGED if math.isfinite(d2) else NOT_FINITE, it + 1, resets, residual
        residual = _residual_forces(x, rods, edges, k, rest, forces)
    return MAX_ITER, max_iter, resets, residual


def _relax_batch(x, rods, edges, k, rest, rod_length, mass, dt, tol, max_iter, blowup,
                 status, iterations, resets, residual):
    """`relax_one` over a batch: x [B, n_nodes, 3], k and rest [B, n_edges], dt [B]."""
    for b in prange(x.shape[0]):
        s, it, nr, res = relax_one(x[b], rods, edges, k[b], rest[b], rod_length, mass, dt[b],
                                   tol, max_iter, blowup)
        status[b] = s
        iterations[b] = it
        resets[b] = nr
        residual[b] = res


# One body, compiled twice: threads pay off only for larger batches (starting them costs more
# than a whole small solve, and far more on a loaded machine).
relax_many = njit(cache=True, parallel=True, fastmath=FAST)(_relax_batch)
relax_serial = njit(cache=True, fastmath=FAST)(_relax_batch)
PARALLEL_FROM = 16  # batch size from which `relax_many` is used
