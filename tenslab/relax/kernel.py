"""The compiled dynamic-relaxation kernel (numba, cached on disk): pure numerics, no I/O.

One sample is relaxed by `relax_one`; `relax_many` runs samples in parallel over the
machine's cores. Every array is float64 (float32 cannot reach a 1e-6 N tolerance).

The scheme is PAPER.md's kinetic-damping DR (eqs 3-9, 12-14) with the rods treated as
exact constraints instead of eq 13's explicit rod force:

* spring forces (eq 9 with eqs 10/11 folded into an effective spring per edge: tension
  k_eff * max(L - rest, 0), rest = d + sum of the springs' l0), plus a constant load per
  node (gravity, when the scene has it);
* constraints take their share of the forces: for each rod (every node is on exactly one
  rod, so the rods are independent blocks) the forces at its two ends are projected onto
  the motions the rod allows (its length fixed; with a ground, z >= 0 at an end that
  touches it, released when the ground would have to pull). What remains is the residual
  force that drives the motion and measures equilibrium;
* velocity update (eqs 3, 5), projected the same way;
* position update (eq 4), then each rod is put back to its exact length about its
  midpoint and nothing is left below the ground. Taken literally, eq 13 lets rods drift by
  millimetres (see `tenslab.relax.literal`), which moves the equilibrium;
* kinetic damping (eq 6): when the kinetic energy drops, the peak was passed: the
  configuration is moved back to the estimated peak (Barnes' correction, a quadratic fit
  through the last three energies) and every velocity is zeroed, restarting with eq 5.

Edges and rods are rows (a, b, mirrored). mirrored = 1 means the far end b is the mirror
image of node b in the plane x = 0 and receives nothing: that is how the half-model of a
mirror-symmetric robot is written (only one node of each mirror pair is simulated; a rod
from a node to its own image is the row (a, a, 1)). The full model has mirrored = 0
everywhere.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

CONVERGED, MAX_ITER, DIVERGED, NOT_FINITE = 0, 1, 2, 3
# fastmath without "nnan"/"ninf": divergence checks must still see NaN and inf
FAST = {"nsz", "arcp", "contract", "afn", "reassoc"}


CONTACT = 1e-12  # m: a node at z <= CONTACT touches the ground


@njit(cache=True, inline="always", fastmath=FAST)
def _between(x, a, b, mirrored):
    """Vector from node a to node b (or to b's mirror image in x = 0) and its length."""
    bx = -x[b, 0] if mirrored else x[b, 0]
    dx = bx - x[a, 0]
    dy = x[b, 1] - x[a, 1]
    dz = x[b, 2] - x[a, 2]
    return dx, dy, dz, math.sqrt(dx * dx + dy * dy + dz * dz)


@njit(cache=True, inline="always", fastmath=FAST)
def _edge_forces(x, edges, k, rest, load, forces):
    """Spring forces (eq 9) plus the constant load on every node."""
    for i in range(x.shape[0]):
        for c in range(3):
            forces[i, c] = load[c]
    for e in range(edges.shape[0]):
        i, j, mirrored = edges[e, 0], edges[e, 1], edges[e, 2]
        dx, dy, dz, length = _between(x, i, j, mirrored)
        stretch = length - rest[e]
        if stretch > 0.0 and length > 0.0:
            t = k[e] * stretch / length  # pulls i towards j (and j towards i)
            forces[i, 0] += t * dx
            forces[i, 1] += t * dy
            forces[i, 2] += t * dz
            if not mirrored:
                forces[j, 0] -= t * dx
                forces[j, 1] -= t * dy
                forces[j, 2] -= t * dz


@njit(cache=True, inline="always", fastmath=FAST)
def _solve3(a00, a01, a02, a11, a12, a22, r0, r1, r2):
    """Solve a symmetric 3x3 system by Cramer's rule."""
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    det = a00 * c00 + a01 * c01 + a02 * c02
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    return ((c00 * r0 + c01 * r1 + c02 * r2) / det,
            (c01 * r0 + c11 * r1 + c12 * r2) / det,
            (c02 * r0 + c12 * r1 + c22 * r2) / det)


@njit(cache=True, inline="always", fastmath=FAST)
def _constrain(x, f, rods, ground, contact, unilateral, axes):
    """Project f (forces or velocities) at every rod's ends onto the motions it allows.

    Rows of the rod block: its length (-e at a, +e at b) and, where an end touches the
    ground, z at that end. With `unilateral` (forces) a contact whose reaction would pull
    the node down is released, and `contact` records the contacts kept; velocities are
    projected with those contacts. The forces' pass stores every rod's unit vector in
    `axes` [n_rods, 3]; the velocities' pass (same positions) reads them back.
    Returns the largest |f| left on a node.
    """
    worst = 0.0
    for r in range(rods.shape[0]):
        a, b, mirrored = rods[r, 0], rods[r, 1], rods[r, 2]
        if unilateral:
            ex, ey, ez, norm = _between(x, a, b, mirrored)
            if norm > 0.0:
                ex, ey, ez = ex / norm, ey / norm, ez / norm
            axes[r, 0], axes[r, 1], axes[r, 2] = ex, ey, ez
        else:
            ex, ey, ez = axes[r, 0], axes[r, 1], axes[r, 2]
        if mirrored:  # a rod from a to its own image lies along x: it takes the x part
            f[a, 0] = 0.0
            if ground and (x[a, 2] <= CONTACT if unilateral else contact[a]):
                keep = f[a, 2] < 0.0 or not unilateral
                if keep:
                    f[a, 2] = 0.0
                contact[a] = keep
            elif unilateral:
                contact[a] = False
        else:
            ca = ground and (x[a, 2] <= CONTACT if unilateral else contact[a])
            cb = ground and (x[b, 2] <= CONTACT if unilateral else contact[b])
            l0, l1, l2 = 0.5 * ((f[b, 0] - f[a, 0]) * ex + (f[b, 1] - f[a, 1]) * ey + (f[b, 2] - f[a, 2]) * ez), 0.0, 0.0
            for _ in range(3 if ca or cb else 0):  # active set: drop a contact that would pull, solve again
                l0, l1, l2 = _solve3(2.0, -ez if ca else 0.0, ez if cb else 0.0,
                                     1.0, 0.0, 1.0,
                                     (f[b, 0] - f[a, 0]) * ex + (f[b, 1] - f[a, 1]) * ey + (f[b, 2] - f[a, 2]) * ez,
                                     f[a, 2] if ca else 0.0, f[b, 2] if cb else 0.0)
                if unilateral and ca and l1 > 0.0:
                    ca = False
                elif unilateral and cb and l2 > 0.0:
                    cb = False
                else:
                    break
            f[a, 0] += l0 * ex
            f[a, 1] += l0 * ey
            f[a, 2] += l0 * ez - l1
            f[b, 0] -= l0 * ex
            f[b, 1] -= l0 * ey
            f[b, 2] -= l0 * ez + l2
            if unilateral:
                contact[a] = ca
                contact[b] = cb
        for n in (a, b):
            f2 = f[n, 0] ** 2 + f[n, 1] ** 2 + f[n, 2] ** 2
            if f2 > worst:
                worst = f2
    return math.sqrt(worst)


@njit(cache=True, inline="always", fastmath=FAST)
def _project_positions(x, rods, rod_length, ground):
    """Every rod back to its exact length about its midpoint; nothing below the ground."""
    for r in range(rods.shape[0]):
        a, b, mirrored = rods[r, 0], rods[r, 1], rods[r, 2]
        if mirrored:
            x[a, 0] = 0.5 * rod_length[r] if x[a, 0] >= 0.0 else -0.5 * rod_length[r]
            continue
        ex, ey, ez, norm = _between(x, a, b, 0)
        if norm > 0.0:  # coincident ends have no direction to restore; forces separate them
            s = 0.5 * (norm - rod_length[r]) / norm
            sa, sb = s, s
            if ground:  # an end on the ground stays there: the other end takes the correction
                on_a, on_b = x[a, 2] <= CONTACT, x[b, 2] <= CONTACT
                if on_a and not on_b:
                    sa, sb = 0.0, 2.0 * s
                elif on_b and not on_a:
                    sa, sb = 2.0 * s, 0.0
            x[a, 0] += sa * ex
            x[a, 1] += sa * ey
            x[a, 2] += sa * ez
            x[b, 0] -= sb * ex
            x[b, 1] -= sb * ey
            x[b, 2] -= sb * ez
    if ground:
        for i in range(x.shape[0]):
            if x[i, 2] < 0.0:
                x[i, 2] = 0.0


@njit(cache=True, inline="always", fastmath=FAST)
def _closest_params(ax, ay, az, ux, uy, uz, bx, by, bz, vx, vy, vz):
    """Parameters (s, t) in [0, 1] of the closest points a + s u and b + t v of two segments
    (Ericson, Real-Time Collision Detection 5.1.9)."""
    rx, ry, rz = ax - bx, ay - by, az - bz
    a = ux * ux + uy * uy + uz * uz
    e = vx * vx + vy * vy + vz * vz
    f = vx * rx + vy * ry + vz * rz
    c = ux * rx + uy * ry + uz * rz
    b = ux * vx + uy * vy + uz * vz
    denom = a * e - b * b
    s = min(max((b * f - c * e) / denom, 0.0), 1.0) if denom > 1e-18 * a * e else 0.0
    t = (b * s + f) / e
    if t < 0.0:
        t = 0.0
        s = min(max(-c / a, 0.0), 1.0)
    elif t > 1.0:
        t = 1.0
        s = min(max((b - c) / a, 0.0), 1.0)
    return s, t


@njit(cache=True, inline="always", fastmath=FAST)
def _rod_contact_forces(x, rods, rod_length, pairs, contact_k, gap, forces):
    """Rod-rod contact: two rods' axes closer than `gap` push apart with contact_k x the overlap,
    at their closest points, shared between each rod's ends by where along it that point is.
    Pairs whose midpoints are further apart than half their lengths plus `gap` cannot touch and
    are skipped before the closest points (most pairs, most of the cost)."""
    for q in range(pairs.shape[0]):
        r1, r2 = pairs[q, 0], pairs[q, 1]
        a0, a1, b0, b1 = rods[r1, 0], rods[r1, 1], rods[r2, 0], rods[r2, 1]
        mx = 0.5 * (x[a0, 0] + x[a1, 0] - x[b0, 0] - x[b1, 0])
        my = 0.5 * (x[a0, 1] + x[a1, 1] - x[b0, 1] - x[b1, 1])
        mz = 0.5 * (x[a0, 2] + x[a1, 2] - x[b0, 2] - x[b1, 2])
        reach = 0.5 * (rod_length[r1] + rod_length[r2]) * 1.001 + gap  # 0.1 %: rods within the solver's tolerance
        if mx * mx + my * my + mz * mz > reach * reach:
            continue
        ux, uy, uz = x[a1, 0] - x[a0, 0], x[a1, 1] - x[a0, 1], x[a1, 2] - x[a0, 2]
        vx, vy, vz = x[b1, 0] - x[b0, 0], x[b1, 1] - x[b0, 1], x[b1, 2] - x[b0, 2]
        s, t = _closest_params(x[a0, 0], x[a0, 1], x[a0, 2], ux, uy, uz, x[b0, 0], x[b0, 1], x[b0, 2], vx, vy, vz)
        dx = x[a0, 0] + s * ux - x[b0, 0] - t * vx
        dy = x[a0, 1] + s * uy - x[b0, 1] - t * vy
        dz = x[a0, 2] + s * uz - x[b0, 2] - t * vz
        dist = math.sqrt(dx * dx + dy * dy + dz * dz)
        if dist >= gap or dist <= 0.0:
            continue
        push = contact_k * (gap - dist) / dist  # along d, from rod 2 towards rod 1
        fx, fy, fz = push * dx, push * dy, push * dz
        forces[a0, 0] += (1.0 - s) * fx
        forces[a0, 1] += (1.0 - s) * fy
        forces[a0, 2] += (1.0 - s) * fz
        forces[a1, 0] += s * fx
        forces[a1, 1] += s * fy
        forces[a1, 2] += s * fz
        forces[b0, 0] -= (1.0 - t) * fx
        forces[b0, 1] -= (1.0 - t) * fy
        forces[b0, 2] -= (1.0 - t) * fz
        forces[b1, 0] -= t * fx
        forces[b1, 1] -= t * fy
        forces[b1, 2] -= t * fz


@njit(cache=True, fastmath=FAST)
def relax_one(x, rods, edges, k, rest, rod_length, mass, dt, tol, max_iter, blowup, load, ground):
    """Relax positions `x` [n_nodes, 3] in place (no rod contact); see `_relax_core`."""
    return _relax_core(x, rods, edges, k, rest, rod_length, mass, dt, tol, max_iter, blowup, load, ground,
                       np.zeros((0, 2), np.int64), 0.0, 0.0)


@njit(cache=True, inline="always", fastmath=FAST)
def _relax_core(x, rods, edges, k, rest, rod_length, mass, dt, tol, max_iter, blowup, load, ground,
                pairs, contact_k, gap):
    """Relax positions `x` [n_nodes, 3] in place.

    Returns (status, iterations, kinetic-energy resets, final max residual force in N).
    `blowup` is the distance from the start's centroid beyond which the run counts as
    diverged; `load` [3] is a constant force on every node; `ground` adds z >= 0 contact.
    pairs [P, 2]: rod indices whose rods may touch (rod contact): rods closer than `gap` (two
    radii, axis to axis) are pushed apart by a penalty spring of stiffness `contact_k` (N/m).
    """
    n = x.shape[0]
    v = np.zeros_like(x)
    forces = np.empty_like(x)
    contact = np.zeros(n, dtype=np.bool_)
    axes = np.empty((rods.shape[0], 3))
    cx, cy, cz = 0.0, 0.0, 0.0
    for i in range(n):
        cx += x[i, 0] / n
        cy += x[i, 1] / n
        cz += x[i, 2] / n
    _project_positions(x, rods, rod_length, ground)
    ke_prev, ke_prev2 = 0.0, 0.0
    fresh = True  # velocities were just zeroed: next update is eq 5's half step
    resets = 0
    _edge_forces(x, edges, k, rest, load, forces)
    _rod_contact_forces(x, rods, rod_length, pairs, contact_k, gap, forces)
    residual = _constrain(x, forces, rods, ground, contact, True, axes)
    for it in range(max_iter):
        if not math.isfinite(residual):
            return NOT_FINITE, it, resets, residual
        if residual < tol:
            return CONVERGED, it, resets, residual
        h = 0.5 * dt / mass if fresh else dt / mass
        for i in range(n):
            for c in range(3):
                v[i, c] += h * forces[i, c]
        _constrain(x, v, rods, ground, contact, False, axes)
        ke = 0.0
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
            v[:] = 0.0
            fresh = True
            resets += 1
            ke_prev, ke_prev2 = 0.0, 0.0
        else:
            for i in range(n):
                for c in range(3):
                    x[i, c] += dt * v[i, c]
            fresh = False
            ke_prev2, ke_prev = ke_prev, ke
        _project_positions(x, rods, rod_length, ground)
        for i in range(n):
            d2 = (x[i, 0] - cx) ** 2 + (x[i, 1] - cy) ** 2 + (x[i, 2] - cz) ** 2
            if not d2 < blowup * blowup:  # also catches NaN
                return DIVERGED if math.isfinite(d2) else NOT_FINITE, it + 1, resets, residual
        _edge_forces(x, edges, k, rest, load, forces)
        _rod_contact_forces(x, rods, rod_length, pairs, contact_k, gap, forces)
        residual = _constrain(x, forces, rods, ground, contact, True, axes)
    return MAX_ITER, max_iter, resets, residual


@njit(cache=True, inline="always", fastmath=FAST)
def _solve_sample(b, x, rods, edges, k, rest, rod_length, mass, dt, tol, max_iter, blowup, load, ground,
                  status, iterations, resets, residual):
    """Sample b of a batch: x [B, n_nodes, 3], k and rest [B, n_edges], dt [B]; outputs [B]."""
    s, it, nr, res = relax_one(x[b], rods, edges, k[b], rest[b], rod_length, mass, dt[b],
                               tol, max_iter, blowup, load, ground)
    status[b] = s
    iterations[b] = it
    resets[b] = nr
    residual[b] = res


# Two functions, not one body compiled twice: numba's disk cache keys on the function, so a
# parallel and a serial build of the same function would load each other's machine code.
# Threads pay off only for larger batches (starting them costs more than a small solve).
@njit(cache=True, parallel=True, fastmath=FAST)
def relax_many(x, rods, edges, k, rest, rod_length, mass, dt, tol, max_iter, blowup, load, ground,
               status, iterations, resets, residual):
    """The batch over the machine's cores."""
    for b in prange(x.shape[0]):
        _solve_sample(b, x, rods, edges, k, rest, rod_length, mass, dt, tol, max_iter, blowup, load, ground,
                      status, iterations, resets, residual)


@njit(cache=True, fastmath=FAST)
def relax_serial(x, rods, edges, k, rest, rod_length, mass, dt, tol, max_iter, blowup, load, ground,
                 status, iterations, resets, residual):
    """The batch on one core."""
    for b in range(x.shape[0]):
        _solve_sample(b, x, rods, edges, k, rest, rod_length, mass, dt, tol, max_iter, blowup, load, ground,
                      status, iterations, resets, residual)


@njit(cache=True, inline="always", fastmath=FAST)
def _solve_contact_sample(b, x, rods, edges, k, rest, rod_length, mass, dt, tol, max_iter, blowup, load, ground,
                          pairs, contact_k, gap, status, iterations, resets, residual):
    s, it, nr, res = _relax_core(x[b], rods, edges, k[b], rest[b], rod_length, mass, dt[b], tol, max_iter, blowup,
                                 load, ground, pairs, contact_k, gap)
    status[b] = s
    iterations[b] = it
    resets[b] = nr
    residual[b] = res


@njit(cache=True, parallel=True, fastmath=FAST)
def relax_contact_many(x, rods, edges, k, rest, rod_length, mass, dt, tol, max_iter, blowup, load, ground,
                       pairs, contact_k, gap, status, iterations, resets, residual):
    """A batch with rod contact over the machine's cores (one sample per thread)."""
    for b in prange(x.shape[0]):
        _solve_contact_sample(b, x, rods, edges, k, rest, rod_length, mass, dt, tol, max_iter, blowup, load, ground,
                              pairs, contact_k, gap, status, iterations, resets, residual)


@njit(cache=True, fastmath=FAST)
def relax_contact_serial(x, rods, edges, k, rest, rod_length, mass, dt, tol, max_iter, blowup, load, ground,
                         pairs, contact_k, gap, status, iterations, resets, residual):
    """A batch with rod contact on one core."""
    for b in range(x.shape[0]):
        _solve_contact_sample(b, x, rods, edges, k, rest, rod_length, mass, dt, tol, max_iter, blowup, load, ground,
                              pairs, contact_k, gap, status, iterations, resets, residual)


PARALLEL_FROM = 64  # batch size from which `relax_lanes` (`relax_many` with a ground) is used (benchmarks/issue13.py)


# ---------------------------------------------------------------------------------------------
# Lane-parallel batch (structure of arrays): LANES samples advance together, the sample index
# innermost, so every loop over an edge or a rod runs over 64 independent samples and LLVM
# turns it into SIMD code. Same scheme and same arithmetic as `relax_one`, step for step; a
# lane that stops (converged, diverged, budget) is frozen (its step coefficients are zero)
# while the others in its chunk go on. Scenes with a ground use the per-sample kernel: the
# contact active set is a branch per node and sample.

LANES = 64  # samples per chunk: 16 AVX2 vectors of float64, small enough to stay in L1/L2


@njit(cache=True, inline="always", fastmath=FAST)
def _lane_forces(X, edges, K, REST, load, F):
    """Spring forces (eq 9) plus the constant load, for every lane."""
    n_lanes = X.shape[2]
    for i in range(X.shape[0]):
        for c in range(3):
            F[i, c, :] = load[c]
    for e in range(edges.shape[0]):
        i, j, mirrored = edges[e, 0], edges[e, 1], edges[e, 2]
        sign = -1.0 if mirrored else 1.0  # the far end is b's mirror image: it receives nothing
        far = 0.0 if mirrored else 1.0
        xi0, xi1, xi2, xj0, xj1, xj2 = X[i, 0], X[i, 1], X[i, 2], X[j, 0], X[j, 1], X[j, 2]
        fi0, fi1, fi2, fj0, fj1, fj2 = F[i, 0], F[i, 1], F[i, 2], F[j, 0], F[j, 1], F[j, 2]
        ke, rest = K[e], REST[e]
        for l in range(n_lanes):
            dx = sign * xj0[l] - xi0[l]
            dy = xj1[l] - xi1[l]
            dz = xj2[l] - xi2[l]
            length = math.sqrt(dx * dx + dy * dy + dz * dz)
            stretch = length - rest[l]
            t = ke[l] * stretch / length if stretch > 0.0 and length > 0.0 else 0.0
            fi0[l] += t * dx
            fi1[l] += t * dy
            fi2[l] += t * dz
            fj0[l] -= far * t * dx
            fj1[l] -= far * t * dy
            fj2[l] -= far * t * dz


@njit(cache=True, inline="always", fastmath=FAST)
def _lane_constrain(X, F, rods, axes, store_axes, worst):
    """`_constrain` without a ground, for every lane: each rod takes the axial part of its end
    forces (or velocities). With `store_axes` the rod directions are computed into `axes` and
    the largest squared |F| on a node goes into `worst` [lanes]; otherwise `axes` is read."""
    n_lanes = X.shape[2]
    for r in range(rods.shape[0]):
        a, b, mirrored = rods[r, 0], rods[r, 1], rods[r, 2]
        fa0, fa1, fa2 = F[a, 0], F[a, 1], F[a, 2]
        if mirrored:  # a rod from a to its own image lies along x: it takes the x part
            fa0[:] = 0.0
            if store_axes:
                for l in range(n_lanes):
                    worst[l] = max(worst[l], fa1[l] * fa1[l] + fa2[l] * fa2[l])
            continue
        fb0, fb1, fb2 = F[b, 0], F[b, 1], F[b, 2]
        e0, e1, e2 = axes[r, 0], axes[r, 1], axes[r, 2]
        if store_axes:
            xa0, xa1, xa2, xb0, xb1, xb2 = X[a, 0], X[a, 1], X[a, 2], X[b, 0], X[b, 1], X[b, 2]
            for l in range(n_lanes):
                ex = xb0[l] - xa0[l]
                ey = xb1[l] - xa1[l]
                ez = xb2[l] - xa2[l]
                norm = math.sqrt(ex * ex + ey * ey + ez * ez)
                inv = 1.0 / norm if norm > 0.0 else 1.0
                e0[l], e1[l], e2[l] = ex * inv, ey * inv, ez * inv
        for l in range(n_lanes):
            lam = 0.5 * ((fb0[l] - fa0[l]) * e0[l] + (fb1[l] - fa1[l]) * e1[l] + (fb2[l] - fa2[l]) * e2[l])
            fa0[l] += lam * e0[l]
            fa1[l] += lam * e1[l]
            fa2[l] += lam * e2[l]
            fb0[l] -= lam * e0[l]
            fb1[l] -= lam * e1[l]
            fb2[l] -= lam * e2[l]
        if store_axes:
            for l in range(n_lanes):
                wa = fa0[l] * fa0[l] + fa1[l] * fa1[l] + fa2[l] * fa2[l]
                wb = fb0[l] * fb0[l] + fb1[l] * fb1[l] + fb2[l] * fb2[l]
                worst[l] = max(worst[l], max(wa, wb))


@njit(cache=True, inline="always", fastmath=FAST)
def _lane_project(X, rods, rod_length):
    """`_project_positions` without a ground, for every lane."""
    n_lanes = X.shape[2]
    for r in range(rods.shape[0]):
        a, b, mirrored = rods[r, 0], rods[r, 1], rods[r, 2]
        half = 0.5 * rod_length[r]
        xa0, xa1, xa2 = X[a, 0], X[a, 1], X[a, 2]
        if mirrored:
            for l in range(n_lanes):
                xa0[l] = half if xa0[l] >= 0.0 else -half
            continue
        xb0, xb1, xb2 = X[b, 0], X[b, 1], X[b, 2]
        for l in range(n_lanes):
            ex = xb0[l] - xa0[l]
            ey = xb1[l] - xa1[l]
            ez = xb2[l] - xa2[l]
            norm = math.sqrt(ex * ex + ey * ey + ez * ez)
            s = 0.5 * (norm - rod_length[r]) / norm if norm > 0.0 else 0.0
            xa0[l] += s * ex
            xa1[l] += s * ey
            xa2[l] += s * ez
            xb0[l] -= s * ex
            xb1[l] -= s * ey
            xb2[l] -= s * ez


@njit(cache=True, fastmath=FAST)
def _relax_chunk(x, rods, edges, k, rest, rod_length, mass, dt, tol, max_iter, blowup, load,
                 status, iterations, resets, residual, lo, hi):
    """`relax_one` for samples lo..hi-1 of a batch at once (lanes innermost), in place."""
    n_lanes, n, n_edges = hi - lo, x.shape[1], edges.shape[0]
    X = np.empty((n, 3, n_lanes))
    V = np.zeros((n, 3, n_lanes))
    F = np.empty((n, 3, n_lanes))
    axes = np.empty((rods.shape[0], 3, n_lanes))
    K = np.empty((n_edges, n_lanes))
    REST = np.empty((n_edges, n_lanes))
    for l in range(n_lanes):
        for i in range(n):
            for c in range(3):
                X[i, c, l] = x[lo + l, i, c]
        for e in range(n_edges):
            K[e, l] = k[lo + l, e]
            REST[e, l] = rest[lo + l, e]
    centre = np.empty((3, n_lanes))
    for c in range(3):
        for l in range(n_lanes):
            centre[c, l] = 0.0
        for i in range(n):
            for l in range(n_lanes):
                centre[c, l] += X[i, c, l] / n
    step = dt[lo:hi].copy()
    active = np.ones(n_lanes)  # 1.0 while a lane runs, 0.0 once it stopped
    fresh = np.ones(n_lanes)  # velocities just zeroed: the next update is eq 5's half step
    ke_prev, ke_prev2 = np.zeros(n_lanes), np.zeros(n_lanes)
    h, ke, worst = np.empty(n_lanes), np.empty(n_lanes), np.zeros(n_lanes)
    move_v, move_f, keep_v = np.empty(n_lanes), np.empty(n_lanes), np.empty(n_lanes)
    res, bad = np.empty(n_lanes), np.zeros(n_lanes, np.int64)
    st = np.full(n_lanes, MAX_ITER)
    its = np.full(n_lanes, max_iter)
    nr = np.zeros(n_lanes, np.int64)

    _lane_project(X, rods, rod_length)
    _lane_forces(X, edges, K, REST, load, F)
    _lane_constrain(X, F, rods, axes, True, worst)
    for l in range(n_lanes):
        res[l] = math.sqrt(worst[l])
    running = n_lanes
    for it in range(max_iter):
        for l in range(n_lanes):  # stop the lanes that are done (relax_one's two returns)
            if active[l] == 1.0 and (not math.isfinite(res[l]) or res[l] < tol):
                st[l] = NOT_FINITE if not math.isfinite(res[l]) else CONVERGED
                its[l] = it
                active[l] = 0.0
                running -= 1
        if running == 0:
            break
        for l in range(n_lanes):
            h[l] = active[l] * (0.5 if fresh[l] == 1.0 else 1.0) * step[l] / mass
            ke[l] = 0.0
        for i in range(n):
            for c in range(3):
                vi, fi = V[i, c], F[i, c]
                for l in range(n_lanes):
                    vi[l] += h[l] * fi[l]
        _lane_constrain(X, V, rods, axes, False, worst)
        for i in range(n):
            for c in range(3):
                vi = V[i, c]
                for l in range(n_lanes):
                    ke[l] += vi[l] * vi[l]
        for l in range(n_lanes):  # kinetic damping (eq 6) with Barnes' correction, as relax_one
            energy = 0.5 * mass * ke[l]
            if active[l] == 0.0:
                move_v[l], move_f[l], keep_v[l] = 0.0, 0.0, 1.0
            elif fresh[l] == 0.0 and energy < ke_prev[l]:
                denom = ke_prev2[l] - 2.0 * ke_prev[l] + energy
                s = 0.5 * (ke_prev2[l] - energy) / denom if denom < 0.0 else 0.0
                back = step[l] * min(max(0.5 - s, 0.0), 1.0)
                move_v[l], move_f[l], keep_v[l] = -back, back * h[l], 0.0
                fresh[l] = 1.0
                nr[l] += 1
                ke_prev[l], ke_prev2[l] = 0.0, 0.0
            else:
                move_v[l], move_f[l], keep_v[l] = step[l], 0.0, 1.0
                fresh[l] = 0.0
                ke_prev2[l], ke_prev[l] = ke_prev[l], energy
        for i in range(n):
            for c in range(3):
                xi, vi, fi = X[i, c], V[i, c], F[i, c]
                for l in range(n_lanes):
                    xi[l] += move_v[l] * vi[l] + move_f[l] * fi[l]
                    vi[l] *= keep_v[l]
        _lane_project(X, rods, rod_length)
        for l in range(n_lanes):
            bad[l] = 0
        for i in range(n):  # 1: ran away, 2: NaN or inf (the first such node decides, as relax_one)
            for l in range(n_lanes):
                d2 = (X[i, 0, l] - centre[0, l]) ** 2 + (X[i, 1, l] - centre[1, l]) ** 2 + (X[i, 2, l] - centre[2, l]) ** 2
                if bad[l] == 0 and not d2 < blowup * blowup:
                    bad[l] = 1 if math.isfinite(d2) else 2
        for l in range(n_lanes):
            if active[l] == 1.0 and bad[l] != 0:
                st[l] = DIVERGED if bad[l] == 1 else NOT_FINITE
                its[l] = it + 1
                active[l] = 0.0
                running -= 1
            worst[l] = 0.0
        _lane_forces(X, edges, K, REST, load, F)
        _lane_constrain(X, F, rods, axes, True, worst)
        for l in range(n_lanes):
            if active[l] == 1.0:
                res[l] = math.sqrt(worst[l])
    for l in range(n_lanes):
        status[lo + l], iterations[lo + l], resets[lo + l], residual[lo + l] = st[l], its[l], nr[l], res[l]
        for i in range(n):
            for c in range(3):
                x[lo + l, i, c] = X[i, c, l]


@njit(cache=True, parallel=True, fastmath=FAST)
def relax_lanes(x, rods, edges, k, rest, rod_length, mass, dt, tol, max_iter, blowup, load,
                status, iterations, resets, residual, lanes):
    """A batch without a ground, `lanes` (<= LANES) samples per chunk, the chunks over the cores."""
    n_batch = x.shape[0]
    for chunk in prange((n_batch + lanes - 1) // lanes):
        lo = chunk * lanes
        _relax_chunk(x, rods, edges, k, rest, rod_length, mass, dt, tol, max_iter, blowup, load,
                     status, iterations, resets, residual, lo, min(lo + lanes, n_batch))


def chunk_lanes(n_batch: int, n_threads: int) -> int:
    """Samples per chunk: LANES, or fewer so that a small batch still gives every core a chunk."""
    return max(1, min(LANES, -(-n_batch // n_threads)))

