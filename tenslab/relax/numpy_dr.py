"""The kernel's scheme for one free-floating sample, in numpy: for a process too short to pay
numba's start-up (issue 22 item 10).

`tenslab relax` is a process that makes two single solves and ends. Loading numba and its
cached machine code costs it about a second, where the solves themselves take tens of
microseconds compiled and tens of milliseconds here. This is `kernel.relax_one` step for
step (the same forces, the rods as constraints, the same kinetic damping and Barnes'
correction, the same stopping rules), vectorised over the nodes and rods instead of compiled,
for the case a one-off solve has: the full model (no mirror half), no ground. It does not
import numba. Results agree with the kernel's to the solver's tolerance, not bit for bit
(the kernel is compiled with fastmath, which reorders sums): tests/test_relax_numpy.py.
"""

from __future__ import annotations

import math

import numpy as np

from .status import CONVERGED, DIVERGED, MAX_ITER, NOT_FINITE


def supports(rods, edges, ground: bool) -> bool:
    """Can this path relax the problem? The full model without a ground only."""
    return not ground and not rods[:, 2].any() and not edges[:, 2].any()


def relax_one(x, rods, edges, k, rest, rod_length, mass, dt, tol, max_iter, blowup, load):
    """Relax positions `x` [n_nodes, 3] in place; returns (status, iterations, resets, residual)
    as kernel.relax_one does."""
    ea, eb = edges[:, 0], edges[:, 1]
    ra, rb = rods[:, 0], rods[:, 1]
    n = x.shape[0]
    v = np.zeros_like(x)
    centre = x.mean(axis=0)
    _project(x, ra, rb, rod_length)
    ke_prev, ke_prev2, fresh, resets = 0.0, 0.0, True, 0
    forces = _forces(x, ea, eb, k, rest, load, n)
    axes, residual = _constrain(x, forces, ra, rb, None)
    for it in range(max_iter):
        if not math.isfinite(residual):
            return NOT_FINITE, it, resets, residual
        if residual < tol:
            return CONVERGED, it, resets, residual
        h = 0.5 * dt / mass if fresh else dt / mass
        v += h * forces
        _constrain(x, v, ra, rb, axes)
        ke = 0.5 * mass * float(np.einsum("ij,ij->", v, v))
        if not fresh and ke < ke_prev:
            # the kinetic-energy peak passed (eq 6): back to it along the last velocity (Barnes)
            denom = ke_prev2 - 2.0 * ke_prev + ke
            s = 0.5 * (ke_prev2 - ke) / denom if denom < 0.0 else 0.0
            back = dt * min(max(0.5 - s, 0.0), 1.0)
            x -= back * (v - h * forces)
            v[:] = 0.0
            fresh, resets = True, resets + 1
            ke_prev, ke_prev2 = 0.0, 0.0
        else:
            x += dt * v
            fresh = False
            ke_prev2, ke_prev = ke_prev, ke
        _project(x, ra, rb, rod_length)
        d2 = np.einsum("ij,ij->i", x - centre, x - centre)
        if not (d2 < blowup * blowup).all():  # also catches NaN
            return (DIVERGED if np.isfinite(d2).all() else NOT_FINITE), it + 1, resets, residual
        forces = _forces(x, ea, eb, k, rest, load, n)
        axes, residual = _constrain(x, forces, ra, rb, None)
    return MAX_ITER, max_iter, resets, residual


def _forces(x, ea, eb, k, rest, load, n):
    """Spring forces (eq 9, tension only) plus the constant load on every node."""
    dx = x[eb] - x[ea]
    length = np.sqrt(np.einsum("ij,ij->i", dx, dx))
    stretch = length - rest
    t = np.where((stretch > 0.0) & (length > 0.0), k * stretch / np.where(length > 0.0, length, 1.0), 0.0)
    pull = t[:, None] * dx
    forces = np.empty((n, 3))
    for c in range(3):  # bincount: the scatter-add np.add.at does, several times faster
        forces[:, c] = load[c] + np.bincount(ea, pull[:, c], n) - np.bincount(eb, pull[:, c], n)
    return forces


def _constrain(x, f, ra, rb, axes):
    """Project f at every rod's ends onto the motions the rod allows (its length fixed), in place.

    axes None: the forces' pass, which takes each rod's unit vector from x and returns it;
    else the velocities' pass, with the forces' axes. Returns (axes, largest |f| on a node)."""
    if axes is None:
        e = x[rb] - x[ra]
        norm = np.sqrt(np.einsum("ij,ij->i", e, e))
        axes = e / np.where(norm > 0.0, norm, 1.0)[:, None]
    lam = 0.5 * np.einsum("ij,ij->i", f[rb] - f[ra], axes)
    f[ra] += lam[:, None] * axes  # every node is on exactly one rod: no index repeats
    f[rb] -= lam[:, None] * axes
    return axes, float(np.sqrt(np.max(np.einsum("ij,ij->i", f, f))))


def _project(x, ra, rb, rod_length):
    """Every rod back to its exact length about its midpoint."""
    e = x[rb] - x[ra]
    norm = np.sqrt(np.einsum("ij,ij->i", e, e))
    s = np.where(norm > 0.0, 0.5 * (norm - rod_length) / np.where(norm > 0.0, norm, 1.0), 0.0)
    x[ra] += s[:, None] * e
    x[rb] -= s[:, None] * e
